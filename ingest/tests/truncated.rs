//! Truncated files (a killed recorder, a partial copy): the complete episodes before the cut
//! come back and the cut one is reported. Also: no corruption of any byte panics or goes
//! unnoticed.

mod common;

use collab_ingest::{
    read_recording, read_recording_bytes, ImageFormat, RecordingWriter, WriterOptions,
};
use common::*;

struct Written {
    bytes: Vec<u8>,
    uids: Vec<String>,
    steps: Vec<usize>,
    /// Offset after each episode's start was flushed.
    start_flushed: Vec<u64>,
    /// Offset after the metadata record.
    meta_end: u64,
}

fn write_session(chunk_size: u64, steps: &[usize]) -> Written {
    let buf = SharedBuf::default();
    let mut w = RecordingWriter::new(
        buf.clone(),
        "mem.mcap",
        WriterOptions {
            chunk_size,
            ..Default::default()
        },
    )
    .unwrap();
    let meta_end = buf.len();
    let m = meta(vec![camera("main", 8, 8, ImageFormat::Png)]);
    let mut uids = vec![];
    let mut start_flushed = vec![];
    for &n in steps {
        uids.push(w.start_episode(&m).unwrap());
        start_flushed.push(buf.len());
        write_steps(&mut w, &m, n);
        w.end_episode(true, "success").unwrap();
    }
    w.finish().unwrap();
    Written {
        bytes: buf.bytes(),
        uids,
        steps: steps.to_vec(),
        start_flushed,
        meta_end,
    }
}

/// Ends of all chunks, from the summary.
fn chunk_ends(bytes: &[u8]) -> Vec<u64> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    let mut ends: Vec<u64> = summary
        .chunk_indexes
        .iter()
        .map(|c| c.chunk_start_offset + c.chunk_length)
        .collect();
    ends.sort();
    ends
}

fn summary_start(bytes: &[u8]) -> u64 {
    let footer = bytes.len() - 8 - 29;
    assert_eq!(bytes[footer], 0x02, "footer opcode");
    u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap())
}

#[test]
fn every_cut_point_keeps_the_complete_episodes() {
    let s = write_session(4 << 20, &[3, 5, 1, 4]);
    let full = read_recording_bytes(label(), &s.bytes).unwrap();
    assert_eq!(full.episodes.len(), 4);
    let ends = chunk_ends(&s.bytes);
    // One chunk per start event and one per episode body: 8 chunks.
    assert_eq!(ends.len(), 8);
    // The body chunk of episode i is the first chunk ending after its start was flushed.
    let body_end: Vec<u64> = s
        .start_flushed
        .iter()
        .map(|&f| *ends.iter().find(|&&e| e > f).unwrap())
        .collect();
    // The start chunk of episode i is the last chunk ending before its start was flushed
    // (message indexes follow it).
    let start_end: Vec<u64> = s
        .start_flushed
        .iter()
        .map(|&f| *ends.iter().rfind(|&&e| e <= f).unwrap())
        .collect();
    let data_end = summary_start(&s.bytes);
    let total = s.bytes.len() as u64;
    let mut seen_cut_named = 0;
    for cut in 1..total {
        let bytes = &s.bytes[..cut as usize];
        if cut < s.meta_end {
            let err = read_recording_bytes(label(), bytes).unwrap_err();
            assert_eq!(err.kind(), "truncated", "cut {cut}: {err}");
            continue;
        }
        let rec = read_recording_bytes(label(), bytes)
            .unwrap_or_else(|e| panic!("cut at {cut} of {total}: {e}"));
        let t = rec.truncated.clone().expect("a cut file is truncated");
        assert_eq!(t.file_len, cut);
        let complete = body_end.iter().filter(|&&e| e <= cut).count();
        assert_eq!(rec.episodes.len(), complete, "cut {cut}");
        for (i, ep) in rec.episodes.iter().enumerate() {
            assert_eq!(ep, &full.episodes[i], "cut {cut}: episode {i} differs");
        }
        // The open episode is named once its start chunk is in the file.
        let open = (0..4).find(|&i| start_end[i] <= cut && cut < body_end[i]);
        match open {
            Some(i) => {
                assert_eq!(
                    t.episode_uid.as_deref(),
                    Some(s.uids[i].as_str()),
                    "cut {cut}"
                );
                assert_eq!(t.steps_read, 0);
                seen_cut_named += 1;
                let err = rec.clone().into_complete().unwrap_err();
                assert_eq!(err.kind(), "truncated");
                assert_eq!(err.episode_uid(), Some(s.uids[i].as_str()));
                assert!(
                    err.to_string()
                        .contains(&format!("file ends at byte {cut}")),
                    "{err}"
                );
            }
            None => assert_eq!(t.episode_uid, None, "cut {cut}"),
        }
        assert_eq!(t.data_complete, cut >= data_end, "cut {cut}");
    }
    assert!(seen_cut_named > 100);
    let rec = read_recording_bytes(label(), &s.bytes).unwrap();
    assert!(rec.truncated.is_none());
}

#[test]
fn cut_inside_a_long_episode_reports_its_steps() {
    // Small chunks: the last episode's steps span many chunks.
    let s = write_session(2_000, &[4, 60]);
    let full = read_recording_bytes(label(), &s.bytes).unwrap();
    let mut last_steps = 0;
    let mut saw_partial = false;
    for cut in (s.start_flushed[1]..summary_start(&s.bytes)).step_by(97) {
        let rec = read_recording_bytes(label(), &s.bytes[..cut as usize]).unwrap();
        assert_eq!(rec.episodes[0], full.episodes[0]);
        let t = rec.truncated.unwrap();
        if rec.episodes.len() == 1 {
            assert_eq!(t.episode_uid.as_deref(), Some(s.uids[1].as_str()));
            assert!(t.steps_read >= last_steps, "steps read go up with the cut");
            assert!(t.steps_read <= s.steps[1] as u64);
            saw_partial |= t.steps_read > 0 && t.steps_read < 60;
            last_steps = t.steps_read;
        } else {
            assert_eq!(rec.episodes[1], full.episodes[1]);
        }
    }
    assert!(saw_partial);
}

#[test]
fn killed_recorder_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut w = RecordingWriter::create(&path, WriterOptions::default()).unwrap();
    let m = meta(vec![camera("main", 8, 8, ImageFormat::Png)]);
    let a = write_episode(&mut w, &m, 6);
    let b = write_episode(&mut w, &m, 2);
    let open = w.start_episode(&m).unwrap();
    write_steps(&mut w, &m, 5);
    drop(w.abandon());
    let rec = read_recording(&path).unwrap();
    assert_eq!(
        rec.episodes
            .iter()
            .map(|e| e.uid.clone())
            .collect::<Vec<_>>(),
        vec![a.uid, b.uid]
    );
    let t = rec.truncated.as_ref().unwrap();
    assert_eq!(t.episode_uid.as_deref(), Some(open.as_str()));
    assert!(!t.data_complete);
    let err = rec.into_complete().unwrap_err();
    assert!(
        err.to_string().contains(&format!("episode {open}")),
        "{err}"
    );
    assert!(err.to_string().contains("killed.mcap"), "{err}");
}

#[test]
fn an_error_before_the_cut_still_fails_the_file() {
    // All-or-nothing: a bad step in the open (cut) episode is still an error.
    let buf = SharedBuf::default();
    let mut w = RecordingWriter::new(
        buf.clone(),
        "mem.mcap",
        WriterOptions {
            chunk_size: 500,
            ..Default::default()
        },
    )
    .unwrap();
    let m = meta(vec![]);
    write_episode(&mut w, &m, 2);
    w.start_episode(&m).unwrap();
    let mut s = state(0);
    s[0] = f32::NAN;
    let a = action(0);
    w.step(&collab_ingest::StepInput {
        timestamp_s: 0.0,
        observation_state: &s,
        action: &a,
        actor: collab_ingest::Actor::Policy,
        expert_kind: "",
        expert_latency_s: 0.0,
        reward: 0.0,
        success: false,
        images: &[],
        log_time: None,
    })
    .unwrap();
    w.flush().unwrap();
    drop(w.abandon());
    let err = read_recording_bytes(label(), &buf.bytes()).unwrap_err();
    assert_eq!(err.kind(), "non_finite", "{err}");
}

#[test]
fn no_flipped_byte_goes_unnoticed() {
    let s = write_session(4 << 20, &[2, 1]);
    let full = read_recording_bytes(label(), &s.bytes).unwrap();
    let mut kinds = std::collections::BTreeMap::<&str, usize>::new();
    for i in 0..s.bytes.len() {
        let mut bytes = s.bytes.clone();
        bytes[i] ^= 0x20;
        match read_recording_bytes(label(), &bytes) {
            Err(e) => *kinds.entry(e.kind()).or_default() += 1,
            Ok(rec) => {
                // Only bytes nothing reads may change: the result must be the same, or a
                // clearly reported cut.
                if rec.truncated.is_none() {
                    assert_eq!(
                        rec.episodes, full.episodes,
                        "flip at {i} changed the content"
                    );
                    assert_eq!(rec.metadata, full.metadata, "flip at {i}");
                } else {
                    assert!(rec.episodes.len() <= full.episodes.len());
                    for (a, b) in rec.episodes.iter().zip(&full.episodes) {
                        assert_eq!(a, b, "flip at {i}");
                    }
                }
                let k = if rec.truncated.is_some() {
                    "accepted_as_cut"
                } else {
                    "accepted"
                };
                *kinds.entry(k).or_default() += 1;
            }
        }
    }
    eprintln!("flipped-byte outcomes: {kinds:?}");
    // Each flip is an error; none is taken for a complete file, nor for a cut one (the file
    // still ends with the end magic).
    assert_eq!(kinds.get("accepted"), None);
    assert_eq!(kinds.get("accepted_as_cut"), None);
    assert_eq!(kinds.get("truncated"), None);
    assert!(kinds.get("corrupt").copied().unwrap_or(0) > s.bytes.len() / 2);
}
