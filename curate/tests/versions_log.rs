//! The commit log in-process: exactly-once appends, conflicting re-sends, a deterministic
//! race between two writers, checkpoints and HEAD resolution, adoption of a dataset without a
//! log, checkout / diff / verify / gc.

mod common;

use std::path::Path;
use std::time::Duration;

use collab_curate::versions::{self, fault, log, FileKind, Operation};
use collab_curate::{validate, CurateError, Dataset, DatasetReader, DatasetSpec};
use collab_ingest::Episode;
use common::{episode, EpisodeOpts};

fn opts(steps: usize, instruction: &str) -> EpisodeOpts {
    EpisodeOpts {
        steps,
        instruction: instruction.into(),
        cameras: vec![("main".into(), 8, 6)],
        ..Default::default()
    }
}

fn ep(uid: &str, seed: u64, steps: usize) -> Episode {
    episode(
        uid,
        seed,
        &opts(
            steps,
            if seed.is_multiple_of(2) {
                "task even"
            } else {
                "task odd"
            },
        ),
    )
}

fn create(root: &Path) -> Dataset {
    Dataset::create(
        root,
        "local/v",
        &DatasetSpec::for_episode(&ep("x", 1, 1)).unwrap(),
    )
    .unwrap()
}

fn keys(r: &DatasetReader) -> Vec<String> {
    r.episodes()
        .unwrap()
        .iter()
        .map(|e| e.collab.as_ref().unwrap().episode_uid.clone())
        .collect()
}

#[test]
fn a_resent_episode_is_skipped_and_reported_and_a_changed_one_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root);
    let (a, b) = (ep("a", 1, 3), ep("b", 1, 2));
    let r1 = ds.append(&[a.clone(), b.clone()]).unwrap();
    assert_eq!(r1.version, Some(1));
    assert!(r1.skipped.is_empty());

    // Same episodes again, plus a new one and a duplicate within the input.
    let c = ep("c", 2, 4);
    let r2 = ds
        .append(&[b.clone(), c.clone(), c.clone(), a.clone()])
        .unwrap();
    assert_eq!(r2.version, Some(2));
    assert_eq!(r2.episodes.len(), 1);
    assert_eq!(r2.episodes[0].uid, "c");
    assert_eq!(r2.episodes[0].episode_index, 2);
    let why: Vec<(&str, &str, Option<u64>)> = r2
        .skipped
        .iter()
        .map(|s| (s.episode_uid.as_str(), s.reason, s.version))
        .collect();
    assert_eq!(
        why,
        vec![
            ("b", "already committed", Some(1)),
            ("c", "given twice", None),
            ("a", "already committed", Some(1))
        ]
    );

    // All of it already there: no commit at all.
    let r3 = ds.append(&[a.clone(), c.clone()]).unwrap();
    assert_eq!(r3.version, None);
    assert_eq!(r3.skipped.len(), 2);
    assert_eq!(versions::open_log(&root).unwrap().head().unwrap(), Some(2));

    // Same uid, other content: refused, nothing written.
    let before = common::snapshot(&root);
    let mut changed = b.clone();
    changed.content_hash[0] ^= 1;
    let err = ds.append(&[ep("d", 3, 2), changed]).unwrap_err();
    assert!(matches!(err, CurateError::EpisodeConflict { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("episode `b` of recording `rec-1` was committed in version 1"),
        "{msg}"
    );
    assert!(msg.contains("same uid, different content"), "{msg}");
    assert_eq!(
        common::snapshot(&root),
        before,
        "a refused append changes nothing"
    );

    // Identity is recording uid + episode uid: the same uid in another recording is another episode.
    let mut other = a.clone();
    other.recording_uid = "rec-other".into();
    other.content_hash[0] ^= 1;
    assert_eq!(ds.append(&[other]).unwrap().version, Some(3));

    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(keys(&r), ["a", "b", "c", "a"]);
    assert!(validate(&root).is_empty());
    assert!(collab_curate::verify(&root).unwrap().ok());
}

#[test]
fn two_writers_racing_for_a_version_one_wins_the_other_rebases() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w1 = create(&root);
    w1.append(&[ep("base", 1, 2)]).unwrap();
    let mut w2 = Dataset::open(&root).unwrap();

    // Both stage on version 1 with the same file names.
    let s1 = w1.write_files(&[ep("one", 2, 3)]).unwrap();
    let s2 = w2.write_files(&[ep("two", 3, 4)]).unwrap();
    assert_eq!(s1.data_files, s2.data_files);
    assert_eq!(s1.base_version, 1);
    assert_eq!(w1.commit(&s1).unwrap(), 2);
    // The loser's staged files hold episode_index 1 and index 2.., now wrong: refused.
    let err = w2.commit(&s2).unwrap_err();
    assert!(
        matches!(err, CurateError::VersionConflict { version: 2 }),
        "{err}"
    );
    w2.discard(&s2);
    // `append` re-stages on the new HEAD (renumbered, new names) and commits version 3,
    // before w1 has even moved its files into place.
    let rep = w2.append(&[ep("two", 3, 4)]).unwrap();
    assert_eq!(rep.version, Some(3));
    assert_eq!(rep.episodes[0].episode_index, 2);
    assert_eq!(rep.episodes[0].dataset_from_index, 5);
    assert_eq!(rep.data_files, vec!["data/chunk-000/file-002.parquet"]);
    // w2's refresh also moved w1's committed files into place.
    w1.refresh_meta().unwrap();
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(keys(&r), ["base", "one", "two"]);
    let f = r.frames(2).unwrap();
    assert_eq!(f.index, (5..9).collect::<Vec<_>>());
    assert_eq!(f.episode_index, 2);
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{:#?}", v.problems);
}

#[test]
fn checkpoints_keep_resolving_head_and_opening_flat() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root);
    for i in 0..25u64 {
        ds.append(&[ep(&format!("e{i}"), i, 1 + (i % 3) as usize)])
            .unwrap();
    }
    let l = versions::open_log(&root).unwrap();
    assert_eq!(l.head().unwrap(), Some(25));
    assert_eq!(l.last_checkpoint().unwrap(), Some(20));
    for v in [10, 20] {
        let store = common::store(&root);
        assert!(
            store.join(log::checkpoint2_path(v)).is_file()
                && store.join(log::checkpoint2_episodes_path(v)).is_file(),
            "checkpoint {v}"
        );
    }
    // A snapshot from a checkpoint equals one replayed from version 0.
    let from_cp = l.snapshot(25).unwrap();
    let mut replayed = versions::Snapshot::from_first(&l.get(0).unwrap()).unwrap();
    l.advance(&mut replayed, 25).unwrap();
    assert_eq!(from_cp, replayed);
    assert_eq!(l.snapshot(13).unwrap().episodes.len(), 13);
    // Opening still works with the early commits gone (it only reads the checkpoint and after).
    for v in 1..20 {
        std::fs::remove_file(common::store(&root).join(log::commit_path(v))).unwrap();
    }
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(r.version(), Some(25));
    assert_eq!(r.episodes().unwrap().len(), 25);
    let mut ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.append(&[ep("late", 99, 2)]).unwrap().version, Some(26));
}

#[test]
fn a_dataset_without_a_log_is_adopted_as_version_zero() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root);
    ds.append(&[ep("a", 1, 3), ep("b", 2, 2)]).unwrap();
    ds.append(&[ep("c", 3, 2)]).unwrap();
    drop(ds);
    // As if written before versions existed: a plain copy of what the live path shows.
    let root = dir.path().join("plain");
    common::copy_tree(&dir.path().join("ds"), &root);
    std::fs::write(root.join("meta/collab.json"), br#"{"repo_id": "local/v"}"#).unwrap();
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(r.version(), None, "readers never write a log");
    assert!(!root.join("_collab").exists());

    let mut ds = Dataset::open(&root).unwrap();
    assert_eq!(
        ds.version(),
        None,
        "adopted by the first append, not by opening"
    );
    let before = common::snapshot(&root);
    assert!(ds
        .append(&[
            ep("d", 4, 1),
            episode(
                "w",
                5,
                &EpisodeOpts {
                    state_dim: 3,
                    ..opts(1, "x")
                }
            )
        ])
        .is_err());
    assert_eq!(
        common::snapshot(&root),
        before,
        "a refused append leaves it byte-identical"
    );
    // Re-sending an adopted episode is a no-op.
    let rep = ds.append(&[ep("b", 2, 2), ep("d", 4, 1)]).unwrap();
    assert_eq!((rep.version, rep.skipped.len()), (Some(1), 1));
    let l = versions::open_log(&root).unwrap();
    let v0 = l.get(0).unwrap();
    assert_eq!(v0.operation, Operation::Adopt);
    assert_eq!(v0.episodes_added.len(), 3);
    assert_eq!(
        v0.files_added
            .iter()
            .filter(|f| f.kind == FileKind::Data)
            .count(),
        2
    );
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(keys(&r), ["a", "b", "c", "d"]);
    assert!(collab_curate::verify(&root).unwrap().ok());
}

#[test]
fn checkout_gives_exactly_an_old_version_and_diff_says_what_changed() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root);
    ds.append(&[ep("a", 1, 3)]).unwrap();
    ds.append(&[ep("b", 2, 4), ep("c", 3, 2)]).unwrap();
    ds.append(&[ep("d", 4, 5)]).unwrap();

    let out = dir.path().join("at1");
    let rep = versions::checkout(&root, 1, &out).unwrap();
    assert_eq!((rep.version, rep.episodes, rep.frames), (1, 1, 3));
    assert_eq!(rep.linked, 2);
    let r = DatasetReader::open(&out).unwrap();
    assert_eq!(r.version(), None, "a checkout is a plain LeRobot root");
    assert_eq!(keys(&r), ["a"]);
    assert_eq!(r.info().total_frames, 3);
    assert_eq!(r.tasks(), &["task odd"]);
    assert!(validate(&out).is_empty(), "{:#?}", validate(&out));
    // Hard links: the same inode as the dataset's file.
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let f = "data/chunk-000/file-000.parquet";
        assert_eq!(
            std::fs::metadata(root.join(f)).unwrap().ino(),
            std::fs::metadata(out.join(f)).unwrap().ino()
        );
    }
    // Its frames are the dataset's frames of that episode.
    let head = DatasetReader::open(&root).unwrap();
    assert_eq!(r.frames(0).unwrap(), head.frames(0).unwrap());
    // The stats are version 1's, not HEAD's.
    assert_eq!(r.stats().unwrap().unwrap().get("index").unwrap().count, 3);
    assert!(
        versions::checkout(&root, 1, &out).is_err(),
        "never into a non-empty folder"
    );
    assert!(versions::checkout(&root, 9, dir.path().join("x")).is_err());

    let d = versions::diff(&root, 1, 3).unwrap();
    let added: Vec<&str> = d
        .episodes_added
        .iter()
        .map(|e| e.episode_uid.as_str())
        .collect();
    assert_eq!(added, ["b", "c", "d"]);
    assert_eq!(d.added.frames, 11);
    assert_eq!(d.tasks_added, ["task even"]);
    // expert_every 4: steps 4..: 1 expert frame in b (4 steps), 1 in d (5 steps), 0 in c.
    assert_eq!(d.added.expert_frames, Some(2));
    assert_eq!(d.added.policy_frames, Some(9));
    assert!(d.episodes_removed.is_empty());
    let back = versions::diff(&root, 3, 1).unwrap();
    assert_eq!(back.episodes_removed.len(), 3);
    assert!(back.episodes_added.is_empty());
}

#[test]
fn verify_finds_corruption_and_gc_removes_only_what_no_commit_names() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root);
    ds.append(&[ep("a", 1, 3)]).unwrap();
    // An interrupted append: staged, never committed.
    fault::inject(Some("before-commit"));
    assert!(ds.append(&[ep("b", 2, 2)]).unwrap_err().is_injected_fault());
    fault::inject(None);
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{:#?}", v.problems);
    assert!(
        v.notes.iter().any(|n| n.contains("staging")),
        "{:?}",
        v.notes
    );
    // A stray file LeRobot would load.
    std::fs::copy(
        root.join("data/chunk-000/file-000.parquet"),
        root.join("data/chunk-000/file-009.parquet"),
    )
    .unwrap();
    let v = collab_curate::verify(&root).unwrap();
    assert!(
        v.problems
            .iter()
            .any(|p| p.file == "data/chunk-000/file-009.parquet"),
        "{:#?}",
        v.problems
    );

    // An append refuses to build on it, naming the file and the command that repairs it.
    let err = Dataset::open(&root)
        .unwrap()
        .append(&[ep("c", 3, 2)])
        .unwrap_err();
    assert_eq!(err.kind(), "needs_repair");
    let msg = err.to_string();
    assert!(
        msg.contains("file-009.parquet") && msg.contains("collab-data repair"),
        "{msg}"
    );

    // gc deletes only what no commit needs (the uncommitted staging), never the stray: it
    // could be the only copy of something. Young: kept by default; a dry run removes nothing.
    // (Older versions' trees, hard links only, are gc's to remove too.)
    let staging = |items: &[collab_curate::versions::GcItem]| {
        items
            .iter()
            .filter(|i| i.path.starts_with("_collab/staging/"))
            .count()
    };
    let only_staging_and_trees = |items: &[collab_curate::versions::GcItem]| {
        items
            .iter()
            .all(|i| i.path.starts_with("_collab/staging/") || i.path.starts_with("_collab/trees/"))
    };
    let g = collab_curate::gc(&root, Duration::from_secs(3600), false).unwrap();
    assert!(g.removed.is_empty() && staging(&g.kept) == 1, "{g:#?}");
    let g = collab_curate::gc(&root, Duration::ZERO, true).unwrap();
    assert!(
        staging(&g.removed) == 1 && only_staging_and_trees(&g.removed),
        "{g:#?}"
    );
    let g = collab_curate::gc(&root, Duration::ZERO, false).unwrap();
    assert!(
        staging(&g.removed) == 1 && only_staging_and_trees(&g.removed),
        "{g:#?}"
    );
    assert!(root.join("data/chunk-000/file-009.parquet").exists());
    // repair moves it aside (with the tree it was in) and rebuilds the live tree.
    let rep = collab_curate::repair(&root, &Default::default()).unwrap();
    assert!(rep.unrepaired.is_empty(), "{rep:#?}");
    assert!(!root.join("data/chunk-000/file-009.parquet").exists());
    assert!(root.join("data/chunk-000/file-000.parquet").exists());
    let aside = common::store(&root).join(rep.lost_found.as_ref().unwrap());
    let mut kept = Vec::new();
    collab_curate::versions::consistency::files_under(&aside, "trees", &mut kept);
    assert!(
        kept.iter()
            .any(|f| f.ends_with("data/chunk-000/file-009.parquet")),
        "{kept:?}"
    );
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok() && v.notes.is_empty(), "{v:#?}");

    // A flipped bit in a committed file.
    let f = root.join("data/chunk-000/file-000.parquet");
    let mut bytes = std::fs::read(&f).unwrap();
    bytes[100] ^= 0x40;
    std::fs::write(&f, bytes).unwrap();
    let v = collab_curate::verify(&root).unwrap();
    assert!(
        v.problems
            .iter()
            .any(|p| p.file == "data/chunk-000/file-000.parquet" && p.reason.contains("blake3")),
        "{:#?}",
        v.problems
    );
}

#[test]
fn a_crash_between_commit_and_meta_is_finished_by_the_next_reader() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root);
    ds.append(&[ep("a", 1, 3)]).unwrap();
    for point in [
        "after-commit",
        "mid-publish",
        "after-publish",
        "mid-meta",
        "after-meta",
    ] {
        let n = DatasetReader::open(&root)
            .unwrap()
            .episodes()
            .unwrap()
            .len();
        let mut w = Dataset::open(&root).unwrap();
        fault::inject(Some(point));
        let err = w
            .append(&[ep(&format!("after-{point}"), 7, 2)])
            .unwrap_err();
        fault::inject(None);
        assert!(err.is_injected_fault(), "{point}: {err}");
        drop(w);
        // The commit exists, meta/ is behind it.
        assert!(collab_curate::versions::has_log(&root));
        let r = DatasetReader::open(&root).unwrap();
        assert_eq!(r.episodes().unwrap().len(), n + 1, "{point}");
        assert!(
            validate(&root).is_empty(),
            "{point}: {:#?}",
            validate(&root)
        );
        let v = collab_curate::verify(&root).unwrap();
        assert!(v.ok() && !v.repaired, "{point}: {v:#?}");
    }
}

#[test]
fn a_writer_finishes_what_another_one_crashed_on() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut a = create(&root);
    a.append(&[ep("a", 1, 3)]).unwrap();
    let mut b = Dataset::open(&root).unwrap();
    fault::inject(Some("after-commit"));
    assert!(b.append(&[ep("b", 2, 2)]).unwrap_err().is_injected_fault());
    fault::inject(None);
    drop(b);
    // `a` never reopened: its own append must also move b's committed files into place.
    a.append(&[ep("c", 3, 2)]).unwrap();
    let before: Vec<_> = common::snapshot(&root).into_keys().collect();
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(keys(&r), ["a", "b", "c"]);
    for i in 0..3 {
        r.frames(i).unwrap();
    }
    let after: Vec<_> = common::snapshot(&root).into_keys().collect();
    assert_eq!(before, after, "nothing was left for the reader to repair");
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
}

#[test]
fn meta_files_a_power_cut_tore_are_rebuilt_from_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root);
    ds.append(&[ep("a", 1, 3), ep("b", 2, 2)]).unwrap();
    let good: Vec<_> = ["meta/info.json", "meta/stats.json", "meta/tasks.parquet"]
        .iter()
        .map(|f| std::fs::read(root.join(f)).unwrap())
        .collect();
    for (i, f) in ["meta/info.json", "meta/stats.json", "meta/tasks.parquet"]
        .iter()
        .enumerate()
    {
        // meta/ is written without fsync; the marker's hash catches a file that did not survive.
        std::fs::write(root.join(f), &good[i][..good[i].len() / 2]).unwrap();
        let v = collab_curate::verify(&root).unwrap();
        assert!(!v.ok(), "{f}: {v:#?}");
        assert!(
            v.problems
                .iter()
                .any(|p| p.file == *f || p.file == "meta/collab.json"),
            "{f}: {:#?}",
            v.problems
        );
        let rep = collab_curate::repair(&root, &Default::default()).unwrap();
        assert!(
            rep.actions
                .iter()
                .any(|a| a.contains("rebuilt the live tree")),
            "{rep:#?}"
        );
        assert!(collab_curate::verify(&root).unwrap().ok());
        assert_eq!(
            std::fs::read(root.join(f)).unwrap(),
            good[i],
            "{f} rebuilt byte for byte"
        );
    }
}
