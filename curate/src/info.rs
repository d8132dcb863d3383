//! meta/info.json, as LeRobot 0.6.1 writes it (`DatasetInfo.to_dict()`, `json.dump(indent=4)`).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::{CurateError, Result};
use crate::features::Features;
use crate::fsio;

pub const CODEBASE_VERSION: &str = "v3.0";
pub const INFO_PATH: &str = "meta/info.json";
pub const STATS_PATH: &str = "meta/stats.json";
pub const TASKS_PATH: &str = "meta/tasks.parquet";
pub const EPISODES_DIR: &str = "meta/episodes";
pub const DATA_DIR: &str = "data";
pub const DEFAULT_CHUNK_SIZE: u64 = 1000;
pub const DEFAULT_DATA_FILE_SIZE_IN_MB: u64 = 100;
pub const DEFAULT_VIDEO_FILE_SIZE_IN_MB: u64 = 200;
pub const DEFAULT_DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const DEFAULT_VIDEO_PATH: &str =
    "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
pub const DEFAULT_EPISODES_PATH: &str =
    "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

/// meta/info.json. Field order is LeRobot's (`dataclasses.asdict(DatasetInfo)`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    pub codebase_version: String,
    pub fps: u32,
    pub features: Features,
    #[serde(default)]
    pub total_episodes: u64,
    #[serde(default)]
    pub total_frames: u64,
    #[serde(default)]
    pub total_tasks: u64,
    #[serde(default = "default_chunks_size")]
    pub chunks_size: u64,
    #[serde(default = "default_data_mb")]
    pub data_files_size_in_mb: u64,
    #[serde(default = "default_video_mb")]
    pub video_files_size_in_mb: u64,
    #[serde(default = "default_data_path")]
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    #[serde(default)]
    pub robot_type: Option<String>,
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tools: Option<Value>,
    /// Keys LeRobot 0.6.1 does not know (it ignores them with a warning); kept on round-trip.
    #[serde(flatten)]
    pub extra: BTreeMap<String, Value>,
}

fn default_chunks_size() -> u64 {
    DEFAULT_CHUNK_SIZE
}
fn default_data_mb() -> u64 {
    DEFAULT_DATA_FILE_SIZE_IN_MB
}
fn default_video_mb() -> u64 {
    DEFAULT_VIDEO_FILE_SIZE_IN_MB
}
fn default_data_path() -> String {
    DEFAULT_DATA_PATH.to_string()
}

impl DatasetInfo {
    /// An empty dataset's info (`create_empty_dataset_info`).
    pub fn new(fps: u32, features: Features, robot_type: Option<String>) -> Self {
        let use_videos = !features.video_keys().is_empty();
        DatasetInfo {
            codebase_version: CODEBASE_VERSION.to_string(),
            fps,
            features,
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            chunks_size: DEFAULT_CHUNK_SIZE,
            data_files_size_in_mb: DEFAULT_DATA_FILE_SIZE_IN_MB,
            video_files_size_in_mb: DEFAULT_VIDEO_FILE_SIZE_IN_MB,
            data_path: DEFAULT_DATA_PATH.to_string(),
            video_path: use_videos.then(|| DEFAULT_VIDEO_PATH.to_string()),
            robot_type,
            splits: BTreeMap::new(),
            tools: None,
            extra: BTreeMap::new(),
        }
    }

    pub fn load(root: &Path) -> Result<Self> {
        let path = root.join(INFO_PATH);
        let bytes = std::fs::read(&path).map_err(|e| CurateError::io(&path, "read", e))?;
        let info: DatasetInfo =
            serde_json::from_slice(&bytes).map_err(|source| CurateError::Json {
                path: INFO_PATH.into(),
                source,
            })?;
        if info.fps == 0 {
            return Err(CurateError::format(INFO_PATH, "fps", "must be positive"));
        }
        if info.chunks_size == 0 {
            return Err(CurateError::format(
                INFO_PATH,
                "chunks_size",
                "must be positive",
            ));
        }
        Ok(info)
    }

    /// The JSON text, formatted like Python's `json.dump(indent=4, ensure_ascii=False)`.
    pub fn to_json(&self) -> Vec<u8> {
        fsio::to_json_pretty(self)
    }

    /// Replaces meta/info.json atomically.
    pub fn store(&self, root: &Path) -> Result<()> {
        fsio::write_atomic(root, INFO_PATH, &self.to_json())
    }

    /// A `data/` file's path for a chunk and file index (formats `data_path`).
    pub fn data_file(&self, chunk: u64, file: u64) -> String {
        format_path(&self.data_path, None, chunk, file)
    }

    /// A video file's path (formats `video_path`), if the dataset has videos.
    pub fn video_file(&self, video_key: &str, chunk: u64, file: u64) -> Option<String> {
        self.video_path
            .as_deref()
            .map(|p| format_path(p, Some(video_key), chunk, file))
    }
}

/// The episodes metadata file of a chunk and file index.
pub fn episodes_file(chunk: u64, file: u64) -> String {
    format_path(DEFAULT_EPISODES_PATH, None, chunk, file)
}

/// Formats LeRobot's Python path templates (`{chunk_index:03d}`, `{file_index:03d}`,
/// `{video_key}`).
pub fn format_path(template: &str, video_key: Option<&str>, chunk: u64, file: u64) -> String {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(start) = rest.find('{') {
        out.push_str(&rest[..start]);
        let Some(end) = rest[start..].find('}') else {
            out.push_str(&rest[start..]);
            return out;
        };
        let spec = &rest[start + 1..start + end];
        let (name, fmt) = spec.split_once(':').unwrap_or((spec, ""));
        let value = match name {
            "chunk_index" => Some(chunk),
            "file_index" => Some(file),
            _ => None,
        };
        match (name, value) {
            (_, Some(v)) => {
                let width: usize = fmt
                    .trim_start_matches('0')
                    .trim_end_matches('d')
                    .parse()
                    .unwrap_or(0);
                out.push_str(&format!("{v:0width$}"));
            }
            ("video_key", None) => out.push_str(video_key.unwrap_or("")),
            _ => out.push_str(&rest[start..start + end + 1]),
        }
        rest = &rest[start + end + 1..];
    }
    out.push_str(rest);
    out
}

/// The next (chunk, file) after this one (`update_chunk_file_indices`).
pub fn next_chunk_file(chunk: u64, file: u64, chunks_size: u64) -> (u64, u64) {
    if file + 1 >= chunks_size {
        (chunk + 1, 0)
    } else {
        (chunk, file + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_lerobot_templates() {
        assert_eq!(
            format_path(DEFAULT_DATA_PATH, None, 0, 7),
            "data/chunk-000/file-007.parquet"
        );
        assert_eq!(
            format_path(DEFAULT_VIDEO_PATH, Some("observation.images.top"), 12, 1234),
            "videos/observation.images.top/chunk-012/file-1234.mp4"
        );
        assert_eq!(
            episodes_file(1, 2),
            "meta/episodes/chunk-001/file-002.parquet"
        );
    }

    #[test]
    fn chunk_rollover() {
        assert_eq!(next_chunk_file(0, 0, 1000), (0, 1));
        assert_eq!(next_chunk_file(0, 999, 1000), (1, 0));
        assert_eq!(next_chunk_file(3, 0, 1), (4, 0));
    }
}
