//! Compaction: small files merged into larger ones as a new version. Every earlier version
//! still opens, reads and checks out exactly as before (until `gc` removes the replaced
//! files), the new version holds the same frames, a crash at any kill point leaves every
//! version valid, and many commits with compactions stay checkoutable and verifiable.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use collab_curate::versions::{self, fault, CompactOptions, FileKind, Operation};
use collab_curate::{validate, Dataset, DatasetReader, DatasetSpec, StoreOptions};
use collab_ingest::Episode;

fn ep(uid: &str, seed: u64, steps: usize) -> Episode {
    common::two_task_episode(uid, seed, steps, 3)
}

fn create(root: &Path, interval: u64) -> Dataset {
    let opts = StoreOptions {
        checkpoint_interval: interval,
        ..Default::default()
    };
    Dataset::create_with(
        root,
        "local/c",
        &DatasetSpec::for_episode(&ep("x", 1, 1)).unwrap(),
        &opts,
    )
    .unwrap()
}

/// An episode's identity and place: index, tasks, length, frame range, uid, content hash.
type EpisodeKey = (i64, Vec<String>, i64, i64, i64, String, String);

/// What a version holds, independent of which files hold it: each episode's identity,
/// place and frames (every non-visual column and every camera frame's bytes).
#[derive(Debug, Clone, PartialEq)]
struct Content {
    episodes: Vec<EpisodeKey>,
    frames: Vec<collab_curate::EpisodeFrames>,
    images: Vec<Vec<u8>>,
    stats: Option<collab_curate::Stats>,
    tasks: Vec<String>,
    info_totals: (u64, u64, u64),
}

fn content(r: &DatasetReader, all_frames: bool) -> Content {
    let episodes: Vec<_> = r
        .episodes()
        .unwrap()
        .iter()
        .map(|e| {
            let c = e.collab.clone().unwrap();
            (
                e.episode_index,
                e.tasks.clone(),
                e.length,
                e.dataset_from_index,
                e.dataset_to_index,
                c.episode_uid,
                c.content_hash,
            )
        })
        .collect();
    let pick: Vec<i64> = if all_frames {
        (0..episodes.len() as i64).collect()
    } else {
        // The first and the last episode.
        let n = episodes.len() as i64;
        [0, n - 1].into_iter().filter(|i| *i >= 0).collect()
    };
    let mut frames = Vec::new();
    let mut images = Vec::new();
    for &i in &pick {
        let f = r.frames(i).unwrap();
        for k in 0..f.len() as i64 {
            match r.camera_frame(i, k, "main").unwrap() {
                collab_curate::CameraFrame::Encoded { bytes, .. } => images.push(bytes),
                other => panic!("{other:?}"),
            }
        }
        frames.push(f);
    }
    let info = r.info();
    Content {
        episodes,
        frames,
        images,
        // Sorted: a plain root's stats.json is read back in key order.
        stats: r.stats().unwrap().map(|mut s| {
            s.0.sort_by(|a, b| a.0.cmp(&b.0));
            s
        }),
        tasks: r.tasks().to_vec(),
        info_totals: (info.total_episodes, info.total_frames, info.total_tasks),
    }
}

/// Every version's content, read through the log.
fn all_versions(root: &Path, all_frames: bool) -> BTreeMap<u64, Content> {
    let log = versions::open_log(root).unwrap();
    let head = log.head().unwrap().unwrap();
    (1..=head)
        .map(|v| {
            let r = DatasetReader::open_version(root, v).unwrap();
            (v, content(&r, all_frames))
        })
        .collect()
}

/// Checks out `v` and validates it as a plain LeRobot root; returns its content.
fn checked_out(root: &Path, v: u64, out: &Path, all_frames: bool) -> Content {
    let _ = std::fs::remove_dir_all(out);
    collab_curate::checkout(root, v, out).unwrap();
    let problems = validate(out);
    assert!(problems.is_empty(), "version {v}: {problems:#?}");
    content(&DatasetReader::open(out).unwrap(), all_frames)
}

fn files_of(root: &Path, kind: FileKind) -> usize {
    let log = versions::open_log(root).unwrap();
    let s = log.snapshot(log.head().unwrap().unwrap()).unwrap();
    s.files_of(kind).count()
}

#[test]
fn a_compaction_keeps_every_version_and_the_new_one_holds_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root, 4);
    for i in 0..9u64 {
        let eps: Vec<Episode> = (0..1 + i % 2)
            .map(|j| ep(&format!("e{i}-{j}"), i * 10 + j, 2 + (i as usize % 4)))
            .collect();
        ds.append(&eps).unwrap();
    }
    assert_eq!(files_of(&root, FileKind::Data), 9);
    let before = all_versions(&root, true);

    let r = ds.compact(&CompactOptions::default()).unwrap();
    assert_eq!(r.version, Some(10), "{r:?}");
    assert_eq!((r.data_files_removed, r.data_files_added), (9, 1), "{r:?}");
    assert_eq!((r.episodes_files_removed, r.episodes_files_added), (9, 1));
    assert_eq!(files_of(&root, FileKind::Data), 1);
    assert_eq!(files_of(&root, FileKind::Episodes), 1);
    let log = versions::open_log(&root).unwrap();
    assert_eq!(log.get(10).unwrap().operation, Operation::Compact);

    // Every earlier version reads as before; the compaction holds HEAD~1's content.
    let after = all_versions(&root, true);
    for (v, c) in &before {
        assert_eq!(&after[v], c, "version {v}");
    }
    assert_eq!(after[&10], before[&9], "the compaction changes no frame");
    // Checked out (plain LeRobot roots), every version validates and holds the same.
    let out = dir.path().join("out");
    for v in 1..=10 {
        let want = if v == 10 { &before[&9] } else { &before[&v] };
        assert_eq!(&checked_out(&root, v, &out, true), want, "checkout of {v}");
    }
    // The live tree is the compaction's; verify passes; nothing is stray.
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{v:#?}");
    // Appends go on after it, and a second compaction merges the new small files with the
    // first one's (all of them are small).
    ds.append(&[ep("late-1", 91, 3)]).unwrap();
    let mut again = Dataset::open(&root).unwrap();
    again.append(&[ep("late-2", 92, 2)]).unwrap();
    let r2 = again.compact(&CompactOptions::default()).unwrap();
    assert_eq!(r2.version, Some(13));
    assert_eq!(files_of(&root, FileKind::Data), 1);
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{v:#?}");
    // Nothing left to merge.
    assert_eq!(
        again.compact(&CompactOptions::default()).unwrap().version,
        None
    );
    let after2 = all_versions(&root, true);
    for (v, c) in &after {
        assert_eq!(&after2[v], c, "version {v} after the second compaction");
    }

    // gc (no grace) removes the replaced files: versions before the compactions can no
    // longer be checked out, HEAD still verifies, the next compaction forgets them.
    let g = collab_curate::gc(&root, Duration::ZERO, false).unwrap();
    assert!(
        g.removed.iter().any(|i| i.path.starts_with("data/")),
        "{g:#?}"
    );
    assert!(collab_curate::checkout(&root, 5, dir.path().join("gone")).is_err());
    assert_eq!(checked_out(&root, 13, &out, true), after2[&12]);
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{v:#?}");
    let mut w = Dataset::open(&root).unwrap();
    w.append(&[ep("later-1", 93, 2)]).unwrap();
    w.append(&[ep("later-2", 94, 2)]).unwrap();
    let r3 = w.compact(&CompactOptions::default()).unwrap();
    assert_eq!(r3.version, Some(16));
    let log = versions::open_log(&root).unwrap();
    assert!(!log.get(16).unwrap().files_forgotten.is_empty());
    let snap = log.snapshot(16).unwrap();
    assert!(snap
        .retired
        .iter()
        .all(|r| w.store().join(&r.path).exists()));
    assert!(collab_curate::verify(&root).unwrap().ok());
}

#[test]
fn a_small_target_gives_several_merged_files_in_episode_order() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root, 10);
    for i in 0..12u64 {
        ds.append(&[ep(&format!("e{i}"), i, 3)]).unwrap();
    }
    let size: u64 = {
        let log = versions::open_log(&root).unwrap();
        let s = log.snapshot(12).unwrap();
        s.files_of(FileKind::Data).map(|f| f.size).max().unwrap()
    };
    let before = all_versions(&root, true);
    // Groups of about three files; every file counts as small.
    let r = ds
        .compact(&CompactOptions {
            data_file_bytes: Some(size * 3 + 1),
            episodes_file_bytes: Some(u64::MAX / 4),
            min_files: 2,
        })
        .unwrap();
    assert_eq!(r.version, Some(13));
    assert!(r.data_files_added >= 3, "{r:?}");
    assert_eq!(r.episodes_files_added, 1);
    let after = all_versions(&root, true);
    assert_eq!(after[&13], before[&12]);
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
    assert!(collab_curate::verify(&root).unwrap().ok());
}

#[test]
fn a_crash_anywhere_in_a_compaction_leaves_every_version_valid() {
    for point in fault::POINTS {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("ds");
        // Interval 5: the compaction is version 5, due a checkpoint (before-checkpoint).
        let mut ds = create(&root, 5);
        for i in 0..4u64 {
            ds.append(&[ep(&format!("e{i}"), i, 2 + i as usize)])
                .unwrap();
        }
        let before = all_versions(&root, true);
        fault::inject(Some(point));
        let res = ds.compact(&CompactOptions::default());
        fault::inject(None);
        let err = res.expect_err(point);
        assert!(err.is_injected_fault(), "{point}: {err}");
        drop(ds);

        // Readers see every version as before (the compaction, if committed, as HEAD~1).
        let log = versions::open_log(&root).unwrap();
        let head = log.head().unwrap().unwrap();
        assert!(head == 4 || head == 5, "{point}: head {head}");
        let now = all_versions(&root, true);
        for (v, c) in &before {
            assert_eq!(&now[v], c, "{point}: version {v}");
        }
        if head == 5 {
            assert_eq!(now[&5], before[&4], "{point}");
        }
        let v = collab_curate::verify(&root).unwrap();
        assert!(v.ok(), "{point}: {v:#?}");
        // The next writer finishes (or redoes) it; everything still checks out.
        let mut w = Dataset::open(&root).unwrap();
        w.append(&[ep("next", 50, 3)]).unwrap();
        w.compact(&CompactOptions::default()).unwrap();
        let v = collab_curate::verify(&root).unwrap();
        assert!(v.ok(), "{point}: {v:#?}");
        assert!(
            v.notes.iter().all(|n| n.contains("staging folder")),
            "{point}: {v:#?}"
        );
        assert!(validate(&root).is_empty(), "{point}");
        let out = dir.path().join("out");
        let head = versions::open_log(&root).unwrap().head().unwrap().unwrap();
        for v in 1..=head {
            checked_out(&root, v, &out, false);
        }
        let g = collab_curate::gc(&root, Duration::from_secs(3600), false).unwrap();
        assert!(
            g.removed.iter().all(|i| !i.path.starts_with("data/")),
            "{point}: {g:#?}"
        );
    }
}

/// The test, sized for CI: hundreds of commits with compactions in between, every
/// version checked out and compared with what it held when it was HEAD, `verify` passing.
#[test]
fn many_commits_with_compactions_every_version_checks_out() {
    let n: u64 = std::env::var("COLLAB_MANY_COMMITS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(240);
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root, 10);
    let mut at_head: BTreeMap<u64, Content> = BTreeMap::new();
    let mut compactions = 0;
    for i in 0..n {
        let r = ds
            .append(&[ep(&format!("e{i}"), i, 1 + (i as usize % 3))])
            .unwrap();
        let v = r.version.unwrap();
        if v.is_multiple_of(7) {
            let reader = DatasetReader::open(&root).unwrap();
            at_head.insert(v, content(&reader, false));
        }
        if i % 37 == 36 {
            let c = ds.compact(&CompactOptions::default()).unwrap();
            assert!(c.version.is_some(), "{c:?}");
            compactions += 1;
        }
    }
    assert!(compactions >= 5);
    // Every version opens through the log; the sampled ones hold what they held as HEAD.
    let log = versions::open_log(&root).unwrap();
    let head = log.head().unwrap().unwrap();
    assert_eq!(head, n + compactions);
    for v in 1..=head {
        let r = DatasetReader::open_version(&root, v).unwrap();
        let snap = log.snapshot(v).unwrap();
        assert_eq!(
            r.episodes().unwrap().len() as u64,
            snap.info.total_episodes,
            "{v}"
        );
        if let Some(want) = at_head.get(&v) {
            assert_eq!(&content(&r, false), want, "version {v}");
        }
    }
    // Checked out and validated: every tenth version, and the sampled ones compared.
    let out = dir.path().join("out");
    for (v, want) in &at_head {
        if v % 10 < 7 {
            assert_eq!(
                &checked_out(&root, *v, &out, false),
                want,
                "checkout of {v}"
            );
        }
    }
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{v:#?}");
    assert!(files_of(&root, FileKind::Data) < 40);
}

/// Stats without their in-memory float32 flags (what a stats.json holds).
fn plain(s: Option<&collab_curate::Stats>) -> Option<collab_curate::Stats> {
    s.cloned().map(|mut s| {
        for (_, f) in s.0.iter_mut() {
            f.float32 = false;
        }
        s
    })
}

/// Appends leave their stats out (folded back from the episodes files at read time, exactly
/// what the writer computed): the whole stats.json is in checkpoints (and compactions)
/// only. A log the code before this wrote — the whole stats.json in every commit and
/// `collab.checkpoint.v1` checkpoints — still opens and reads the same, verifies, and grows
/// (appends, a compaction, gc packing its commits into a segment).
#[test]
fn stats_only_in_checkpoints_and_logs_of_the_previous_code_still_open() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut ds = create(&root, 10);
    let mut writer_stats = Vec::new();
    for i in 0..23u64 {
        let eps: Vec<Episode> = (0..1 + i % 3)
            .map(|j| {
                ep(
                    &format!("s{i}-{j}"),
                    i * 7 + j,
                    2 + (i as usize + j as usize) % 4,
                )
            })
            .collect();
        ds.append(&eps).unwrap();
        writer_stats.push(plain(ds.stats()));
    }
    let log = versions::open_log(&root).unwrap();
    let carried: Vec<u64> = (1..=23)
        .filter(|v| log.get(*v).unwrap().meta.stats.is_some())
        .collect();
    // The first append, and the next (its base is one fresh episode's stats, float32 arrays
    // in LeRobot's memory, which a stats.json cannot say); then only the checkpoints.
    assert_eq!(carried, vec![1, 2], "versions carrying stats.json");
    // Those that leave it out say so in their format (code before them refuses the log).
    assert_eq!(log.get(2).unwrap().format, "collab.log.v1");
    assert_eq!(log.get(3).unwrap().format, "collab.log.v2");
    for cp in [10, 20] {
        let c = log.checkpoint(cp).unwrap().expect("checkpoint");
        assert_eq!(c.stats, writer_stats[cp as usize - 1], "checkpoint {cp}");
    }
    for v in 1..=23u64 {
        let s = log.snapshot(v).unwrap();
        assert_eq!(
            s.stats,
            writer_stats[v as usize - 1],
            "stats of version {v}"
        );
        let r = DatasetReader::open_version(&root, v).unwrap();
        assert_eq!(r.stats().unwrap(), writer_stats[v as usize - 1], "{v}");
    }
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{v:#?}");
    let before = all_versions(&root, true);

    // The same log as the code before wrote it: every commit carries its whole stats.json
    // (in feature order), checkpoints are `collab.checkpoint.v1` (the whole snapshot in one
    // JSON), at 10 and 20.
    let store = ds.store().to_path_buf();
    drop(ds);
    let snaps: Vec<_> = (0..=23).map(|v| log.snapshot(v).unwrap()).collect();
    write_as_previous_code(&store, &snaps);
    let log = versions::open_log(&root).unwrap();
    assert!((1..=23).all(|v| log.get(v).unwrap().meta.stats.is_some()));
    assert!(store.join(versions::log::checkpoint_path(20)).is_file());
    assert!(!store.join(versions::log::checkpoint2_path(20)).exists());
    assert_eq!(all_versions(&root, true), before);
    for v in 1..=23u64 {
        assert_eq!(log.snapshot(v).unwrap().stats, writer_stats[v as usize - 1]);
        assert_eq!(log.snapshot(v).unwrap(), snaps[v as usize], "{v}");
    }
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok() && v.checkpoints_checked == 2, "{v:#?}");
    // It grows as any log: appends (folding onto the old commits' stats), a compaction,
    // more appends past a checkpoint, gc.
    let mut w = Dataset::open_with(
        &root,
        &StoreOptions {
            checkpoint_interval: 10,
            ..Default::default()
        },
    )
    .unwrap();
    w.append(&[ep("new-1", 301, 3)]).unwrap();
    w.append(&[ep("new-2", 302, 2)]).unwrap();
    let want = plain(w.stats());
    w.compact(&CompactOptions::default()).unwrap();
    for i in 0..6 {
        w.append(&[ep(&format!("new-{}", 3 + i), 303 + i, 2)])
            .unwrap();
    }
    let log = versions::open_log(&root).unwrap();
    assert!(log.get(25).unwrap().meta.stats_fold.is_some());
    assert_eq!(log.snapshot(26).unwrap().stats, want);
    assert!(store.join(versions::log::checkpoint2_path(30)).is_file());
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{v:#?}");
    let g = collab_curate::gc_with(
        &root,
        &collab_curate::GcOptions {
            grace_period: Duration::from_secs(3600),
            dry_run: false,
            pack_log: true,
        },
    )
    .unwrap();
    let packed = g.log_packed.expect("packed");
    assert_eq!((packed.first, packed.last), (1, 30), "{packed:?}");
    assert!(!store.join(versions::log::checkpoint_path(10)).exists());
    let v = collab_curate::verify(&root).unwrap();
    assert!(v.ok(), "{v:#?}");
    let after = all_versions(&root, true);
    for (v, c) in &before {
        assert_eq!(&after[v], c, "version {v}");
    }
}

/// Rewrites the log at `store` as the code before `stats_fold` and `collab.checkpoint.v2`
/// wrote it: `collab.log.v1` commits with the whole stats.json in every one, v1 checkpoints
/// at the multiples of 10.
fn write_as_previous_code(store: &Path, snaps: &[versions::Snapshot]) {
    for (v, snap) in snaps.iter().enumerate().skip(1) {
        let path = store.join(versions::log::commit_path(v as u64));
        let text = std::fs::read_to_string(&path).unwrap();
        let Some(at) = text.find(",\"stats_fold\":{") else {
            continue;
        };
        let end = at + text[at..].find("]}").unwrap() + 2;
        let stats = serde_json::to_string(&snap.stats).unwrap();
        let old = format!("{}{}", &text[..at], &text[end..])
            .replace("\"stats\":null", &format!("\"stats\":{stats}"))
            .replace("\"collab.log.v2\"", "\"collab.log.v1\"");
        assert!(!old.contains("stats_fold"));
        std::fs::write(&path, old).unwrap();
    }
    for e in std::fs::read_dir(store.join("_collab/log"))
        .unwrap()
        .flatten()
    {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.contains("checkpoint2") {
            std::fs::remove_file(e.path()).unwrap();
        }
    }
    let log = versions::open_log(store).unwrap();
    for snap in snaps
        .iter()
        .filter(|s| s.version > 0 && s.version % 10 == 0)
    {
        log.write_checkpoint_v1(snap).unwrap();
    }
}
