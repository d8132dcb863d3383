//! Property test of the log: any interleaving of appends, staged-but-uncommitted work,
//! racing commits, crashes at any kill point and gc (checkpoints pruned, commits packed into
//! a log segment), by two writers on one dataset, replays to a valid state: every version opens and extends the one before, HEAD holds exactly the
//! episodes that were committed (each once), `meta/` shows HEAD, LeRobot would load exactly
//! HEAD's files, and `verify` passes.

mod common;

use std::collections::BTreeSet;
use std::path::Path;

use collab_curate::versions::{self, fault, FileKind};
use collab_curate::{validate, CurateError, Dataset, DatasetReader, DatasetSpec, StagedAppend};
use collab_ingest::Episode;
use common::{episode, EpisodeOpts};
use proptest::prelude::*;

/// Episode `id`: uid `e<id>`, in recording `rec-<id % 3>`, 1-3 steps, two tasks.
fn ep(id: u8) -> Episode {
    let mut e = episode(
        &format!("e{id}"),
        id as u64,
        &EpisodeOpts {
            steps: 1 + id as usize % 3,
            instruction: if id.is_multiple_of(2) {
                "even".into()
            } else {
                "odd".into()
            },
            cameras: vec![("main".into(), 4, 4)],
            ..Default::default()
        },
    );
    e.recording_uid = format!("rec-{}", id % 3);
    e
}

fn eps(ids: &[u8]) -> Vec<Episode> {
    ids.iter().map(|&i| ep(i)).collect()
}

#[derive(Debug, Clone)]
enum Op {
    /// A whole append by writer `w`.
    Append(usize, Vec<u8>),
    /// An append by `w` that dies at kill point `p` (the handle is dropped, nothing cleaned).
    Crash(usize, usize, Vec<u8>),
    /// `w` stages, without committing yet.
    Stage(usize, Vec<u8>),
    /// `w` commits what it staged (losing to whoever committed since), then refreshes.
    Commit(usize),
    /// `w` is reopened.
    Reopen(usize),
    /// `gc` with no grace period (prunes checkpoints, packs the log into a segment); only
    /// while nothing is staged (it would remove the staging of an append not committed yet).
    Gc,
}

/// Checkpoints every 2 versions, so a few operations write, prune and pack some.
const INTERVAL: u64 = 2;

fn store_opts() -> collab_curate::StoreOptions {
    collab_curate::StoreOptions {
        checkpoint_interval: INTERVAL,
        ..Default::default()
    }
}

fn ids() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(0u8..12, 1..4)
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => (0..2usize, ids()).prop_map(|(w, e)| Op::Append(w, e)),
        3 => (0..2usize, 0..fault::POINTS.len(), ids()).prop_map(|(w, p, e)| Op::Crash(w, p, e)),
        2 => (0..2usize, ids()).prop_map(|(w, e)| Op::Stage(w, e)),
        2 => (0..2usize).prop_map(Op::Commit),
        1 => (0..2usize).prop_map(Op::Reopen),
        2 => Just(Op::Gc),
    ]
}

struct World<'a> {
    root: &'a Path,
    writers: [Option<Dataset>; 2],
    staged: [Option<StagedAppend>; 2],
    /// The episodes (by uid) that were committed, in commit order.
    committed: Vec<String>,
}

impl World<'_> {
    fn writer(&mut self, w: usize) -> &mut Dataset {
        if self.writers[w].is_none() {
            self.writers[w] = Some(Dataset::open_with(self.root, &store_opts()).unwrap());
            self.staged[w] = None;
        }
        self.writers[w].as_mut().unwrap()
    }

    fn record(&mut self, staged_uids: Vec<String>) {
        for u in staged_uids {
            assert!(!self.committed.contains(&u), "{u} committed twice");
            self.committed.push(u);
        }
    }

    /// What a successful append of `ids` on the current HEAD commits (new uids, in order).
    fn new_of(&self, ids: &[u8]) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for i in ids {
            let u = format!("e{i}");
            if !self.committed.contains(&u) && !out.contains(&u) {
                out.push(u);
            }
        }
        out
    }

    fn apply(&mut self, op: &Op) {
        match op {
            Op::Append(w, ids) => {
                let want = self.new_of(ids);
                let rep = self.writer(*w).append(&eps(ids)).unwrap();
                let got: Vec<String> = rep.episodes.iter().map(|e| e.uid.clone()).collect();
                assert_eq!(got, want);
                assert_eq!(rep.version.is_some(), !want.is_empty());
                self.record(got);
            }
            Op::Crash(w, p, ids) => {
                let want = self.new_of(ids);
                let point = fault::POINTS[*p];
                let ds = self.writer(*w);
                fault::inject(Some(point));
                let res = ds.append(&eps(ids));
                fault::inject(None);
                let after_commit = *p
                    >= fault::POINTS
                        .iter()
                        .position(|x| *x == "after-commit")
                        .unwrap();
                match res {
                    Ok(rep) => {
                        // The point was not on this append's path (nothing new to stage, or
                        // no checkpoint due).
                        self.record(rep.episodes.iter().map(|e| e.uid.clone()).collect());
                    }
                    Err(e) => {
                        assert!(e.is_injected_fault(), "{e}");
                        self.writers[*w] = None;
                        self.staged[*w] = None;
                        if after_commit {
                            self.record(want);
                        }
                    }
                }
            }
            Op::Stage(w, ids) => {
                let s = self.writer(*w).write_files(&eps(ids)).unwrap();
                if let Some(old) = self.staged[*w].replace(s) {
                    self.writers[*w].as_ref().unwrap().discard(&old);
                }
            }
            Op::Commit(w) => {
                let Some(s) = self.staged[*w].take() else {
                    return;
                };
                if s.is_empty() {
                    return;
                }
                let uids: Vec<String> = s.entries.iter().map(|e| e.episode_uid.clone()).collect();
                let ds = self.writer(*w);
                match ds.commit(&s) {
                    Ok(_) => {
                        ds.refresh_meta().unwrap();
                        self.record(uids);
                    }
                    Err(CurateError::VersionConflict { .. }) => {
                        // Stale: another writer committed since it was staged.
                        ds.discard(&s);
                        ds.refresh_meta().unwrap();
                    }
                    Err(e) => panic!("{e}"),
                }
            }
            Op::Reopen(w) => {
                self.writers[*w] = None;
                self.staged[*w] = None;
                self.writer(*w);
            }
            Op::Gc => {
                if self.staged.iter().any(Option::is_some) || !versions::has_log(self.root) {
                    return;
                }
                collab_curate::gc_with(
                    self.root,
                    &collab_curate::GcOptions {
                        grace_period: std::time::Duration::ZERO,
                        dry_run: false,
                        pack_log: true,
                    },
                )
                .unwrap();
            }
        }
    }

    /// The invariants. The root is left as the last operation left it (a crash stays
    /// unrepaired for the next operation to meet); a copy of it is rolled forward and checked.
    fn check(&self) {
        // As it is: nothing LeRobot would load is uncommitted.
        let log = versions::open_log(self.root).unwrap();
        let head = log.head().unwrap().unwrap();
        let named: BTreeSet<String> = log
            .snapshot(head)
            .unwrap()
            .files
            .iter()
            .map(|f| f.path.clone())
            .collect();
        let visible = visible(self.root);
        assert!(
            visible.is_subset(&named),
            "uncommitted files visible: {:?}",
            visible.difference(&named)
        );
        // And exactly one version's files: the one the live link shows.
        if let Some(shown) = collab_curate::Layout::resolve(self.root)
            .unwrap()
            .live_version()
        {
            let at: BTreeSet<String> = log
                .snapshot(shown)
                .unwrap()
                .files
                .iter()
                .map(|f| f.path.clone())
                .collect();
            assert_eq!(visible, at, "the live path shows a mix of versions");
        }

        let copy = tempfile::tempdir().unwrap();
        let root = copy.path().join("ds");
        common::copy_dataset(self.root, &root);
        check_rolled_forward(&root, &self.committed);
    }
}

fn visible(root: &Path) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for d in ["data", "meta/episodes"] {
        out.extend(collab_curate::episodes::nested_parquet_files(root, d).unwrap());
    }
    out
}

/// A reader sees HEAD without writing; a writer rolls `root` forward; then every version
/// must be right.
fn check_rolled_forward(root: &Path, committed: &[String]) {
    let head_before = DatasetReader::open(root).unwrap().version();
    Dataset::open(root).unwrap().refresh_meta().unwrap();
    assert_eq!(DatasetReader::open(root).unwrap().version(), head_before);
    {
        let head = DatasetReader::open(root).unwrap();
        let v = head.version().unwrap();
        let mut prev: Vec<String> = Vec::new();
        for version in 0..=v {
            let r = DatasetReader::open_version(root, version).unwrap();
            let uids: Vec<String> = r
                .episodes()
                .unwrap()
                .iter()
                .map(|e| e.collab.as_ref().unwrap().episode_uid.clone())
                .collect();
            assert_eq!(
                &uids[..prev.len()],
                &prev[..],
                "version {version} does not extend the one before"
            );
            let mut frames = 0;
            for (i, e) in r.episodes().unwrap().iter().enumerate() {
                assert_eq!(e.episode_index, i as i64);
                let f = r.frames(e.episode_index).unwrap();
                assert_eq!(f.len() as i64, e.length, "partial episode");
                assert_eq!(f.index[0], frames);
                frames += e.length;
            }
            prev = uids;
        }
        assert_eq!(
            prev, committed,
            "HEAD holds exactly what was committed, once each"
        );
        assert!(validate(root).is_empty(), "{:#?}", validate(root));
        let snap = versions::open_log(root).unwrap().snapshot(v).unwrap();
        let named: BTreeSet<String> = snap
            .files
            .iter()
            .filter(|f| f.kind != FileKind::Video)
            .map(|f| f.path.clone())
            .collect();
        assert_eq!(
            visible(root),
            named,
            "LeRobot would load exactly HEAD's files"
        );
    }
}

/// Runs `ops` on a new dataset, checking the invariants after each; at the end verify
/// passes, gc clears what was left, verify passes with no notes.
fn run(ops: &[Op]) -> std::result::Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let first = Dataset::create_with(
        &root,
        "local/p",
        &DatasetSpec::for_episode(&ep(0)).unwrap(),
        &store_opts(),
    )
    .unwrap();
    let mut world = World {
        root: &root,
        writers: [Some(first), None],
        staged: [None, None],
        committed: Vec::new(),
    };
    for op in ops {
        world.apply(op);
        if versions::has_log(&root) {
            world.check();
        }
    }
    // Whatever was left staged or half-done: verify passes, gc clears it, verify passes.
    let mut w = Dataset::open_with(&root, &store_opts()).unwrap();
    let _ = w.refresh_meta();
    let v = collab_curate::verify(&root).unwrap();
    prop_assert!(v.ok(), "{:#?}", v.problems);
    collab_curate::gc(&root, std::time::Duration::ZERO, false).unwrap();
    world.check();
    let v = collab_curate::verify(&root).unwrap();
    prop_assert!(v.ok() && v.notes.is_empty(), "{:#?}", v);
    Ok(())
}

/// Cases: `PROPTEST_CASES` (40 by default; CI's fresh-clone run sets more).
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), max_shrink_iters: 200, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn any_interleaving_of_appends_and_crashes_replays_to_a_valid_state(ops in prop::collection::vec(op(), 1..16)) {
        run(&ops)?;
    }
}

/// The case the property test found against the first "stats once per checkpoint" (d3ab5d4):
/// writer 1's first append leaves one fresh episode's stats in its memory (float32 arrays,
/// as in LeRobot's writer); writer 0 then appends on what the log says, its commit carrying
/// `stats_fold`; writer 1 catches up by folding that commit onto its own flagged copy (std
/// squared in float32, not float64) and so computes other stats for version 2 than a reader
/// does, commits version 3 folded on them, and publishes a meta/stats.json that `verify`
/// finds differs from version 3's.
#[test]
fn regression_fold_onto_another_writers_fresh_stats() {
    run(&[
        Op::Append(1, vec![0]),
        Op::Append(0, vec![2]),
        Op::Append(1, vec![1]),
    ])
    .unwrap();
}
