//! Shared test helpers: episode metadata, test images, recordings in memory.
#![allow(dead_code)]

use collab_ingest::schema::{self, episode_event::Event, EpisodeEvent, Step};
use collab_ingest::{
    Actor, CameraSpec, EpisodeMeta, EpisodeWritten, ImageFormat, RecordingWriter, StepInput,
    WriterOptions,
};
use std::io::{Cursor, Seek, SeekFrom, Write};
use std::path::Path;
use std::sync::{Arc, Mutex};

pub const STATE_DIM: usize = 39;
pub const ACTION_DIM: usize = 4;

pub fn camera(name: &str, w: u32, h: u32, format: ImageFormat) -> CameraSpec {
    CameraSpec {
        name: name.into(),
        width: w,
        height: h,
        format,
    }
}

pub fn meta(cameras: Vec<CameraSpec>) -> EpisodeMeta {
    EpisodeMeta {
        task: "pick-place-v3".into(),
        instruction: "pick up the puck and place it at the goal".into(),
        fps: 80.0,
        robot_type: "sawyer".into(),
        source: "sim/metaworld".into(),
        policy: "tiny-vla@3".into(),
        expert_kind: "scripted".into(),
        operator_id: "op-7".into(),
        schedule: "fixed-interval:4".into(),
        state_dim: STATE_DIM,
        action_dim: ACTION_DIM,
        cameras,
        state_names: vec![],
        extra: serde_json::json!({"seed": 3, "env": {"mt": 10}}),
        success: false,
        end_reason: String::new(),
    }
}

/// A smooth image with a little texture, encoded as PNG or JPEG.
pub fn image(w: u32, h: u32, seed: u32, format: ImageFormat) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let v = x.wrapping_mul(7) ^ y.wrapping_mul(13) ^ seed.wrapping_mul(31);
        image::Rgb([(x * 4 + seed) as u8, (y * 4) as u8, (v & 0x0f) as u8 + 100])
    });
    let mut out = Cursor::new(Vec::new());
    let f = match format {
        ImageFormat::Png => image::ImageFormat::Png,
        ImageFormat::Jpeg => image::ImageFormat::Jpeg,
    };
    img.write_to(&mut out, f).unwrap();
    out.into_inner()
}

pub fn png(w: u32, h: u32, seed: u32) -> Vec<u8> {
    image(w, h, seed, ImageFormat::Png)
}

/// The state vector of step `k`.
pub fn state(k: usize) -> Vec<f32> {
    (0..STATE_DIM)
        .map(|i| (k * 100 + i) as f32 * 0.01)
        .collect()
}

pub fn action(k: usize) -> Vec<f32> {
    (0..ACTION_DIM)
        .map(|i| ((k + i) % 5) as f32 * 0.5 - 1.0)
        .collect()
}

pub fn actor(k: usize) -> Actor {
    if k % 4 == 3 {
        Actor::Expert
    } else {
        Actor::Policy
    }
}

/// Step `k` of episode `uid` as a raw message (for writing messages one by one, in any order).
pub fn raw_step(uid: &str, k: u32) -> Step {
    Step {
        episode_uid: uid.into(),
        step_index: k,
        timestamp_s: k as f64,
        observation_state: state(k as usize),
        action: action(k as usize),
        actor: schema::Actor::Policy as i32,
        ..Default::default()
    }
}

/// The raw start event of episode `uid`.
pub fn start_event(uid: &str, m: &EpisodeMeta) -> EpisodeEvent {
    EpisodeEvent {
        episode_uid: uid.into(),
        event: Some(Event::Start(collab_ingest::writer::start_message(m))),
    }
}

/// Writes `steps` ordinary steps (images from every camera of `meta`).
pub fn write_steps<W: Write + Seek>(w: &mut RecordingWriter<W>, meta: &EpisodeMeta, steps: usize) {
    for k in 0..steps {
        let images: Vec<Vec<u8>> = meta
            .cameras
            .iter()
            .map(|c| image(c.width, c.height, k as u32, c.format))
            .collect();
        let refs: Vec<&[u8]> = images.iter().map(|v| v.as_slice()).collect();
        let a = actor(k);
        w.step(&StepInput {
            timestamp_s: k as f64 / meta.fps,
            observation_state: &state(k),
            action: &action(k),
            actor: a,
            expert_kind: "scripted",
            expert_latency_s: if a == Actor::Expert { 0.25 } else { 0.0 },
            reward: k as f32 * 0.1,
            success: k + 1 == steps,
            images: &refs,
            log_time: None,
        })
        .unwrap();
    }
}

/// A complete episode.
pub fn write_episode<W: Write + Seek>(
    w: &mut RecordingWriter<W>,
    meta: &EpisodeMeta,
    steps: usize,
) -> EpisodeWritten {
    w.start_episode(meta).unwrap();
    write_steps(w, meta, steps);
    w.end_episode(true, "success").unwrap()
}

pub fn new_writer() -> RecordingWriter<Cursor<Vec<u8>>> {
    RecordingWriter::new(
        Cursor::new(Vec::new()),
        "mem.mcap",
        WriterOptions::default(),
    )
    .unwrap()
}

pub fn finish(w: RecordingWriter<Cursor<Vec<u8>>>) -> Vec<u8> {
    w.finish().unwrap().into_inner()
}

pub fn label() -> &'static Path {
    Path::new("recordings/a.mcap")
}

/// A Write + Seek buffer whose contents and position can be looked at while a writer owns it.
#[derive(Clone, Default)]
pub struct SharedBuf(pub Arc<Mutex<Cursor<Vec<u8>>>>);

impl SharedBuf {
    pub fn len(&self) -> u64 {
        self.0.lock().unwrap().get_ref().len() as u64
    }
    pub fn bytes(&self) -> Vec<u8> {
        self.0.lock().unwrap().get_ref().clone()
    }
}

impl Write for SharedBuf {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for SharedBuf {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.0.lock().unwrap().seek(pos)
    }
}
