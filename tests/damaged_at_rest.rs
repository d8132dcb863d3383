//! Datasets damaged at rest, as an outsider breaks them (a log entry deleted, a byte flipped, a
//! file truncated, deleted or copied in), met by the real `collab-data`: an append refuses,
//! naming what is wrong and the command that repairs it, and changes nothing; `verify` never
//! advises deleting data; `repair` fixes what needs no backup. Also: the meta lock's bound, a
//! checkout of an empty version, and `verify` naming a deleted meta/info.json.

mod versions_support;

use collab_curate::Layout;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;
use versions_support::*;

/// A dataset of three versions (one recording each) and a fourth recording to ingest.
fn dataset(dir: &Path) -> (PathBuf, PathBuf) {
    let ds = dir.join("ds");
    for i in 0..3 {
        let rec = dir.join(format!("r{i}.mcap"));
        write_recording(
            &rec,
            &format!("rec-{i}"),
            &[(&format!("e{i}a"), 3), (&format!("e{i}b"), 2)],
        );
        ok(run(ingest_cmd(&ds, &[&rec])));
    }
    let next = dir.join("next.mcap");
    write_recording(&next, "rec-next", &[("n0", 4)]);
    (ds, next)
}

fn store(ds: &Path) -> PathBuf {
    Layout::resolve(ds).unwrap().store
}

/// Every file of the store and live tree with its bytes, and where the live link points.
fn fingerprint(ds: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(dir: &Path, root: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            if e.file_type().unwrap().is_dir() {
                walk(&p, root, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap_or_default(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    let s = store(ds);
    walk(&s, &s, &mut out);
    out.insert(
        "<live link>".into(),
        std::fs::read_link(ds)
            .map(|t| t.display().to_string().into_bytes())
            .unwrap_or_default(),
    );
    out
}

fn cli(args: &[&str], ds: &Path) -> std::process::Output {
    let mut c = Command::new(BIN);
    c.args(&args[..1]).arg(ds).args(&args[1..]);
    c.env_remove("COLLAB_FAULT");
    c.output().unwrap()
}

fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Ingest refuses (exit 2, nothing quarantined), naming `what` and `advice`, and changes nothing.
fn assert_refused(ds: &Path, next: &Path, what: &str, advice: &str) {
    let before = fingerprint(ds);
    let out = run(ingest_cmd(ds, &[next]));
    let msg = text(&out);
    assert_eq!(out.status.code(), Some(2), "{msg}");
    assert!(
        msg.contains(what) && msg.contains(advice),
        "expected {what:?} and {advice:?} in: {msg}"
    );
    assert_eq!(
        fingerprint(ds),
        before,
        "a refused ingest changed the dataset"
    );
}

fn verify_problems(ds: &Path) -> String {
    let out = cli(&["verify"], ds);
    assert_eq!(
        out.status.code(),
        Some(1),
        "verify must call it BROKEN: {}",
        text(&out)
    );
    let msg = text(&out);
    assert!(
        !msg.contains("`gc`") && !msg.contains("gc removes"),
        "verify advises deleting data: {msg}"
    );
    msg
}

#[test]
fn a_deleted_newest_commit_is_refused_and_repair_keeps_its_files_aside() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, next) = dataset(dir.path());
    let newest = store(&ds).join("_collab/log/00000000000000000003.json");
    std::fs::remove_file(&newest).unwrap();
    assert_refused(
        &ds,
        &next,
        "the live path shows version 3, but the log's newest commit is 2",
        "collab-data repair",
    );
    let msg = verify_problems(&ds);
    assert!(msg.contains("lost+found"), "{msg}");
    // repair moves version 3's files aside (the only copy of its episodes), never deletes.
    let out = cli(&["repair", "--json"], &ds);
    assert!(out.status.success(), "{}", text(&out));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rep["version"], 2);
    let aside = store(&ds).join(rep["lost_found"].as_str().unwrap());
    assert!(
        aside.join("data/chunk-000/file-002.parquet").is_file(),
        "{rep:#}"
    );
    // Then appends work again, and the dataset checks end to end.
    ok(run(ingest_cmd(&ds, &[&next])));
    let c = check(&ds);
    assert_eq!(c.head, 3);
    assert_eq!(c.keys.last().unwrap(), "rec-next/n0");
}

#[test]
fn a_flipped_byte_in_a_data_file_is_refused_and_only_a_backup_fixes_it() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, next) = dataset(dir.path());
    std::thread::sleep(Duration::from_millis(20)); // a later modification time than the seal's
    let f = ds.join("data/chunk-000/file-001.parquet");
    let mut bytes = std::fs::read(&f).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x01;
    std::fs::write(&f, bytes).unwrap();
    assert_refused(&ds, &next, "data/chunk-000/file-001.parquet", "restore");
    let msg = verify_problems(&ds);
    assert!(
        msg.contains("data/chunk-000/file-001.parquet") && msg.contains("blake3"),
        "{msg}"
    );
    let out = cli(&["repair"], &ds);
    assert_eq!(
        out.status.code(),
        Some(1),
        "repair cannot fix lost bytes: {}",
        text(&out)
    );
    assert!(
        text(&out).contains("NOT repaired: data/chunk-000/file-001.parquet"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_truncated_episodes_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, next) = dataset(dir.path());
    let f = ds.join("meta/episodes/chunk-000/file-002.parquet");
    let len = std::fs::metadata(&f).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&f)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    assert_refused(
        &ds,
        &next,
        "meta/episodes/chunk-000/file-002.parquet",
        "restore",
    );
    verify_problems(&ds);
}

#[test]
fn a_data_file_deleted_from_the_live_tree_is_refused_and_repair_relinks_it() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, next) = dataset(dir.path());
    std::fs::remove_file(ds.join("data/chunk-000/file-000.parquet")).unwrap();
    assert_refused(
        &ds,
        &next,
        "data/chunk-000/file-000.parquet",
        "collab-data repair",
    );
    verify_problems(&ds);
    let out = cli(&["repair"], &ds);
    assert!(out.status.success(), "{}", text(&out));
    assert!(ds.join("data/chunk-000/file-000.parquet").is_file());
    ok(run(ingest_cmd(&ds, &[&next])));
    assert_eq!(check(&ds).head, 4);
}

#[test]
fn a_data_file_deleted_from_the_store_and_the_tree_is_refused_as_lost() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, next) = dataset(dir.path());
    std::fs::remove_file(ds.join("data/chunk-000/file-000.parquet")).unwrap();
    std::fs::remove_file(store(&ds).join("data/chunk-000/file-000.parquet")).unwrap();
    assert_refused(&ds, &next, "data/chunk-000/file-000.parquet", "restore");
    let msg = verify_problems(&ds);
    assert!(msg.contains("data/chunk-000/file-000.parquet"), "{msg}");
}

#[test]
fn a_stray_parquet_copied_into_data_is_refused_and_repair_moves_it_aside() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, next) = dataset(dir.path());
    // What LeRobot would then serve in place of the next version's episodes.
    std::fs::copy(
        ds.join("data/chunk-000/file-000.parquet"),
        ds.join("data/chunk-000/file-003.parquet"),
    )
    .unwrap();
    assert_refused(
        &ds,
        &next,
        "data/chunk-000/file-003.parquet",
        "collab-data repair",
    );
    let msg = verify_problems(&ds);
    assert!(msg.contains("LeRobot would load it"), "{msg}");
    let out = cli(&["repair"], &ds);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!ds.join("data/chunk-000/file-003.parquet").exists());
    ok(run(ingest_cmd(&ds, &[&next])));
    let c = check(&ds);
    assert_eq!((c.head, c.keys.len()), (4, 7));
}

#[test]
fn verify_names_a_deleted_meta_info_json() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, _) = dataset(dir.path());
    std::fs::remove_file(ds.join("meta/info.json")).unwrap();
    let msg = verify_problems(&ds);
    let first = msg
        .lines()
        .find(|l| l.contains("meta/info.json"))
        .unwrap_or_default();
    assert!(
        first.contains("missing from the live tree"),
        "the first word on it names the cause: {msg}"
    );
    assert!(cli(&["repair"], &ds).status.success());
    assert!(ds.join("meta/info.json").is_file());
    assert!(cli(&["verify"], &ds).status.success());
}

#[test]
fn a_checkout_of_the_empty_version_zero_says_why_it_cannot_load() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, _) = dataset(dir.path());
    let out = Command::new(BIN)
        .args(["checkout", &format!("{}@0", ds.display()), "--out"])
        .arg(dir.path().join("v0"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out)
            .contains("version 0 holds no episodes, and LeRobot cannot load an empty dataset"),
        "{}",
        text(&out)
    );
    assert!(!dir.path().join("v0").exists());
}

#[test]
fn a_writer_never_waits_unbounded_for_a_stalled_one() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, next) = dataset(dir.path());
    // Another process stalled inside publish holds the lock (here: this test).
    let lock = std::fs::File::create(store(&ds).join("_collab/meta.lock")).unwrap();
    lock.lock().unwrap();
    let mut cmd = ingest_cmd(&ds, &[&next]);
    cmd.env("COLLAB_LOCK_TIMEOUT_S", "0.5");
    let started = std::time::Instant::now();
    let out = run(cmd);
    let msg = text(&out);
    assert_eq!(out.status.code(), Some(2), "{msg}");
    assert!(
        started.elapsed() < Duration::from_secs(30),
        "waited {:?}",
        started.elapsed()
    );
    assert!(msg.contains("another writer has held this lock"), "{msg}");
    // The commit itself landed; the next writer publishes it once the lock is free.
    assert!(msg.contains("version 4 is committed"), "{msg}");
    drop(lock);
    let c = check(&ds);
    assert_eq!((c.head, c.keys.len()), (4, 7));
}
