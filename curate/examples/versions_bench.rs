//! Versions while they accumulate: commit latency and ingest throughput at 1, 10, 100, 1000,
//! 2000 and 10,000 commits, the time to resolve HEAD and open the dataset (a writer's
//! `Dataset::open`, the log part of a reader's open `Log::snapshot_light`, a reader's whole
//! `DatasetReader::open` (episode rows decoded on first use), that plus its episode rows, and
//! that plus its stats), what replaying
//! from version 0 would cost (no checkpoints), and the log's size (commits, checkpoints,
//! segments) and file count. With `--gc` each mark runs gc first (no grace period): replaced
//! files and old checkpoints removed, commits packed into a segment: the retained log.
//!
//! ```text
//! cargo run --release -p collab-curate --example versions_bench -- [--commits 1000] [--episodes 2] [--steps 20] [--size 32] [--compact-every 100] [--gc] [--json OUT] [--keep DIR]
//! ```

use clap::Parser;

#[path = "support/sample.rs"]
mod sample;

use std::time::Instant;

use collab_curate::versions::{self, Snapshot};
use collab_curate::{Dataset, DatasetReader, DatasetSpec};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Median seconds of `f` over `n` runs.
fn time<T>(n: usize, mut f: impl FnMut() -> T) -> f64 {
    median(
        (0..n)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(f());
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

/// Commit latency, HEAD resolution and open times as versions accumulate.
#[derive(clap::Parser)]
struct Args {
    #[arg(long, default_value_t = 1000)]
    commits: usize,
    /// Episodes per commit.
    #[arg(long, default_value_t = 2)]
    episodes: usize,
    #[arg(long, default_value_t = 20)]
    steps: usize,
    #[arg(long, default_value_t = 32)]
    size: u32,
    /// Compact (merge small files into a new version) after every this many commits (0: never).
    #[arg(long, default_value_t = 0)]
    compact_every: usize,
    /// Run gc (no grace period, packing the log) before each mark's measurement: replaced
    /// files and checkpoints but the newest two removed, commits up to the newest
    /// checkpoint packed into a segment (the log's retained size).
    #[arg(long)]
    gc: bool,
    /// Also write the figures to this JSON file.
    #[arg(long)]
    json: Option<String>,
    /// Build the dataset here (kept afterwards) instead of in a temporary folder.
    #[arg(long)]
    keep: Option<std::path::PathBuf>,
}

/// Bytes of commits, checkpoints and segments in the log folder, and its file count.
fn log_bytes(dir: &std::path::Path) -> (u64, u64, u64, usize) {
    let (mut commits, mut cps, mut segs, mut n) = (0, 0, 0, 0);
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let len = e.metadata().unwrap().len();
        let name = e.file_name().to_string_lossy().into_owned();
        n += 1;
        if name.contains("checkpoint") {
            cps += len;
        } else if name.contains("segment") {
            segs += len;
        } else {
            commits += len;
        }
    }
    (commits, cps, segs, n)
}

fn main() {
    let Args {
        commits,
        episodes: per,
        steps,
        size,
        compact_every,
        gc,
        json: json_out,
        keep,
    } = Args::parse();
    let marks: Vec<usize> = [1, 10, 100, 1000, 2000, 10_000]
        .into_iter()
        .filter(|m| *m <= commits)
        .collect();

    let dir = tempfile::tempdir().unwrap();
    let root = keep.unwrap_or_else(|| dir.path().join("ds"));
    let mut seed = 0u64;
    let mut batch = || {
        let b: Vec<_> = (0..per)
            .map(|_| {
                seed += 1;
                sample::episode(seed, steps, size, size)
            })
            .collect();
        b
    };
    let first = batch();
    let mut ds = Dataset::create(
        &root,
        "local/bench",
        &DatasetSpec::for_episode(&first[0]).unwrap(),
    )
    .unwrap();
    println!(
        "appending {commits} commits of {per} episodes x {steps} steps ({size}x{size} PNG camera, 39-d state)"
    );
    println!(
        "{:>8} {:>10} {:>9} {:>8} {:>10} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>11} {:>8} {:>8} {:>8} {:>8} {:>7}",
        "commits",
        "commit ms",
        "stage ms",
        "put ms",
        "refresh ms",
        "check ms",
        "frames/s",
        "HEAD ms",
        "open ms",
        "snap ms",
        "light ms",
        "reader ms",
        "r+eps ms",
        "r+stats ms",
        "replay-0 ms",
        "log MB",
        "cmt MB",
        "cp MB",
        "seg MB",
        "files"
    );
    let mut rows = Vec::new();
    let mut pending = Some(first);
    let (mut stage_s, mut put_s, mut refresh_s, mut frames) =
        (Vec::new(), Vec::new(), Vec::new(), 0usize);
    for n in 1..=commits {
        let b = pending.take().unwrap_or_else(&mut batch);
        frames += b.iter().map(|e| e.len()).sum::<usize>();
        let t0 = Instant::now();
        let staged = ds.write_files(&b).unwrap();
        let t1 = Instant::now();
        ds.commit(&staged).unwrap();
        let t2 = Instant::now();
        ds.refresh_meta().unwrap();
        let t3 = Instant::now();
        if compact_every > 0 && n % compact_every == 0 {
            ds.compact(&versions::CompactOptions::default()).unwrap();
        }
        stage_s.push((t1 - t0).as_secs_f64());
        put_s.push((t2 - t1).as_secs_f64());
        refresh_s.push((t3 - t2).as_secs_f64());
        if !marks.contains(&n) {
            continue;
        }
        // Latency and throughput over the last commits before this mark (up to 10).
        let k = stage_s.len().min(10);
        let tail = |v: &Vec<f64>| v[v.len() - k..].to_vec();
        let (st, pt, rt) = (
            median(tail(&stage_s)),
            median(tail(&put_s)),
            median(tail(&refresh_s)),
        );
        let fps = frames as f64 / stage_s.iter().chain(&put_s).chain(&refresh_s).sum::<f64>();
        if gc {
            collab_curate::gc_with(
                &root,
                &collab_curate::GcOptions {
                    grace_period: std::time::Duration::ZERO,
                    dry_run: false,
                    pack_log: true,
                },
            )
            .unwrap();
        }
        let log = versions::open_log(&root).unwrap();
        let head_s = time(20, || log.head().unwrap());
        let open_s = time(5, || Dataset::open(&root).unwrap());
        let head = log.head().unwrap().unwrap();
        let snap_s = time(5, || log.snapshot(head).unwrap());
        let light_s = time(5, || log.snapshot_light(head).unwrap());
        let reader_s = time(5, || DatasetReader::open(&root).unwrap());
        let reader_eps_s = time(5, || {
            let r = DatasetReader::open(&root).unwrap();
            r.episodes().unwrap().len()
        });
        let reader_stats_s = time(5, || {
            let r = DatasetReader::open(&root).unwrap();
            r.stats().unwrap()
        });
        let (commit_b, cp_b, seg_b, log_files) = log_bytes(&ds.store().join("_collab/log"));
        // The check every append runs first (stats every file, lists the store and the tree).
        let check_s = time(5, || {
            let p = versions::consistency::check(ds.layout(), ds.log(), ds.snapshot()).unwrap();
            assert!(p.is_empty(), "{p:?}");
        });
        let replay_s = time(1, || {
            let mut s = Snapshot::from_first(&log.get(0).unwrap()).unwrap();
            log.advance(&mut s, head).unwrap();
            s
        });
        let log_mb = (commit_b + cp_b + seg_b) as f64 / 1e6;
        println!(
            "{n:>8} {:>10.2} {:>9.2} {:>8.2} {:>10.2} {:>9.2} {:>9.0} {:>8.3} {:>9.2} {:>9.2} {:>9.2} {:>10.2} {:>10.2} {:>10.2} {:>11.1} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>7}",
            (st + pt + rt) * 1e3,
            st * 1e3,
            pt * 1e3,
            rt * 1e3,
            check_s * 1e3,
            fps,
            head_s * 1e3,
            open_s * 1e3,
            snap_s * 1e3,
            light_s * 1e3,
            reader_s * 1e3,
            reader_eps_s * 1e3,
            reader_stats_s * 1e3,
            replay_s * 1e3,
            log_mb,
            commit_b as f64 / 1e6,
            cp_b as f64 / 1e6,
            seg_b as f64 / 1e6,
            log_files
        );
        rows.push(serde_json::json!({
            "commits": n, "commit_ms": (st + pt + rt) * 1e3, "stage_ms": st * 1e3, "put_ms": pt * 1e3,
            "refresh_ms": rt * 1e3, "check_ms": check_s * 1e3, "frames_per_s": fps, "resolve_head_ms": head_s * 1e3,
            "open_ms": open_s * 1e3, "snapshot_ms": snap_s * 1e3, "snapshot_light_ms": light_s * 1e3,
            "reader_open_ms": reader_s * 1e3, "reader_open_episodes_ms": reader_eps_s * 1e3, "reader_open_stats_ms": reader_stats_s * 1e3,
            "replay_from_0_ms": replay_s * 1e3, "log_mb": log_mb, "log_commits_mb": commit_b as f64 / 1e6,
            "log_checkpoints_mb": cp_b as f64 / 1e6, "log_segments_mb": seg_b as f64 / 1e6,
            "log_files": log_files, "episodes": ds.info().total_episodes, "head": head,
            "compact_every": compact_every, "gc": gc,
        }));
        frames = 0;
        stage_s.clear();
        put_s.clear();
        refresh_s.clear();
    }
    let (c, cp, seg, files) = log_bytes(&ds.store().join("_collab/log"));
    println!(
        "log: {files} files, {:.1} MB ({:.1} MB commits, {:.1} MB checkpoints, {:.1} MB segments); frames/s is over the commits since the previous mark",
        (c + cp + seg) as f64 / 1e6,
        c as f64 / 1e6,
        cp as f64 / 1e6,
        seg as f64 / 1e6
    );
    if let Some(p) = json_out {
        std::fs::write(p, serde_json::to_vec_pretty(&rows).unwrap()).unwrap();
    }
}
