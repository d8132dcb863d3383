//! The expert-data buffer (the paper's Algorithm 1): the expert frames committed to a dataset
//! since the last training trigger, counted from the commit log. Datasets only grow by whole
//! episodes with rising `episode_index`, so the buffer since version V is exactly the
//! episodes past V's count.

use crate::error::Result;
use collab_curate::DatasetReader;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How full the buffer is.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BufferFill {
    /// The dataset version the buffer counts from (None: from the start).
    pub since_version: Option<u64>,
    /// The dataset's newest version.
    pub head_version: Option<u64>,
    /// Episodes committed since `since_version`.
    pub new_episodes: u64,
    /// Of those, episodes with at least one expert frame.
    pub expert_episodes: u64,
    /// Expert frames in them (the pairs a fine-tune trains on).
    pub expert_frames: u64,
}

/// Counts the buffer of `dataset` since `since_version` (reads only).
pub fn expert_buffer(dataset: &Path, since_version: Option<u64>) -> Result<BufferFill> {
    let head = DatasetReader::open(dataset)?;
    let base = match since_version {
        Some(v) => {
            DatasetReader::open_version(dataset, v)?
                .info()
                .total_episodes as usize
        }
        None => 0,
    };
    let new = head.episodes()?.get(base..).unwrap_or(&[]);
    let expert: Vec<i64> = new
        .iter()
        .map(|e| e.collab.as_ref().map_or(0, |c| c.expert_steps))
        .collect();
    Ok(BufferFill {
        since_version,
        head_version: head.version(),
        new_episodes: new.len() as u64,
        expert_episodes: expert.iter().filter(|n| **n > 0).count() as u64,
        expert_frames: expert.iter().map(|n| *n as u64).sum(),
    })
}
