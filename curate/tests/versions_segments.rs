//! Log compaction: `gc` packs the commits up to the newest checkpoint into one zstd segment
//! and empties their files; every version still reads, checks out and verifies exactly as
//! before, a writer with a stale view still cannot take a packed version, an interrupted
//! pack leaves every version readable, and a reader opens HEAD from the newest checkpoint's
//! meta without reading its episodes part.

mod common;

use std::path::Path;
use std::time::Duration;

use collab_curate::versions::{self, log, Snapshot};
use collab_curate::{validate, CurateError, Dataset, DatasetReader, DatasetSpec, StoreOptions};
use collab_ingest::Episode;

fn ep(uid: &str, seed: u64, steps: usize) -> Episode {
    common::two_task_episode(uid, seed, steps, 2)
}

fn opts(interval: u64) -> StoreOptions {
    StoreOptions {
        checkpoint_interval: interval,
        ..Default::default()
    }
}

fn create(root: &Path, interval: u64) -> Dataset {
    Dataset::create_with(
        root,
        "local/s",
        &DatasetSpec::for_episode(&ep("x", 1, 1)).unwrap(),
        &opts(interval),
    )
    .unwrap()
}

fn append_n(ds: &mut Dataset, from: u64, n: u64) {
    for i in from..from + n {
        let eps: Vec<Episode> = (0..1 + i % 2)
            .map(|j| ep(&format!("e{i}-{j}"), i * 3 + j, 1 + (i + j) as usize % 3))
            .collect();
        ds.append(&eps).unwrap();
    }
}

/// What a version reads as: its snapshot, and what a reader sees (episode rows, stats).
fn reads(root: &Path, v: u64) -> (Snapshot, Vec<String>, Option<collab_curate::Stats>) {
    let snap = versions::open_log(root).unwrap().snapshot(v).unwrap();
    let r = DatasetReader::open_version(root, v).unwrap();
    let uids = r
        .episodes()
        .unwrap()
        .iter()
        .map(|e| e.collab.as_ref().unwrap().episode_uid.clone())
        .collect();
    (snap, uids, r.stats().unwrap())
}

fn all_reads(root: &Path) -> Vec<(Snapshot, Vec<String>, Option<collab_curate::Stats>)> {
    let head = versions::open_log(root).unwrap().head().unwrap().unwrap();
    (0..=head).map(|v| reads(root, v)).collect()
}

fn log_file(store: &Path, rel: &str) -> Vec<u8> {
    std::fs::read(store.join(rel)).unwrap()
}

fn log_bytes(store: &Path) -> u64 {
    std::fs::read_dir(store.join(log::LOG_DIR))
        .unwrap()
        .flatten()
        .map(|e| e.metadata().unwrap().len())
        .sum()
}

/// gc with no grace period, packing the log.
fn pack_gc(root: &Path) -> collab_curate::versions::GcReport {
    collab_curate::gc_with(
        root,
        &collab_curate::GcOptions {
            grace_period: Duration::ZERO,
            dry_run: false,
            pack_log: true,
        },
    )
    .unwrap()
}

fn assert_verifies(root: &Path) {
    let v = collab_curate::verify(root).unwrap();
    assert!(v.ok(), "{v:#?}");
}

#[test]
fn gc_packs_commits_into_a_segment_and_every_version_still_reads() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root, 5);
    append_n(&mut ds, 0, 23);
    let store = ds.store().to_path_buf();
    let before = all_reads(&root);
    let bytes_before = log_bytes(&store);
    // A writer that staged on version 23 and commits much later.
    let mut stale = Dataset::open_with(&root, &opts(5)).unwrap();
    let staged = stale.write_files(&[ep("late", 999, 2)]).unwrap();

    let commit5 = log_file(&store, &log::commit_path(5));
    // Plain gc leaves the commits as they are (whoever hashes a commit file reads it).
    let g = collab_curate::gc(&root, Duration::ZERO, false).unwrap();
    assert!(g.log_packed.is_none());
    assert_eq!(log_file(&store, &log::commit_path(5)), commit5);

    let g = pack_gc(&root);
    let p = g.log_packed.clone().expect("packed");
    assert_eq!((p.first, p.last, p.commits_packed), (1, 20, 20), "{p:?}");
    // A commit's bytes are still those committed (what a lineage record hashed).
    let log = versions::open_log(&root).unwrap();
    assert_eq!(log.commit_bytes(5).unwrap().unwrap(), commit5);
    assert_eq!(
        log.commit_bytes(22).unwrap().unwrap(),
        log_file(&store, &log::commit_path(22))
    );
    assert!(log.commit_bytes(99).unwrap().is_none());
    assert_eq!(
        p.segment.as_deref(),
        Some(versions::segment::segment_path(1, 20).as_str())
    );
    assert!(p.segment_bytes * 3 < p.commit_bytes, "{p:?}");
    assert!(log_bytes(&store) < bytes_before);
    // Version 0 keeps its commit; 1..=20 are empty files (their names stay taken); the tail
    // after the newest checkpoint is as it was.
    assert!(!log_file(&store, &log::commit_path(0)).is_empty());
    assert!((1..=20).all(|v| log_file(&store, &log::commit_path(v)).is_empty()));
    assert!((21..=23).all(|v| !log_file(&store, &log::commit_path(v)).is_empty()));
    // Checkpoints but the newest two are gone (they are derived).
    assert!(!store.join(log::checkpoint2_path(10)).exists());
    assert!(store.join(log::checkpoint2_path(15)).exists());
    assert!(store.join(log::checkpoint2_path(20)).exists());

    assert_eq!(all_reads(&root), before, "every version reads as before");
    assert_verifies(&root);
    let out = dir.path().join("out");
    for v in [1, 7, 16, 23] {
        let _ = std::fs::remove_dir_all(&out);
        collab_curate::checkout(&root, v, &out).unwrap();
        assert!(validate(&out).is_empty(), "{v}");
        let r = DatasetReader::open(&out).unwrap();
        assert_eq!(
            r.episodes().unwrap().len() as u64,
            before[v as usize].0.info.total_episodes
        );
    }
    // More commits (24..=32), gc again: the stale writer's version 24 is now packed.
    append_n(&mut ds, 23, 9);
    let g = pack_gc(&root);
    let p = g.log_packed.expect("packed");
    assert_eq!((p.first, p.last, p.commits_packed), (1, 30, 10), "{p:?}");
    assert_eq!(
        p.segments_removed,
        vec![versions::segment::segment_path(1, 20)]
    );
    assert!(!store.join(versions::segment::segment_path(1, 20)).exists());
    assert!(log_file(&store, &log::commit_path(24)).is_empty());
    match stale.commit(&staged) {
        Err(CurateError::VersionConflict { version: 24 }) => {}
        other => panic!("a stale writer must not take packed version 24: {other:?}"),
    }
    stale.discard(&staged);
    let after = all_reads(&root);
    assert_eq!(&after[..before.len()], &before[..]);
    assert_verifies(&root);
    // And the dataset grows on: a new writer, a gc with nothing new to pack.
    let mut w = Dataset::open_with(&root, &opts(5)).unwrap();
    append_n(&mut w, 40, 2);
    let g = pack_gc(&root);
    assert_eq!(g.log_packed.unwrap().commits_packed, 0);
    assert_verifies(&root);
    assert_eq!(DatasetReader::open(&root).unwrap().version(), Some(34));
}

#[test]
fn an_interrupted_pack_leaves_every_version_readable_and_gc_finishes_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root, 4);
    append_n(&mut ds, 0, 10);
    let store = ds.store().to_path_buf();
    let saved: Vec<Vec<u8>> = (0..=10)
        .map(|v| log_file(&store, &log::commit_path(v)))
        .collect();
    let before = all_reads(&root);
    pack_gc(&root);
    let seg8 = versions::segment::segment_path(1, 8);
    let seg8_bytes = log_file(&store, &seg8);

    // Killed after writing the segment, before emptying some commit files.
    for v in [3, 5, 8] {
        std::fs::write(store.join(log::commit_path(v)), &saved[v as usize]).unwrap();
    }
    assert_eq!(all_reads(&root), before);
    assert_verifies(&root);
    let g = pack_gc(&root);
    assert_eq!(g.log_packed.unwrap().commits_packed, 3);
    assert!([3, 5, 8]
        .iter()
        .all(|v| log_file(&store, &log::commit_path(*v)).is_empty()));

    // Killed after writing a wider segment, before removing the one it replaces.
    append_n(&mut ds, 10, 4);
    pack_gc(&root);
    assert!(!store.join(&seg8).exists());
    let before = all_reads(&root);
    std::fs::write(store.join(&seg8), &seg8_bytes).unwrap();
    assert_eq!(all_reads(&root), before);
    assert_verifies(&root);
    let g = pack_gc(&root);
    assert_eq!(g.log_packed.unwrap().segments_removed, vec![seg8.clone()]);
    assert!(!store.join(&seg8).exists());

    // A commit file that disagrees with the segment is a problem verify names.
    let seg12 = versions::segment::segment_path(1, 12);
    let mut other = saved[2].clone();
    let at = other.windows(7).position(|w| w == b"\"txn\":\"").unwrap() + 7;
    other[at] = if other[at] == b'0' { b'1' } else { b'0' };
    std::fs::write(store.join(log::commit_path(2)), &other).unwrap();
    let v = collab_curate::verify(&root).unwrap();
    assert!(
        v.problems
            .iter()
            .any(|p| p.file == log::commit_path(2) && p.reason.contains(&seg12)),
        "{v:#?}"
    );
    std::fs::write(store.join(log::commit_path(2)), Vec::<u8>::new()).unwrap();
    assert_verifies(&root);

    // A lost segment: the packed versions cannot be read, and say why.
    std::fs::remove_file(store.join(&seg12)).unwrap();
    let err = versions::open_log(&root).unwrap().get(3).unwrap_err();
    assert!(err.to_string().contains("no segment"), "{err}");
    assert!(!collab_curate::verify(&root).unwrap().ok());
    // HEAD still opens from its checkpoint.
    assert_eq!(DatasetReader::open(&root).unwrap().version(), Some(14));
}

#[test]
fn a_reader_opens_head_without_the_checkpoints_episodes_part() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root, 10);
    append_n(&mut ds, 0, 13);
    let store = ds.store().to_path_buf();
    let want = reads(&root, 13);
    let writer_stats = ds.stats().cloned().map(|s| s.into_stored());
    drop(ds);
    // Damage the episodes part of checkpoint 10: readers never read it.
    let part = store.join(log::checkpoint2_episodes_path(10));
    let mut b = std::fs::read(&part).unwrap();
    let n = b.len();
    b[n / 2] ^= 0xff;
    std::fs::write(&part, b).unwrap();
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(r.version(), Some(13));
    assert_eq!(
        r.episodes().unwrap().len() as u64,
        want.0.info.total_episodes
    );
    assert_eq!(r.stats().unwrap(), writer_stats);
    let out = dir.path().join("out");
    collab_curate::checkout(&root, 13, &out).unwrap();
    assert!(validate(&out).is_empty());
    // A writer needs the episodes (identities, places): it refuses, naming the part, and
    // verify names it too.
    let err = Dataset::open_with(&root, &opts(10)).unwrap_err();
    assert!(
        err.to_string()
            .contains(&log::checkpoint2_episodes_path(10)),
        "{err}"
    );
    assert!(!collab_curate::verify(&root).unwrap().ok());

    // Lost altogether: readers and writers replay from further back, verify names it, and
    // the next writer's refresh writes the checkpoint again.
    std::fs::remove_file(&part).unwrap();
    assert_eq!(reads(&root, 13), want);
    let v = collab_curate::verify(&root).unwrap();
    assert!(
        v.problems
            .iter()
            .any(|p| p.file == log::checkpoint2_path(10) && p.reason.contains("missing")),
        "{v:#?}"
    );
    let mut w = Dataset::open_with(&root, &opts(10)).unwrap();
    w.refresh_meta().unwrap();
    append_n(&mut w, 13, 1);
    assert!(part.is_file());
    assert_verifies(&root);
}
