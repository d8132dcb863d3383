//! Synthetic episodes for the examples: MetaWorld-like shapes (39-d state, 4-d action, one
//! camera of PNG frames showing a moving block over a gradient). Built by the tests' builder,
//! with the examples' own tasks, frames and labels.

#[allow(dead_code)]
#[path = "../../tests/common/synthetic.rs"]
mod synthetic;

use collab_ingest::{Actor, Episode};
use rand::RngExt;
use synthetic::EpisodeOpts;

/// A block moving with the step over a gradient, with a little noise: a scene-like frame, so
/// the benchmarks' PNG sizes and decode times are nearer a camera's than noise frames give.
fn scene_png(w: u32, h: u32, seed: u64, _camera: usize, step: usize) -> Vec<u8> {
    let mut rng = synthetic::rng(seed ^ step as u64);
    let bx = (step as u32 * 2 + seed as u32 * 5) % w.max(1);
    let by = (h / 2 + (step as u32 % 7)) % h.max(1);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let noise = rng.random::<u8>() & 7;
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
    synthetic::encode_png(&img)
}

pub const TASKS: [(&str, &str); 3] = [
    ("pick-place-v3", "pick up the puck and place it at the goal"),
    ("drawer-open-v3", "open the drawer"),
    ("button-press-v3", "press the button"),
];

/// Sample episode `index`: the tasks in turn, every fifth step the expert's, four episodes a
/// recording, every third one a failure.
pub fn episode(index: u64, steps: usize, w: u32, h: u32) -> Episode {
    let (task, instruction) = TASKS[(index % TASKS.len() as u64) as usize];
    let uid = format!("sample-ep-{index}");
    let mut e = synthetic::episode(
        &uid,
        index,
        &EpisodeOpts {
            steps,
            cameras: vec![("main".into(), w, h)],
            instruction: instruction.into(),
            task: task.into(),
            expert_every: 5,
            frame: scene_png,
            ..Default::default()
        },
    );
    let success = index % 3 != 2;
    e.recording_uid = format!("sample-rec-{}", index / 4);
    let m = &mut e.meta;
    m.source = "sample".into();
    m.policy = "tiny-vla@1".into();
    m.operator_id = String::new();
    m.schedule = "every-5".into();
    m.state_names = Vec::new();
    m.extra = serde_json::json!({});
    m.success = success;
    m.end_reason = if success { "success" } else { "max_steps" }.into();
    e.expert_latency_s = e
        .actors
        .iter()
        .map(|a| if *a == Actor::Expert { 0.2 } else { 0.0 })
        .collect();
    e.rewards = (0..steps).map(|i| i as f32 / steps as f32).collect();
    e.success = (0..steps).map(|i| success && i + 1 == steps).collect();
    e
}
