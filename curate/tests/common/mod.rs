//! Builds `collab_ingest::Episode`s in memory, with real PNG frames.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use collab_ingest::{Actor, CameraFrames, CameraSpec, Episode, EpisodeMeta, ImageFormat};

/// A deterministic pseudo-random generator (xorshift64*).
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }
}

/// An RGB PNG of `w`x`h` whose pixels depend on `seed`.
pub fn png(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let mut rng = Rng::new(seed);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let r = rng.next_u64();
        image::Rgb([
            (x * 7 + (r & 31) as u32) as u8,
            (y * 5 + seed as u32) as u8,
            (r >> 8) as u8,
        ])
    });
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

pub fn jpeg(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 3) as u8, seed as u8])
    });
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Jpeg)
        .unwrap();
    out
}

pub struct EpisodeOpts {
    pub steps: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    pub cameras: Vec<(String, u32, u32)>,
    pub fps: f64,
    pub instruction: String,
    pub task: String,
    pub expert_every: usize,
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
        }
    }
}

/// An episode: every `expert_every`-th step is the expert's, with a latency.
pub fn episode(uid: &str, seed: u64, o: &EpisodeOpts) -> Episode {
    let mut rng = Rng::new(seed);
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
        let frames = (0..n)
            .map(|i| png(*w, *h, seed * 1000 + ci as u64 * 100 + i as u64))
            .collect();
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
        states: (0..n * o.state_dim).map(|_| rng.f32()).collect(),
        actions: (0..n * o.action_dim).map(|_| rng.f32()).collect(),
        actors,
        expert_latency_s: latency,
        rewards: (0..n).map(|i| i as f32 * 0.25).collect(),
        success: (0..n).map(|i| i + 1 == n).collect(),
        cameras,
    }
}

/// Every file under `root` with its bytes.
pub fn snapshot(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    fn walk(dir: &Path, root: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, root, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    walk(root, root, &mut out);
    out
}

/// Copies a directory tree.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}
