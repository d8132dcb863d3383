//! Synthetic MetaWorld-like `collab_ingest::Episode`s in memory, with real PNG frames: the one
//! builder behind curate's tests (`tests/common`) and its examples (`examples/support/sample.rs`
//! includes this file by path: both are its only users, so no library carries a test-only API
//! or a `rand` dependency for them). Seeded: the same arguments give the same episode.

use std::collections::BTreeMap;
use std::io::Cursor;

use collab_ingest::{Actor, CameraFrames, CameraSpec, Episode, EpisodeMeta, ImageFormat};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

/// A seeded generator, so every "random" episode is repeatable.
pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// An RGB PNG of `w`x`h` whose pixels depend on `seed` (noise: every frame differs).
pub fn png(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let mut rng = rng(seed);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let r: u64 = rng.random();
        image::Rgb([
            (x * 7 + (r & 31) as u32) as u8,
            (y * 5 + seed as u32) as u8,
            (r >> 8) as u8,
        ])
    });
    encode_png(&img)
}

pub fn encode_png(img: &image::RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

/// Draws one camera frame: `(width, height, episode seed, camera index, step)` to PNG bytes.
pub type DrawFrame = fn(u32, u32, u64, usize, usize) -> Vec<u8>;

/// `png`, seeded by episode, camera and step.
fn noise_frame(w: u32, h: u32, seed: u64, camera: usize, step: usize) -> Vec<u8> {
    png(w, h, seed * 1000 + camera as u64 * 100 + step as u64)
}

pub struct EpisodeOpts {
    pub steps: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    /// `(name, width, height)`, PNG.
    pub cameras: Vec<(String, u32, u32)>,
    pub fps: f64,
    pub instruction: String,
    pub task: String,
    /// Every `expert_every`-th step is the expert's (0: none).
    pub expert_every: usize,
    pub frame: DrawFrame,
}

impl Default for EpisodeOpts {
    fn default() -> Self {
        EpisodeOpts {
            steps: 10,
            state_dim: 39,
            action_dim: 4,
            cameras: vec![("main".into(), 32, 24)],
            fps: 80.0,
            instruction: "pick up the puck".into(),
            task: "pick-place-v3".into(),
            expert_every: 4,
            frame: noise_frame,
        }
    }
}

/// An episode of recording `rec-<seed>`, its content hash that of `uid` (so the same uid is
/// the same content): states and actions uniform in [-1, 1), the expert's steps with a
/// latency, the last step a success.
pub fn episode(uid: &str, seed: u64, o: &EpisodeOpts) -> Episode {
    let mut rng = rng(seed);
    let n = o.steps;
    let actors: Vec<Actor> = (0..n)
        .map(|i| {
            if o.expert_every > 0 && i % o.expert_every == o.expert_every - 1 {
                Actor::Expert
            } else {
                Actor::Policy
            }
        })
        .collect();
    let latency = actors
        .iter()
        .enumerate()
        .map(|(i, a)| {
            if *a == Actor::Expert {
                0.05 + i as f32 * 0.01
            } else {
                0.0
            }
        })
        .collect();
    let mut cameras = BTreeMap::new();
    let mut specs = Vec::new();
    for (ci, (name, w, h)) in o.cameras.iter().enumerate() {
        let spec = CameraSpec {
            name: name.clone(),
            width: *w,
            height: *h,
            format: ImageFormat::Png,
        };
        specs.push(spec.clone());
        let frames = (0..n).map(|i| (o.frame)(*w, *h, seed, ci, i)).collect();
        cameras.insert(name.clone(), CameraFrames { spec, frames });
    }
    let content_hash = *blake3::hash(uid.as_bytes()).as_bytes();
    Episode {
        recording_uid: format!("rec-{seed}"),
        uid: uid.to_string(),
        content_hash,
        meta: EpisodeMeta {
            task: o.task.clone(),
            instruction: o.instruction.clone(),
            fps: o.fps,
            robot_type: "sawyer".into(),
            source: "sim".into(),
            policy: "tiny-vla@3".into(),
            expert_kind: "scripted".into(),
            operator_id: "op-7".into(),
            schedule: "every-4".into(),
            state_dim: o.state_dim,
            action_dim: o.action_dim,
            cameras: specs,
            state_names: (0..o.state_dim).map(|i| format!("s{i}")).collect(),
            extra: serde_json::json!({"seed": seed}),
            success: seed.is_multiple_of(2),
            end_reason: "success".into(),
        },
        timestamps: (0..n).map(|i| i as f64 / o.fps).collect(),
        states: (0..n * o.state_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        actions: (0..n * o.action_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        actors,
        expert_latency_s: latency,
        rewards: (0..n).map(|i| i as f32 * 0.25).collect(),
        success: (0..n).map(|i| i + 1 == n).collect(),
        cameras,
    }
}

/// A small episode with one 8x6 camera whose instruction is "task a" when `seed` is a
/// multiple of `task_a_every`, else "task b" (two tasks interleaved).
pub fn two_task_episode(uid: &str, seed: u64, steps: usize, task_a_every: u64) -> Episode {
    episode(
        uid,
        seed,
        &EpisodeOpts {
            steps,
            instruction: if seed.is_multiple_of(task_a_every) {
                "task a".into()
            } else {
                "task b".into()
            },
            cameras: vec![("main".into(), 8, 6)],
            ..Default::default()
        },
    )
}
