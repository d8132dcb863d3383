//! The expert-data buffer counted from a real dataset's commit log.

#[path = "../../tests/support/recordings.rs"]
mod recordings;

use collab_curate::pipeline::{self, Settings};
use collab_trainer::expert_buffer;

#[test]
fn the_buffer_counts_expert_frames_committed_since_a_version() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let spec = recordings::Spec {
        episodes: 3,
        steps: 8,
        ..Default::default()
    };
    for (k, uid) in ["r1", "r2"].iter().enumerate() {
        let rec = tmp.path().join(format!("{uid}.mcap"));
        recordings::write(&rec, uid, &spec);
        let rep =
            pipeline::ingest(&ds, &[rec], &Settings::default(), &mut pipeline::Silent).unwrap();
        assert_eq!(rep.version, Some(k as u64 + 1));
    }
    // Every fourth step is the expert's: 2 of 8 per episode.
    let all = expert_buffer(&ds, None).unwrap();
    assert_eq!(
        (all.new_episodes, all.expert_episodes, all.expert_frames),
        (6, 6, 12)
    );
    assert_eq!(all.head_version, Some(2));
    let since1 = expert_buffer(&ds, Some(1)).unwrap();
    assert_eq!((since1.new_episodes, since1.expert_frames), (3, 6));
    let since2 = expert_buffer(&ds, Some(2)).unwrap();
    assert_eq!((since2.new_episodes, since2.expert_frames), (0, 0));
    assert!(
        expert_buffer(&ds, Some(9)).is_err(),
        "a version that does not exist"
    );
}
