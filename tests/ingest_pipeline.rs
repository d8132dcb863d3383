//! `collab-data ingest` and `quarantine retry` end to end through the real binary, for what the
//! ingest pipeline decides: recordings the dataset refuses are rejected and quarantined with a
//! located reason while the others ingest (exit 1); the `--json` report names every commit
//! and its attempts (a lost race shows); a run larger than `--batch-mib` becomes several
//! commits; a retry counts added vs already present; a damaged dataset stops the run (exit 2)
//! with the repair command and quarantines nothing good.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_collab-data");

#[path = "support/recordings.rs"]
mod recordings;
use recordings::{write, write_bare_episode, Spec};

fn collab_data(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut cmd = Command::new(BIN);
    for a in args {
        cmd.arg(a);
    }
    cmd.env_remove("COLLAB_FAULT")
        .output()
        .expect("collab-data runs")
}

fn json(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn quarantine(ds: &Path) -> PathBuf {
    collab_curate::pipeline::default_quarantine_dir(ds)
}

/// A dataset holding one recording (two episodes); returns it and its episode uids.
fn dataset(dir: &Path) -> (PathBuf, Vec<String>) {
    let first = dir.join("first.mcap");
    let uids = write(&first, "rec-first", &Spec::default());
    let ds = dir.join("ds");
    let out = collab_data(&[&"ingest", &first, &"--dataset", &ds, &"--quiet"]);
    assert!(out.status.success(), "{}", stderr(&out));
    (ds, uids)
}

fn episode_uids(ds: &Path) -> Vec<String> {
    let out = collab_data(&[&"episodes", &ds, &"--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    json(&out)
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["episode_uid"].as_str().unwrap().to_string())
        .collect()
}

fn row<'a>(report: &'a Value, file: &str) -> &'a Value {
    report["recordings"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["path"].as_str().unwrap().ends_with(&format!("/{file}")))
        .unwrap_or_else(|| panic!("no row for {file}: {report}"))
}

#[test]
fn recordings_the_dataset_refuses_are_quarantined_with_located_reasons_and_the_good_one_ingests() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, mut want) = dataset(dir.path());
    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    want.extend(write(
        &inbox.join("good.mcap"),
        "rec-good",
        &Spec::default(),
    ));
    write(
        &inbox.join("state.mcap"),
        "rec-state",
        &Spec {
            state_dim: 7,
            ..Spec::default()
        },
    );
    write(
        &inbox.join("cameras.mcap"),
        "rec-cameras",
        &Spec {
            cameras: vec![("main", 16, 12), ("wrist", 16, 12)],
            ..Spec::default()
        },
    );
    write_bare_episode(&inbox.join("zero.mcap"), "rec-zero", 10.0, 0);
    write_bare_episode(&inbox.join("frac.mcap"), "rec-frac", 12.5, 0);

    let out = collab_data(&[&"ingest", &inbox, &"--dataset", &ds, &"--json", &"--quiet"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let report = json(&out);
    let err = stderr(&out);
    assert!(report["failure"].is_null(), "{report}");
    assert_eq!(row(&report, "good.mcap")["status"], "ingested");
    assert_eq!(row(&report, "good.mcap")["episodes_added"], 2);
    assert_eq!(
        (
            report["episodes_added"].as_u64(),
            report["version"].as_u64()
        ),
        (Some(2), Some(2))
    );

    // (file, kind, stage, dataset error kind, episode, text of the message)
    let cases = [
        (
            "state.mcap",
            "incompatible_episode",
            "dataset",
            Some("feature_mismatch"),
            "rec-state-ep0",
            "episode does not fit the dataset: `observation.state` shape [4] (dataset) vs [7] (episode) (meta/info.json)",
        ),
        (
            "cameras.mcap",
            "incompatible_episode",
            "dataset",
            Some("feature_mismatch"),
            "rec-cameras-ep0",
            "episode does not fit the dataset: `observation.images.wrist` not in the dataset (meta/info.json)",
        ),
        ("zero.mcap", "empty_episode", "read", None, "rec-zero-ep0", "episode has no steps"),
        ("frac.mcap", "bad_fps", "read", None, "rec-frac-ep0", "fps is 12.5, must be a whole number"),
    ];
    let q = quarantine(&ds);
    for (file, kind, stage, ds_kind, episode, text) in cases {
        let r = row(&report, file);
        let path = inbox.join(file);
        let msg = r["error"].as_str().unwrap();
        let head = format!(
            "{}: channel /collab/episode, episode {episode}: ",
            path.display()
        );
        assert!(
            msg.starts_with(&head) && msg.contains(text),
            "{file}: {msg}"
        );
        assert_eq!(
            (
                r["status"].as_str(),
                r["error_kind"].as_str(),
                r["stage"].as_str()
            ),
            (Some("rejected"), Some(kind), Some(stage)),
            "{file}"
        );
        assert_eq!(r["dataset_error_kind"].as_str(), ds_kind, "{file}");
        assert_eq!(r["location"]["episode"], episode, "{file}");
        assert_eq!(r["location"]["channel"], "/collab/episode", "{file}");
        assert!(
            err.contains(&format!("error: {msg}")),
            "{file}: stderr lacks the error: {err}"
        );
        // Quarantined, with a reason naming the same kind, message and place.
        assert_eq!(r["quarantined"].as_str(), q.join(file).to_str(), "{file}");
        assert!(!path.exists() && q.join(file).is_file(), "{file}");
        let out = collab_data(&[&"quarantine", &"show", &ds, &file, &"--json"]);
        let shown = json(&out);
        assert_eq!(shown["reason"]["kind"], kind, "{file}");
        assert_eq!(shown["reason"]["message"], msg, "{file}");
        assert_eq!(shown["reason"]["episode"], episode, "{file}");
        assert_eq!(
            shown["reason"]["original_path"],
            path.to_str().unwrap(),
            "{file}"
        );
        assert_eq!(shown["intact"], true, "{file}");
    }
    assert!(row(&report, "state.mcap")["location"]["field"] == "observation.state");
    assert!(row(&report, "cameras.mcap")["location"]["field"] == "observation.images.wrist");
    // The good one is in and nothing else is; the dataset is valid.
    assert_eq!(episode_uids(&ds), want);
    assert!(
        inbox.join("good.mcap").exists(),
        "an accepted recording stays where it is"
    );
    let v = collab_data(&[&"validate", &ds]);
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stdout));
    let ls = json(&collab_data(&[&"quarantine", &"ls", &ds, &"--json"]));
    assert_eq!(ls.as_array().unwrap().len(), 4);
}

#[test]
fn the_json_report_names_each_commit_and_a_run_larger_than_the_batch_becomes_several() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, _) = dataset(dir.path());
    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    // About half a MiB of decoded episodes each: with --batch-mib 1 a commit holds a few.
    let big = Spec {
        episodes: 2,
        steps: 1500,
        ..Spec::default()
    };
    for i in 0..4 {
        write(&inbox.join(format!("r{i}.mcap")), &format!("rec-{i}"), &big);
    }
    let out = collab_data(&[
        &"ingest",
        &inbox,
        &"--dataset",
        &ds,
        &"--json",
        &"--quiet",
        &"--batch-mib",
        &"1",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let r = json(&out);
    let commits = r["commits"].as_array().unwrap();
    // The batching rule, replayed on the recordings' decoded sizes: whole recordings are
    // added until the batch holds at least 1 MiB, then it is committed.
    let mut want = Vec::new();
    let (mut acc, mut n) = (0u64, 0u64);
    for i in 0..4 {
        let rec = collab_ingest::read_recording(&inbox.join(format!("r{i}.mcap"))).unwrap();
        acc += collab_curate::pipeline::decoded_bytes(&rec);
        n += 1;
        if acc >= 1 << 20 {
            want.push(n);
            (acc, n) = (0, 0);
        }
    }
    if n > 0 {
        want.push(n);
    }
    assert!(
        want.len() >= 2,
        "the recordings are too small to need two commits: {want:?}"
    );
    assert_eq!(commits.len(), want.len(), "{r}");
    let versions: Vec<u64> = commits
        .iter()
        .map(|c| c["version"].as_u64().unwrap())
        .collect();
    assert_eq!(versions, (2..2 + want.len() as u64).collect::<Vec<_>>());
    assert_eq!(r["version"], 1 + want.len() as u64);
    assert!(
        commits
            .iter()
            .all(|c| c["attempts"] == 1 && c["published"] == true),
        "{r}"
    );
    assert_eq!(r["attempts"], want.len() as u64);
    assert_eq!(
        commits
            .iter()
            .map(|c| c["recordings"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        want
    );
    assert_eq!(
        commits
            .iter()
            .map(|c| c["episodes"].as_u64().unwrap())
            .sum::<u64>(),
        8
    );
    assert_eq!(
        (
            r["episodes_added"].as_u64(),
            r["frames_added"].as_u64(),
            r["total_episodes"].as_u64()
        ),
        (Some(8), Some(12_000), Some(10))
    );
    let held: Vec<u64> = r["recordings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["version"].as_u64().unwrap())
        .collect();
    // Recording i went into the commit its batch made, in order.
    let expected: Vec<u64> = want
        .iter()
        .enumerate()
        .flat_map(|(c, &n)| std::iter::repeat_n(2 + c as u64, n as usize))
        .collect();
    assert_eq!(held, expected);
    let log = json(&collab_data(&[&"log", &ds, &"--json"]));
    assert_eq!(log[0]["version"], 1 + want.len() as u64);
    // Newest first; two episodes per recording.
    for (k, &n) in want.iter().rev().enumerate() {
        assert_eq!(log[k]["episodes_added"], 2 * n, "{log}");
    }

    // The same again: every episode already present, nothing committed; the table says so.
    let out = collab_data(&[&"ingest", &inbox, &"--dataset", &ds, &"--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("already present")
            && table.contains("+0 episodes")
            && table.contains("8 already present"),
        "{table}"
    );
    assert!(!table.contains("as version"), "{table}");
    let out = collab_data(&[
        &"ingest",
        &inbox.join("r0.mcap"),
        &"--dataset",
        &ds,
        &"--quiet",
        &"--json",
    ]);
    let r = json(&out);
    assert_eq!(
        (
            r["recordings"][0]["status"].as_str(),
            r["version"].is_null(),
            r["commits"].as_array().map(Vec::len)
        ),
        (Some("already_present"), true, Some(0))
    );
    assert_eq!(r["recordings"][0]["episodes_skipped"], 2);
    assert_eq!(r["skipped"].as_array().unwrap().len(), 2);
}

#[test]
fn two_writers_at_once_the_loser_rebases_and_its_report_shows_the_extra_attempt() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, _) = dataset(dir.path());
    // A round can miss the race when one process starts late on a loaded machine (then both
    // commit at their first attempt, which is checked too); three rounds at most.
    let mut head = 1;
    for round in 0..3 {
        let mut children = Vec::new();
        for w in 0..2 {
            let p = dir.path().join(format!("r{round}-w{w}.mcap"));
            write(&p, &format!("rec-r{round}-w{w}"), &Spec::default());
            let mut cmd = Command::new(BIN);
            cmd.arg("ingest")
                .arg(&p)
                .arg("--dataset")
                .arg(&ds)
                .args(["--quiet", "--json"]);
            // Both stage on the same HEAD and hold before committing: one must lose the
            // put-if-absent, stage again on the new HEAD and commit next.
            cmd.env("COLLAB_FAULT", "before-commit=sleep:600");
            cmd.stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped());
            children.push(cmd.spawn().unwrap());
        }
        let reports: Vec<Value> = children
            .into_iter()
            .map(|c| {
                let out = c.wait_with_output().unwrap();
                assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
                json(&out)
            })
            .collect();
        let mut versions: Vec<u64> = reports
            .iter()
            .map(|r| r["version"].as_u64().unwrap())
            .collect();
        versions.sort();
        assert_eq!(versions, [head + 1, head + 2]);
        head += 2;
        for r in &reports {
            assert_eq!(r["commits"].as_array().unwrap().len(), 1);
            assert_eq!(r["commits"][0]["attempts"], r["attempts"]);
            assert_eq!(r["commits"][0]["version"], r["version"]);
        }
        let mut attempts: Vec<u64> = reports
            .iter()
            .map(|r| r["attempts"].as_u64().unwrap())
            .collect();
        attempts.sort();
        if attempts == [1, 1] {
            continue;
        }
        assert_eq!(
            attempts,
            [1, 2],
            "one writer lost the race once: {reports:?}"
        );
        let loser = reports.iter().find(|r| r["attempts"] == 2).unwrap();
        assert_eq!(
            loser["version"], head,
            "the rebased writer commits after the winner"
        );
        assert_eq!(
            loser["total_episodes"].as_u64(),
            Some(2 * head),
            "its totals include the winner's episodes"
        );
        return;
    }
    panic!("in three rounds no writer lost the race");
}

#[test]
fn a_retry_reports_episodes_added_and_already_present_separately() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, _) = dataset(dir.path());
    // One bad recording makes the quarantine; then a copy of the first recording (already in
    // the dataset) and a new one are put there by hand.
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"junk").unwrap();
    let out = collab_data(&[&"ingest", &bad, &"--dataset", &ds, &"--quiet", &"--json"]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(json(&out)["recordings"][0]["error_kind"], "not_mcap");
    let q = quarantine(&ds);
    std::fs::copy(dir.path().join("first.mcap"), q.join("dup.mcap")).unwrap();
    write(
        &q.join("new.mcap"),
        "rec-new",
        &Spec {
            episodes: 1,
            ..Spec::default()
        },
    );
    std::fs::remove_file(q.join("bad.mcap")).unwrap();

    let out = collab_data(&[
        &"quarantine",
        &"retry",
        &ds,
        &"--all",
        &"--json",
        &"--quiet",
    ]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "bad.mcap is missing: {}",
        stderr(&out)
    );
    let r = json(&out);
    let by = |n: &str| {
        r["recordings"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["name"] == n)
            .unwrap()
            .clone()
    };
    assert_eq!(
        (
            by("dup.mcap")["status"].as_str(),
            by("dup.mcap")["episodes"].as_u64(),
            by("dup.mcap")["episodes_added"].as_u64(),
            by("dup.mcap")["episodes_skipped"].as_u64()
        ),
        (Some("already_present"), Some(2), Some(0), Some(2))
    );
    assert_eq!(
        (
            by("new.mcap")["status"].as_str(),
            by("new.mcap")["episodes_added"].as_u64()
        ),
        (Some("ingested"), Some(1))
    );
    assert_eq!(by("bad.mcap")["status"], "missing");
    assert!(by("bad.mcap")["error"]
        .as_str()
        .unwrap()
        .contains("not in the quarantine folder"));
    assert_eq!(r["episodes_added"], 1, "submitted 3, added 1: {r}");
    assert_eq!(r["frames_added"], 3);
    assert_eq!(r["skipped"].as_array().unwrap().len(), 2);
    assert_eq!(r["total_episodes"], 3);
    assert_eq!(r["version"], 2);
    assert!(by("dup.mcap")["released"] == true && by("new.mcap")["released"] == true);
    assert!(!q.join("dup.mcap").exists() && !q.join("new.mcap").exists());

    // The table says the same.
    write(
        &q.join("new2.mcap"),
        "rec-new2",
        &Spec {
            episodes: 1,
            ..Spec::default()
        },
    );
    std::fs::copy(dir.path().join("first.mcap"), q.join("dup2.mcap")).unwrap();
    let out = collab_data(&[
        &"quarantine",
        &"retry",
        &ds,
        &"new2.mcap",
        &"dup2.mcap",
        &"--quiet",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("2 accepted and removed from quarantine: +1 episodes as version 3, 2 already present; 0 still quarantined"), "{table}");
}

#[test]
fn a_damaged_dataset_stops_the_run_with_the_repair_command_and_quarantines_nothing_good() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, uids) = dataset(dir.path());
    let second = dir.path().join("second.mcap");
    write(&second, "rec-second", &Spec::default());
    assert!(
        collab_data(&[&"ingest", &second, &"--dataset", &ds, &"--quiet"])
            .status
            .success()
    );
    // The newest commit is lost (what fix 8 found): HEAD is behind what the live tree shows.
    let store = collab_curate::Layout::resolve(&ds).unwrap().store;
    let log = store.join("_collab/log");
    let newest = std::fs::read_dir(&log)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .max()
        .unwrap();
    std::fs::remove_file(&newest).unwrap();

    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    write(&inbox.join("good.mcap"), "rec-good", &Spec::default());
    let out = collab_data(&[&"ingest", &inbox, &"--dataset", &ds, &"--quiet", &"--json"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let r = json(&out);
    let f = &r["failure"];
    assert_eq!(f["kind"], "needs_repair", "{r}");
    let repair = f["repair"].as_str().unwrap();
    assert!(repair.starts_with("collab-data repair "), "{repair}");
    assert!(
        stderr(&out).contains(&format!("hint: repair with `{repair}`")),
        "{}",
        stderr(&out)
    );
    assert_eq!(
        (r["version"].is_null(), r["episodes_added"].as_u64()),
        (true, Some(0))
    );
    assert_eq!(row(&r, "good.mcap")["status"], "not_ingested");
    assert!(row(&r, "good.mcap")["quarantined"].is_null());
    assert!(
        inbox.join("good.mcap").exists(),
        "a good recording is never quarantined for the dataset's fault"
    );
    assert!(!quarantine(&ds).join("good.mcap").exists());
    // The table says it too (exit 2).
    let out = collab_data(&[&"ingest", &inbox, &"--dataset", &ds, &"--quiet"]);
    assert_eq!(out.status.code(), Some(2));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("repair with: collab-data repair")
            && table.contains("1 recording(s) not ingested"),
        "{table}"
    );
    let _ = uids;
}

#[test]
fn a_commit_whose_publish_fails_is_reported_as_committed_with_publishing_pending() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, mut want) = dataset(dir.path());
    let second = dir.path().join("second.mcap");
    want.extend(write(&second, "rec-second", &Spec::default()));
    // Publishing takes the store's publish lock after the commit; a folder where the lock file
    // belongs makes exactly that step fail (as a full disk would), after version 2 is durable.
    let lock = collab_curate::Layout::resolve(&ds)
        .unwrap()
        .store
        .join("_collab/meta.lock");
    let _ = std::fs::remove_file(&lock);
    std::fs::create_dir(&lock).unwrap();

    let out = collab_data(&[&"ingest", &second, &"--dataset", &ds, &"--quiet", &"--json"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let r = json(&out);
    assert_eq!(
        r["version"], 2,
        "the committed version is reported, not 'nothing happened': {r}"
    );
    assert_eq!(r["failure"]["kind"], "publish_pending");
    assert_eq!(r["failure"]["version"], 2);
    assert_eq!(
        r["failure"]["repair"],
        format!("collab-data repair {}", ds.display())
    );
    assert!(r["failure"]["message"]
        .as_str()
        .unwrap()
        .starts_with("version 2 is committed, but publishing it failed"));
    assert_eq!(r["commits"][0]["version"], 2);
    assert_eq!(r["commits"][0]["published"], false);
    assert_eq!(r["recordings"][0]["status"], "publish_pending");
    assert_eq!(r["recordings"][0]["version"], 2);
    assert!(
        r["recordings"][0]["quarantined"].is_null() && second.exists(),
        "a committed recording is not quarantined"
    );
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "hint: repair with `collab-data repair {}`",
            ds.display()
        )),
        "{err}"
    );

    // The table says the same; once the cause is gone, repair makes version 2 visible.
    std::fs::remove_dir(&lock).unwrap();
    std::fs::create_dir(&lock).unwrap();
    let third = dir.path().join("third.mcap");
    write(&third, "rec-third", &Spec::default());
    let out = collab_data(&[&"ingest", &third, &"--dataset", &ds, &"--quiet"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("version 3 is committed, but publishing it is pending")
            && table.contains("repair with: collab-data repair"),
        "{table}"
    );
    std::fs::remove_dir(&lock).unwrap();
    let out = collab_data(&[&"repair", &ds]);
    assert!(out.status.success(), "{}", stderr(&out));
    want.extend(["rec-third-ep0".to_string(), "rec-third-ep1".to_string()]);
    assert_eq!(episode_uids(&ds), want);
}
