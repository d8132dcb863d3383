//! Test recordings written with the Rust recorder, shared by the pipeline tests of curate and
//! of the root package (included with `#[path]`): a `Spec` says what a recording holds, its
//! `Default` fits the datasets the tests build.
#![allow(dead_code)]

use collab_ingest::schema::{episode_event::Event as Ev, EpisodeEnd, EpisodeEvent};
use collab_ingest::{
    Actor, CameraSpec, EpisodeMeta, ImageFormat, RecordingWriter, StepInput, WriterOptions,
};
use std::path::Path;

#[derive(Clone)]
pub struct Spec {
    pub state_dim: usize,
    pub action_dim: usize,
    /// `(name, width, height)`, PNG.
    pub cameras: Vec<(&'static str, u32, u32)>,
    pub fps: f64,
    pub episodes: usize,
    pub steps: usize,
    /// Added to every action (different content under the same uids).
    pub action_offset: f32,
}

impl Default for Spec {
    fn default() -> Self {
        Spec {
            state_dim: 4,
            action_dim: 2,
            cameras: vec![("main", 16, 12)],
            fps: 10.0,
            episodes: 2,
            steps: 3,
            action_offset: 0.0,
        }
    }
}

/// A small PNG whose pixels depend on `seed`.
pub fn png(w: u32, h: u32, seed: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 9 + seed) as u8, (y * 7) as u8, 90])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

pub fn meta(s: &Spec) -> EpisodeMeta {
    EpisodeMeta {
        fps: s.fps,
        source: "test/pipeline".into(),
        policy: "tiny@1".into(),
        cameras: s
            .cameras
            .iter()
            .map(|(n, w, h)| CameraSpec {
                name: (*n).into(),
                width: *w,
                height: *h,
                format: ImageFormat::Png,
            })
            .collect(),
        ..EpisodeMeta::example(s.state_dim, s.action_dim, 0, 0)
    }
}

/// Writes recording `uid` (episodes `<uid>-ep<k>`, every fourth step the expert's) to `path`;
/// returns the episode uids.
pub fn write(path: &Path, uid: &str, s: &Spec) -> Vec<String> {
    let opts = WriterOptions {
        recording_uid: Some(uid.into()),
        ..Default::default()
    };
    let mut w = RecordingWriter::create(path, opts).unwrap();
    let m = meta(s);
    let mut uids = Vec::new();
    for e in 0..s.episodes {
        let ep = format!("{uid}-ep{e}");
        w.start_episode_with_uid(&ep, &m).unwrap();
        for k in 0..s.steps {
            let state: Vec<f32> = (0..s.state_dim).map(|i| (k * 10 + i) as f32).collect();
            let action: Vec<f32> = (0..s.action_dim)
                .map(|i| i as f32 * 0.1 + s.action_offset)
                .collect();
            let imgs: Vec<Vec<u8>> = s
                .cameras
                .iter()
                .map(|(_, w, h)| png(*w, *h, (e * 31 + k) as u32))
                .collect();
            let images: Vec<&[u8]> = imgs.iter().map(Vec::as_slice).collect();
            let expert = k % 4 == 3;
            w.step(&StepInput {
                timestamp_s: k as f64 / s.fps,
                observation_state: &state,
                action: &action,
                actor: if expert { Actor::Expert } else { Actor::Policy },
                expert_kind: if expert { "scripted" } else { "" },
                expert_latency_s: 0.0,
                reward: 0.0,
                success: false,
                images: &images,
                log_time: None,
            })
            .unwrap();
        }
        w.end_episode(false, "timeout").unwrap();
        uids.push(ep);
    }
    w.finish().unwrap();
    uids
}

/// One episode whose start event says `fps` and whose end event (claiming `steps_in_end`
/// steps) follows with no step between: written raw, as the recorder would refuse it.
pub fn write_bare_episode(path: &Path, uid: &str, fps: f64, steps_in_end: u32) {
    let opts = WriterOptions {
        recording_uid: Some(uid.into()),
        ..Default::default()
    };
    let mut w = RecordingWriter::create(path, opts).unwrap();
    let m = EpisodeMeta {
        fps,
        ..meta(&Spec::default())
    };
    let ep = format!("{uid}-ep0");
    let start = EpisodeEvent {
        episode_uid: ep.clone(),
        event: Some(Ev::Start(collab_ingest::writer::start_message(&m))),
    };
    let t = w.next_log_time();
    w.write_event(&start, t).unwrap();
    let end = EpisodeEvent {
        episode_uid: ep,
        event: Some(Ev::End(EpisodeEnd {
            success: false,
            steps: steps_in_end,
            expert_steps: 0,
            reason: "x".into(),
        })),
    };
    let t = w.next_log_time();
    w.write_event(&end, t).unwrap();
    w.finish().unwrap();
}
