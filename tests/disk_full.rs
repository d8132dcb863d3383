//! A full disk, for real: the dataset lives on a small tmpfs (mounted by the test; the test
//! machines run as root). An ingest that runs out of space fails with the file and the reason,
//! leaves no staging behind (so the retry does not need the space twice) and changes nothing
//! visible; once space is freed the same ingest succeeds.

mod versions_support;

use std::path::{Path, PathBuf};
use std::process::Command;
use versions_support::*;

/// A tmpfs of `size` mounted on a fresh folder, unmounted when dropped.
struct Tmpfs {
    at: PathBuf,
    /// Holds the folder the tmpfs is mounted on (removed after the unmount).
    _dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount(size: &str) -> Tmpfs {
        let dir = tempfile::tempdir().unwrap();
        let at = dir.path().join("fs");
        std::fs::create_dir(&at).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&at)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "mounting a tmpfs failed (the test needs root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmpfs { at, _dir: dir }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.at).status();
    }
}

fn staging_entries(ds: &Path) -> usize {
    let store = collab_curate::Layout::resolve(ds).unwrap().store;
    std::fs::read_dir(store.join("_collab/staging")).map_or(0, |rd| rd.count())
}

#[test]
fn an_ingest_that_runs_out_of_space_fails_cleanly_and_the_retry_fits() {
    let fs = Tmpfs::mount("6m");
    let ds = fs.at.join("ds");
    let work = tempfile::tempdir().unwrap();
    let base = work.path().join("base.mcap");
    write_recording(&base, "rec-base", &[("b0", 3)]);
    ok(run(ingest_cmd(&ds, &[&base])));
    // A recording of many steps (each with its own camera frame), then a disk left with less
    // room than its staged files need.
    let big = work.path().join("big.mcap");
    let big_episodes: Vec<(String, usize)> = (0..40).map(|i| (format!("g{i}"), 400)).collect();
    let eps: Vec<(&str, usize)> = big_episodes.iter().map(|(u, n)| (u.as_str(), *n)).collect();
    write_recording(&big, "rec-big", &eps);
    let filler = fs.at.join("filler");
    let free = {
        let out = Command::new("df")
            .args(["--output=avail", "-B1"])
            .arg(&fs.at)
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .nth(1)
            .unwrap()
            .trim()
            .parse::<u64>()
            .unwrap()
    };
    std::fs::write(&filler, vec![0u8; (free - 256 * 1024) as usize]).unwrap();
    let visible = lerobot_visible(&ds);

    let out = run(ingest_cmd(&ds, &[&big]));
    let msg = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(out.status.code(), Some(2), "{msg}");
    assert!(msg.contains("No space left on device"), "{msg}");
    assert!(
        msg.contains("staging") || msg.contains("data/chunk-000"),
        "the error names the file: {msg}"
    );
    assert_eq!(
        staging_entries(&ds),
        0,
        "a failed ingest left its staging: the retry would need twice the space"
    );
    assert_eq!(lerobot_visible(&ds), visible);
    assert_eq!(
        collab_curate::versions::open_log(&ds)
            .unwrap()
            .head()
            .unwrap(),
        Some(1),
        "nothing was committed"
    );

    std::fs::remove_file(&filler).unwrap();
    ok(run(ingest_cmd(&ds, &[&big])));
    let c = check(&ds);
    assert_eq!((c.head, c.keys.len()), (2, 41));
}

/// Free inodes on the file system holding `p`.
fn free_inodes(p: &Path) -> u64 {
    let out = Command::new("df")
        .args(["--output=iavail"])
        .arg(p)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .nth(1)
        .unwrap()
        .trim()
        .parse()
        .unwrap()
}

/// The disk fills at every moment of an append in turn (a tmpfs with a few inodes left, from
/// none to more than an append needs): each run either commits nothing and leaves no staging,
/// or commits and says so (`publish_pending` when publishing ran out); the live path always
/// shows one whole version, readers always see HEAD, and once space is back `repair` (or the
/// next ingest) finishes the job.
#[test]
fn the_disk_filling_at_any_moment_of_an_append_never_loses_or_hides_a_commit() {
    let work = tempfile::tempdir().unwrap();
    let base = work.path().join("base.mcap");
    write_recording(&base, "rec-base", &[("b0", 3)]);
    let next = work.path().join("next.mcap");
    write_recording(&next, "rec-next", &[("n0", 4), ("n1", 2)]);
    let (mut nothing, mut pending, mut done) = (0, 0, 0);
    for left in 0..24u64 {
        let fs = Tmpfs::mount("8m,nr_inodes=200");
        let ds = fs.at.join("ds");
        ok(run(ingest_cmd(&ds, &[&base])));
        let fill = fs.at.join("fill");
        std::fs::create_dir(&fill).unwrap();
        let mut i = 0;
        while free_inodes(&fs.at) > left {
            std::fs::write(fill.join(i.to_string()), b"").unwrap();
            i += 1;
        }
        let out = run(ingest_cmd(&ds, &[&next]));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        let msg = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let head = collab_curate::versions::open_log(&ds)
            .unwrap()
            .head()
            .unwrap();
        assert_one_version_visible(&ds);
        assert_eq!(
            collab_curate::DatasetReader::open(&ds).unwrap().version(),
            head,
            "{left}: readers see HEAD"
        );
        match (out.status.code(), head) {
            (Some(0), Some(2)) => done += 1,
            (Some(2), Some(1)) => {
                nothing += 1;
                assert_eq!(
                    staging_entries(&ds),
                    0,
                    "{left}: staging left behind: {msg}"
                );
            }
            (Some(2), Some(2)) => {
                pending += 1;
                assert_eq!(
                    report["failure"]["kind"], "publish_pending",
                    "{left}: {msg}"
                );
                assert_eq!(report["failure"]["version"], 2, "{left}: {msg}");
                assert!(msg.contains("collab-data repair"), "{left}: {msg}");
            }
            other => panic!("{left} inodes left: unexpected {other:?}: {msg}"),
        }
        std::fs::remove_dir_all(&fill).unwrap();
        // With space back, one more ingest of the same recording ends with every episode once.
        ok(run(ingest_cmd(&ds, &[&next])));
        let c = check(&ds);
        assert_eq!((c.head, c.keys.len()), (2, 3), "{left}");
    }
    assert!(
        nothing > 0 && done > 0,
        "the sweep missed a side: {nothing} failed before the commit, {done} succeeded"
    );
    assert!(
        pending > 0,
        "no run had its commit land and its publish run out of space"
    );
}
