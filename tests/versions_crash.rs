//! Crash safety of `collab-data ingest` (the real binary): killed at every named point of the
//! commit protocol, and with SIGKILL at random moments, a dataset never shows an uncommitted
//! file, never loses a committed episode, never doubles one, and re-running the same ingest
//! ends with every episode exactly once.

mod versions_support;

use collab_curate::versions::{self, fault};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};
use versions_support::*;

/// A dataset holding one recording (two episodes), as version 1.
fn base(dir: &Path) -> (std::path::PathBuf, Vec<String>) {
    let rec = dir.join("base.mcap");
    let keys = write_recording(&rec, "rec-base", &[("b0", 3), ("b1", 2)]);
    let ds = dir.join("ds");
    ok(run(ingest_cmd(&ds, &[&rec])));
    (ds, keys)
}

#[test]
fn every_kill_point_leaves_a_consistent_dataset_and_a_rerun_adds_each_episode_once() {
    let dir = tempfile::tempdir().unwrap();
    for (i, point) in fault::POINTS.iter().enumerate() {
        let case = dir.path().join(format!("case-{i}"));
        std::fs::create_dir(&case).unwrap();
        let (ds, base_keys) = base(&case);
        let rec = case.join("new.mcap");
        let new_keys = write_recording(&rec, "rec-new", &[("n0", 4), ("n1", 1), ("n2", 2)]);
        let visible_before = lerobot_visible(&ds);

        let mut cmd = ingest_cmd(&ds, &[&rec]);
        cmd.env("COLLAB_FAULT", point);
        // A checkpoint is due at version 2 only with an interval of 2.
        cmd.env("COLLAB_CHECKPOINT_INTERVAL", "2");
        let out = run(cmd);
        assert!(
            out.status.code().is_none(),
            "{point}: the process should have aborted: {:?}",
            out.status
        );

        let committed = fault::POINTS
            .iter()
            .position(|p| *p == "after-commit")
            .unwrap()
            <= i;
        // Nothing uncommitted is ever where LeRobot looks.
        if !committed {
            assert_eq!(
                lerobot_visible(&ds),
                visible_before,
                "{point}: staged files became visible"
            );
        }
        let log = versions::open_log(&ds).unwrap();
        assert_eq!(
            log.head().unwrap(),
            Some(if committed { 2 } else { 1 }),
            "{point}"
        );

        // Opening rolls forward: HEAD is what meta/ shows, everything checks.
        let c = check(&ds);
        let want: Vec<String> = if committed {
            [&base_keys[..], &new_keys[..]].concat()
        } else {
            base_keys.clone()
        };
        assert_eq!(c.keys, want, "{point}");

        // The same ingest again: each episode exactly once.
        ok(run(ingest_cmd(&ds, &[&rec])));
        let c = check(&ds);
        assert_eq!(
            c.keys,
            [&base_keys[..], &new_keys[..]].concat(),
            "{point} after the rerun"
        );
        assert_eq!(
            c.head, 2,
            "{point}: a rerun of a committed ingest commits nothing"
        );
        // Staging a crash left behind is removed by gc (grace 0), and nothing else is.
        let before = lerobot_visible(&ds);
        collab_curate::gc(&ds, Duration::ZERO, false).unwrap();
        assert_eq!(lerobot_visible(&ds), before);
        assert!(
            !ds.join("_collab/staging").exists()
                || std::fs::read_dir(ds.join("_collab/staging"))
                    .unwrap()
                    .count()
                    == 0
        );
        check(&ds);
    }
}

#[test]
fn sigkill_at_random_moments_never_loses_or_doubles_an_episode() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    // Seeded: which recording each trial re-sends, and when it kills, repeat run to run.
    let mut rng = StdRng::seed_from_u64(0x5EED_0004);
    let trials = 12;
    let mut recordings = Vec::new();
    let mut all_keys = Vec::new();
    for t in 0..trials {
        let p = dir.path().join(format!("rec-{t}.mcap"));
        let eps: Vec<(String, usize)> = (0..1 + t % 3)
            .map(|e| (format!("t{t}e{e}"), 2 + (t * 7 + e) % 9))
            .collect();
        let eps_ref: Vec<(&str, usize)> = eps.iter().map(|(u, s)| (u.as_str(), *s)).collect();
        all_keys.extend(write_recording(&p, &format!("rec-{t}"), &eps_ref));
        recordings.push(p);
    }
    ok(run(ingest_cmd(&ds, &[&recordings[0]])));
    // How long an unkilled ingest takes here (the fastest of three into scratch datasets, so a
    // cold start does not stretch it), so kills land anywhere inside one.
    let span = (0..3)
        .map(|i| {
            let t0 = Instant::now();
            ok(run(ingest_cmd(
                &dir.path().join(format!("scratch-{i}")),
                &[&recordings[1], &recordings[0]],
            )));
            t0.elapsed().as_micros() as u64
        })
        .min()
        .unwrap();

    let mut killed = 0;
    for t in 1..trials {
        // Each trial ingests a new recording and re-sends an earlier one.
        let again = &recordings[rng.random_range(0..t)];
        let mut child = ingest_cmd(&ds, &[&recordings[t], again]).spawn().unwrap();
        std::thread::sleep(Duration::from_micros(rng.random_range(0..span.max(1))));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
            killed += 1;
        }
        child.wait().unwrap();
        let c = check(&ds);
        let present: BTreeSet<&String> = c.keys.iter().collect();
        assert_eq!(present.len(), c.keys.len());
        // Every earlier trial's episodes are either all there or none (a recording is one append).
        for tt in 0..t {
            let mine: Vec<&String> = all_keys
                .iter()
                .filter(|k| k.starts_with(&format!("rec-{tt}/")))
                .collect();
            let n = mine.iter().filter(|k| present.contains(*k)).count();
            assert!(
                n == 0 || n == mine.len(),
                "trial {t}: recording {tt} partly ingested"
            );
        }
    }
    assert!(
        killed >= 5,
        "only {killed} of {} ingests were killed: the timing is off",
        trials - 1
    );

    // Re-running everything: each episode exactly once, in a linear history.
    let paths: Vec<&Path> = recordings.iter().map(|p| p.as_path()).collect();
    ok(run(ingest_cmd(&ds, &paths)));
    let c = check(&ds);
    let got: BTreeSet<&String> = c.keys.iter().collect();
    let want: BTreeSet<&String> = all_keys.iter().collect();
    assert_eq!(got, want);
    assert_eq!(c.keys.len(), all_keys.len());
}
