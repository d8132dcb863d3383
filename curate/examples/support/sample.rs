//! Synthetic episodes for the examples: MetaWorld-like shapes (39-d state, 4-d action, one
//! camera of PNG frames showing a moving block over a gradient).

use std::collections::BTreeMap;
use std::io::Cursor;

use collab_ingest::{Actor, CameraFrames, CameraSpec, Episode, EpisodeMeta, ImageFormat};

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

pub fn frame_png(w: u32, h: u32, step: usize, seed: u64) -> Vec<u8> {
    let mut rng = Rng::new(seed ^ step as u64);
    let bx = (step as u32 * 2 + seed as u32 * 5) % w.max(1);
    let by = (h / 2 + (step as u32 % 7)) % h.max(1);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let noise = (rng.next_u64() & 7) as u8;
        if x.abs_diff(bx) < w / 8 && y.abs_diff(by) < h / 8 {
            image::Rgb([200, 40 + noise, 30])
        } else {
            image::Rgb([
                (x * 255 / w) as u8 / 2 + noise,
                (y * 255 / h) as u8 / 2 + 60,
                120 + noise,
            ])
        }
    });
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

pub const TASKS: [(&str, &str); 3] = [
    ("pick-place-v3", "pick up the puck and place it at the goal"),
    ("drawer-open-v3", "open the drawer"),
    ("button-press-v3", "press the button"),
];

pub fn episode(index: u64, steps: usize, w: u32, h: u32) -> Episode {
    let (task, instruction) = TASKS[(index % TASKS.len() as u64) as usize];
    let mut rng = Rng::new(index + 17);
    let fps = 80.0;
    let actors: Vec<Actor> = (0..steps)
        .map(|i| {
            if i % 5 == 4 {
                Actor::Expert
            } else {
                Actor::Policy
            }
        })
        .collect();
    let spec = CameraSpec {
        name: "main".into(),
        width: w,
        height: h,
        format: ImageFormat::Png,
    };
    let frames = (0..steps).map(|i| frame_png(w, h, i, index)).collect();
    let mut cameras = BTreeMap::new();
    cameras.insert(
        "main".to_string(),
        CameraFrames {
            spec: spec.clone(),
            frames,
        },
    );
    let uid = format!("sample-ep-{index}");
    Episode {
        recording_uid: format!("sample-rec-{}", index / 4),
        content_hash: *blake3::hash(uid.as_bytes()).as_bytes(),
        uid,
        meta: EpisodeMeta {
            task: task.into(),
            instruction: instruction.into(),
            fps,
            robot_type: "sawyer".into(),
            source: "sample".into(),
            policy: "tiny-vla@1".into(),
            expert_kind: "scripted".into(),
            operator_id: "".into(),
            schedule: "every-5".into(),
            state_dim: 39,
            action_dim: 4,
            cameras: vec![spec],
            state_names: Vec::new(),
            extra: serde_json::json!({}),
            success: index % 3 != 2,
            end_reason: if index % 3 != 2 {
                "success".into()
            } else {
                "max_steps".into()
            },
        },
        timestamps: (0..steps).map(|i| i as f64 / fps).collect(),
        states: (0..steps * 39).map(|_| rng.f32()).collect(),
        actions: (0..steps * 4).map(|_| rng.f32()).collect(),
        expert_latency_s: actors
            .iter()
            .map(|a| if *a == Actor::Expert { 0.2 } else { 0.0 })
            .collect(),
        actors,
        rewards: (0..steps).map(|i| i as f32 / steps as f32).collect(),
        success: (0..steps)
            .map(|i| index % 3 != 2 && i + 1 == steps)
            .collect(),
        cameras,
    }
}
