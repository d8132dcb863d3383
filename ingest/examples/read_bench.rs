//! Read throughput: writes a session of 64x64 PNG frames with a 39-d state (MetaWorld-like)
//! and times `read_recording` on it, single-threaded.
//!
//! cargo run --release -p collab-ingest --example read_bench -- [EPISODES] [STEPS] [CAMERAS]

use collab_ingest::{
    read_recording, Actor, CameraSpec, EpisodeMeta, ImageFormat, RecordingWriter, StepInput,
    WriterOptions,
};
use std::time::Instant;

/// A smooth scene with a moving blob and a little sensor noise, like a small render.
fn frame(k: usize, cam: usize) -> Vec<u8> {
    let (bx, by) = (
        32.0 + 20.0 * (k as f32 * 0.05).sin(),
        32.0 + 16.0 * (k as f32 * 0.03 + cam as f32).cos(),
    );
    let mut seed = (k as u32).wrapping_mul(2_654_435_761) ^ cam as u32;
    let img = image::RgbImage::from_fn(64, 64, |x, y| {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        let noise = (seed & 3) as f32;
        let d = ((x as f32 - bx).powi(2) + (y as f32 - by).powi(2)).sqrt();
        let base = 90.0 + y as f32 * 1.5 + noise;
        if d < 6.0 {
            image::Rgb([220, 40 + noise as u8, 40])
        } else {
            image::Rgb([
                base as u8,
                (base * 0.9) as u8,
                (base * 0.8 + x as f32 * 0.3) as u8,
            ])
        }
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let episodes = args.first().copied().unwrap_or(20);
    let steps = args.get(1).copied().unwrap_or(500);
    let cams = args.get(2).copied().unwrap_or(1);
    let dir = std::env::temp_dir().join(format!("collab-read-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bench.mcap");

    let meta = EpisodeMeta {
        task: "pick-place-v3".into(),
        instruction: "pick up the puck".into(),
        fps: 80.0,
        robot_type: "sawyer".into(),
        source: "sim/metaworld".into(),
        policy: "tiny-vla@1".into(),
        expert_kind: "scripted".into(),
        operator_id: String::new(),
        schedule: "fixed-interval:4".into(),
        state_dim: 39,
        action_dim: 4,
        cameras: (0..cams)
            .map(|c| CameraSpec {
                name: format!("cam{c}"),
                width: 64,
                height: 64,
                format: ImageFormat::Png,
            })
            .collect(),
        state_names: vec![],
        extra: serde_json::json!({}),
        success: false,
        end_reason: String::new(),
    };
    let frames: Vec<Vec<Vec<u8>>> = (0..cams)
        .map(|c| (0..steps).map(|k| frame(k, c)).collect())
        .collect();
    let mut w = RecordingWriter::create(&path, WriterOptions::default()).unwrap();
    let t = Instant::now();
    for _ in 0..episodes {
        w.start_episode(&meta).unwrap();
        for k in 0..steps {
            let state: Vec<f32> = (0..39).map(|i| (k * 39 + i) as f32 * 1e-3).collect();
            let imgs: Vec<&[u8]> = frames.iter().map(|f| f[k].as_slice()).collect();
            let actor = if k % 5 == 4 {
                Actor::Expert
            } else {
                Actor::Policy
            };
            w.step(&StepInput {
                timestamp_s: k as f64 / 80.0,
                observation_state: &state,
                action: &[0.1, -0.2, 0.3, 1.0],
                actor,
                expert_kind: "scripted",
                expert_latency_s: 0.0,
                reward: 0.5,
                success: k + 1 == steps,
                images: &imgs,
                log_time: None,
            })
            .unwrap();
        }
        w.end_episode(true, "success").unwrap();
    }
    w.finish().unwrap();
    let write_s = t.elapsed().as_secs_f64();
    let size = std::fs::metadata(&path).unwrap().len();
    let n = episodes * steps;
    let png_bytes: usize = frames.iter().flatten().map(Vec::len).sum::<usize>() / cams.max(1);
    println!(
        "{n} steps x {cams} camera(s), {:.0} B/PNG, file {:.1} MB, written in {write_s:.2} s",
        png_bytes as f64 / steps as f64,
        size as f64 / 1e6
    );
    let mut times = vec![];
    for _ in 0..5 {
        let t = Instant::now();
        let rec = read_recording(&path).unwrap();
        times.push(t.elapsed().as_secs_f64());
        assert_eq!(rec.frames(), n);
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let (best, median) = (times[0], times[times.len() / 2]);
    println!(
        "read: best {best:.3} s = {:.0} steps/s ({:.0} images/s, {:.0} MB/s); median {median:.3} s = {:.0} steps/s",
        n as f64 / best,
        (n * cams) as f64 / best,
        size as f64 / 1e6 / best,
        n as f64 / median
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
