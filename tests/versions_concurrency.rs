//! Two `collab-data ingest` processes appending different recordings to one dataset at the
//! same moment: one wins each version, the other rebases (re-stages on the new HEAD) and
//! commits next; the history stays linear and every episode is there once.

mod versions_support;

use collab_curate::versions;
use std::collections::BTreeSet;
use versions_support::*;

#[test]
fn two_processes_ingesting_at_once_end_with_every_episode_once_in_a_linear_history() {
    let dir = tempfile::tempdir().unwrap();
    // No dataset yet: the two also race to create it.
    let ds = dir.path().join("ds");
    let mut want = Vec::new();
    let rounds = 3;
    for round in 0..rounds {
        let mut children = Vec::new();
        for w in 0..2 {
            let p = dir.path().join(format!("r{round}-w{w}.mcap"));
            want.extend(write_recording(
                &p,
                &format!("rec-r{round}-w{w}"),
                &[("a", 3 + w), ("b", 2)],
            ));
            let mut cmd = ingest_cmd(&ds, &[&p]);
            // Both stage on the same HEAD and hold before committing: one of them must lose
            // the put-if-absent and rebase.
            cmd.env("COLLAB_FAULT", "before-commit=sleep:150");
            children.push(cmd.spawn().unwrap());
        }
        for c in children {
            let out = c.wait_with_output().unwrap();
            ok(out);
        }
    }
    let c = check(&ds);
    assert_eq!(
        c.keys.iter().collect::<BTreeSet<_>>(),
        want.iter().collect::<BTreeSet<_>>()
    );
    assert_eq!(c.keys.len(), want.len());
    // Version 0 (create) and one commit per process.
    assert_eq!(c.head, 2 * rounds);
    let log = versions::open_log(&ds).unwrap();
    let mut writers = BTreeSet::new();
    for v in 1..=c.head {
        let commit = log.get(v).unwrap();
        assert_eq!(commit.parent, Some(v - 1));
        assert_eq!(
            commit.episodes_added.len(),
            2,
            "each commit is one whole recording"
        );
        writers.insert(commit.writer.clone());
    }
    assert_eq!(
        writers.len(),
        2 * rounds as usize,
        "every process committed its own version"
    );
}
