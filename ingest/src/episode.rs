//! The episode model: what a validated recording holds, independent of MCAP.
//!
//! Per-step data is kept columnar (one flat `Vec` per field) because the dataset
//! writer turns it straight into Arrow arrays; nothing here is per-frame structs.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Who produced a step's action. Stored in datasets as `actor` (0 policy, 1 expert).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Actor {
    Policy,
    Expert,
}

impl Actor {
    /// The dataset encoding: 0 policy, 1 expert.
    pub fn code(self) -> i64 {
        match self {
            Actor::Policy => 0,
            Actor::Expert => 1,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    Png,
    Jpeg,
}

impl ImageFormat {
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "png" => Some(ImageFormat::Png),
            "jpeg" | "jpg" => Some(ImageFormat::Jpeg),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraSpec {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub format: ImageFormat,
}

/// What the episode-start and episode-end events say about an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    pub task: String,
    pub instruction: String,
    pub fps: f64,
    pub robot_type: String,
    pub source: String,
    pub policy: String,
    pub expert_kind: String,
    pub operator_id: String,
    pub schedule: String,
    pub state_dim: usize,
    pub action_dim: usize,
    pub cameras: Vec<CameraSpec>,
    pub state_names: Vec<String>,
    /// A JSON object (`{}` when the recording gave none).
    pub extra: serde_json::Value,
    pub success: bool,
    pub end_reason: String,
}

impl EpisodeMeta {
    /// A valid episode start for tests and examples: a MetaWorld-like reach task at 10 fps,
    /// with `state_dim`/`action_dim` and one PNG camera `main` of `width` x `height`; change
    /// any field with struct update syntax (`EpisodeMeta { fps: 20.0, ..EpisodeMeta::example(..) }`).
    pub fn example(state_dim: usize, action_dim: usize, width: u32, height: u32) -> EpisodeMeta {
        EpisodeMeta {
            task: "reach-v3".into(),
            instruction: "reach the goal".into(),
            fps: 10.0,
            robot_type: "sawyer".into(),
            source: "test".into(),
            policy: String::new(),
            expert_kind: "scripted".into(),
            operator_id: String::new(),
            schedule: "fixed-interval:4".into(),
            state_dim,
            action_dim,
            cameras: vec![CameraSpec {
                name: "main".into(),
                width,
                height,
                format: crate::ImageFormat::Png,
            }],
            state_names: vec![],
            extra: serde_json::json!({}),
            success: false,
            end_reason: String::new(),
        }
    }
}

/// One camera's frames for an episode: the encoded files, passed through unchanged.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrames {
    pub spec: CameraSpec,
    /// One whole PNG/JPEG file per step.
    pub frames: Vec<Vec<u8>>,
}

/// A complete, validated episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Recording uid (from the recording's `collab` metadata).
    pub recording_uid: String,
    pub uid: String,
    /// BLAKE3 over the episode's messages (see docs/recording-format.md, Identity).
    pub content_hash: [u8; 32],
    pub meta: EpisodeMeta,
    /// Recorded seconds since episode start, one per step.
    pub timestamps: Vec<f64>,
    /// `len() == steps * state_dim`, row-major.
    pub states: Vec<f32>,
    /// `len() == steps * action_dim`, row-major.
    pub actions: Vec<f32>,
    pub actors: Vec<Actor>,
    pub expert_latency_s: Vec<f32>,
    pub rewards: Vec<f32>,
    pub success: Vec<bool>,
    /// Keyed by camera name, in the order of `meta.cameras`.
    pub cameras: BTreeMap<String, CameraFrames>,
}

impl Episode {
    pub fn len(&self) -> usize {
        self.actors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actors.is_empty()
    }

    pub fn expert_steps(&self) -> usize {
        self.actors.iter().filter(|a| **a == Actor::Expert).count()
    }

    pub fn content_hash_hex(&self) -> String {
        self.content_hash
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}
