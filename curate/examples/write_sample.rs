//! Writes (or appends to) a sample dataset, for checking it with LeRobot:
//!
//! ```text
//! cargo run --release -p collab-curate --example write_sample -- DIR [--episodes N] [--steps S] [--size WxH]
//! ```
//! A second run on the same DIR appends N more episodes (a new data file).

#[path = "support/sample.rs"]
mod sample;

use collab_curate::{validate, Dataset, DatasetSpec};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut dir = None;
    let (mut episodes, mut steps, mut w, mut h) = (3u64, 20usize, 64u32, 64u32);
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--episodes" => {
                episodes = args[i + 1].parse().expect("--episodes N");
                i += 1;
            }
            "--steps" => {
                steps = args[i + 1].parse().expect("--steps S");
                i += 1;
            }
            "--size" => {
                let (a, b) = args[i + 1].split_once('x').expect("--size WxH");
                w = a.parse().unwrap();
                h = b.parse().unwrap();
                i += 1;
            }
            d => dir = Some(d.to_string()),
        }
        i += 1;
    }
    let dir = dir.expect("usage: write_sample DIR [--episodes N] [--steps S] [--size WxH]");
    let root = std::path::Path::new(&dir);
    let mut ds = if root.join("meta/info.json").exists() {
        Dataset::open(root).expect("open")
    } else {
        let spec = DatasetSpec::for_episode(&sample::episode(0, 1, w, h)).expect("spec");
        Dataset::create(root, "local/sample", &spec).expect("create")
    };
    let first = ds.info().total_episodes;
    let eps: Vec<_> = (first..first + episodes)
        .map(|e| sample::episode(e, steps + (e as usize % 3), w, h))
        .collect();
    let rep = ds.append(&eps).expect("append");
    println!(
        "appended {} episodes ({} frames) to {dir}: {:?}; dataset now {} episodes, {} frames",
        rep.episodes.len(),
        rep.frames,
        rep.data_files,
        rep.total_episodes,
        rep.total_frames
    );
    let v = validate(root);
    for x in &v {
        println!("violation: {x}");
    }
    assert!(v.is_empty());
}
