//! Writer throughput: appends synthetic MetaWorld-like episodes (39-d state, 4-d action,
//! one 64x64 PNG camera) and reports frames/s, with stats and checks broken out.
//!
//! ```text
//! cargo run --release -p collab-curate --example bench_writer -- [--episodes-per-append 20] [--appends 5] [--steps 200]
//! ```

#[path = "support/sample.rs"]
mod sample;

use clap::Parser;
use std::time::Instant;

use collab_curate::stats::{feature_stats, ColumnData};
use collab_curate::{Dataset, DatasetSpec};

/// Writer throughput: appends synthetic 39-d-state episodes with one PNG camera.
#[derive(clap::Parser)]
struct Args {
    #[arg(long, default_value_t = 20)]
    episodes_per_append: usize,
    #[arg(long, default_value_t = 5)]
    appends: usize,
    #[arg(long, default_value_t = 200)]
    steps: usize,
    #[arg(long, default_value_t = 64)]
    size: u32,
}

fn main() {
    let Args {
        episodes_per_append: per_append,
        appends,
        steps,
        size,
    } = Args::parse();

    let t = Instant::now();
    let batches: Vec<Vec<_>> = (0..appends)
        .map(|a| {
            (0..per_append)
                .map(|e| sample::episode((a * per_append + e) as u64, steps, size, size))
                .collect()
        })
        .collect();
    let frames: usize = batches.iter().flatten().map(|e| e.len()).sum();
    let png_bytes: usize = batches
        .iter()
        .flatten()
        .flat_map(|e| {
            e.cameras
                .values()
                .flat_map(|c| c.frames.iter().map(Vec::len))
        })
        .sum();
    eprintln!(
        "generated {frames} frames in {:.1}s (PNG {size}x{size}: {:.0} bytes/frame on average)",
        t.elapsed().as_secs_f64(),
        png_bytes as f64 / frames as f64
    );

    let dir = std::env::temp_dir().join(format!("collab-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let spec = DatasetSpec::for_episode(&batches[0][0]).unwrap();
    let mut ds = Dataset::create(&dir, "local/bench", &spec).unwrap();

    // The parts, measured alone on the first batch.
    let b0 = &batches[0];
    let f0: usize = b0.iter().map(|e| e.len()).sum();
    let t = Instant::now();
    ds.check(b0).unwrap();
    let check_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    for e in b0 {
        feature_stats(
            ColumnData::F32 {
                values: &e.states,
                dim: 39,
            },
            "state",
        )
        .unwrap();
        feature_stats(ColumnData::Images(&e.cameras["main"].frames), "img").unwrap();
    }
    let stats_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    for e in b0 {
        feature_stats(
            ColumnData::F32 {
                values: &e.states,
                dim: 39,
            },
            "state",
        )
        .unwrap();
    }
    let state_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    for e in b0 {
        for f in &e.cameras["main"].frames {
            collab_curate::stats::decode_rgb8(f, "x").unwrap();
        }
    }
    let decode_s = t.elapsed().as_secs_f64();
    eprintln!(
        "alone, per frame: state stats {:.1} us, decoding one PNG {:.1} us",
        state_s * 1e6 / f0 as f64,
        decode_s * 1e6 / f0 as f64
    );
    eprintln!(
        "alone, per frame: checks (image headers) {:.1} us, stats of state + image {:.1} us",
        check_s * 1e6 / f0 as f64,
        stats_s * 1e6 / f0 as f64
    );

    let t = Instant::now();
    let cpu0 = cpu_seconds();
    let (mut files_s, mut meta_s) = (0.0, 0.0);
    for b in &batches {
        let t1 = Instant::now();
        let staged = ds.write_files(b).unwrap();
        let t2 = Instant::now();
        ds.commit(&staged).unwrap();
        ds.refresh_meta().unwrap();
        files_s += (t2 - t1).as_secs_f64();
        meta_s += t2.elapsed().as_secs_f64();
    }
    let s = t.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    println!(
        "write_files {:.1} ms per append, commit + refresh_meta {:.1} ms per append; CPU {:.1} us per frame (all threads)",
        files_s * 1e3 / appends as f64,
        meta_s * 1e3 / appends as f64,
        cpu * 1e6 / frames as f64
    );
    let on_disk: u64 = walk(&dir);
    println!(
        "appended {frames} frames in {appends} appends of {per_append} episodes x {steps} steps: {s:.2}s = {:.0} frames/s ({:.0} MB/s of PNG), dataset {:.1} MB on disk",
        frames as f64 / s,
        png_bytes as f64 / s / 1e6,
        on_disk as f64 / 1e6
    );
    let v = collab_curate::validate(&dir);
    assert!(v.is_empty(), "{v:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn walk(p: &std::path::Path) -> u64 {
    std::fs::read_dir(p)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p)
            } else {
                p.metadata().unwrap().len()
            }
        })
        .sum()
}

/// User + system CPU time of this process (all threads), from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map(|x| x.1).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = f.get(11).and_then(|x| x.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|x| x.parse().ok()).unwrap_or(0.0);
    ticks / 100.0
}
