//! The validation report of one import: what each topic held, how the streams met the
//! control clock, what was dropped and why. Printed by `collab-data import` (table or `--json`)
//! and stored with the commit that holds the file's episodes.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use super::align::Ns;
use super::read::TopicStats;

/// One file's import.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImportReport {
    /// The file as given.
    pub file: String,
    /// BLAKE3 of the file's bytes (the recording uid is made from it).
    pub file_blake3: String,
    pub mapping: String,
    /// BLAKE3 of the mapping file.
    pub mapping_blake3: String,
    pub fps: f64,
    pub rule: String,
    pub max_staleness_s: f64,
    /// Every topic in the file, mapped or not.
    pub topics: Vec<TopicReport>,
    /// Every mapped stream (a topic can feed several).
    pub streams: Vec<StreamReport>,
    pub cameras: Vec<CameraAlignment>,
    pub episodes: Vec<EpisodeSteps>,
    /// Control ticks over all episodes, those kept as steps, and those dropped.
    pub ticks: u64,
    pub steps: u64,
    pub dropped: u64,
    /// Dropped ticks by the stream that was stale (a tick stale in two streams counts in both).
    pub dropped_by: BTreeMap<String, u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopicReport {
    pub topic: String,
    pub schema: String,
    pub message_encoding: String,
    /// What the mapping uses it for (`state[0]`, `action[0]`, `camera.front`, `actor`, ...);
    /// empty when it is ignored.
    pub roles: Vec<String>,
    pub messages: u64,
    /// Seconds from the file's first message.
    pub first_s: Option<f64>,
    pub last_s: Option<f64>,
    /// (messages - 1) / (last - first).
    pub rate_hz: Option<f64>,
    /// Intervals longer than twice the median interval, and the longest interval.
    pub gaps: u64,
    pub max_interval_s: Option<f64>,
}

/// How one mapped stream met the control clock (over every tick, kept or dropped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamReport {
    pub role: String,
    pub topic: String,
    pub max_staleness_s: f64,
    /// Staleness of the sample each tick took, seconds.
    pub staleness_p50_s: Option<f64>,
    pub staleness_p95_s: Option<f64>,
    pub staleness_max_s: Option<f64>,
    /// Ticks this stream made stale (or had no sample for).
    pub stale_ticks: u64,
}

/// A camera's frames against the control clock, over the kept steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraAlignment {
    pub name: String,
    pub topic: String,
    pub width: u32,
    pub height: u32,
    /// `png` (encoded here from raw pixels) or the compressed format as sent.
    pub format: String,
    /// The source encoding (`rgb8`, `jpeg`, ...).
    pub encoding: String,
    /// Frame time minus step time, seconds: mean and largest magnitude.
    pub offset_mean_s: Option<f64>,
    pub offset_max_abs_s: Option<f64>,
    /// Frames the camera sent in the episodes' spans, distinct frames used, steps that reused
    /// the previous step's frame, frames never used.
    pub frames_in_span: u64,
    pub frames_used: u64,
    pub steps_repeating: u64,
    pub frames_unused: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSteps {
    pub uid: String,
    /// Seconds from the file's first message to the episode's first tick.
    pub start_s: f64,
    pub ticks: u64,
    pub steps: u64,
    pub dropped: u64,
    /// Episodes stored from this span: 0 (no step kept), 1, or the runs between drops with
    /// `split_at_drops` (uids `<uid>-0`, `<uid>-1`, ...).
    #[serde(default)]
    pub episodes: u64,
}

/// A topic's counts, rate and gaps from its message times.
pub(super) fn topic_report(
    topic: &str,
    st: &TopicStats,
    roles: Option<&Vec<String>>,
    origin: Ns,
) -> TopicReport {
    let mut t = st.times.clone();
    t.sort_unstable();
    let secs = |x: Ns| (x - origin) as f64 / 1e9;
    let mut intervals: Vec<Ns> = t.windows(2).map(|w| w[1] - w[0]).collect();
    intervals.sort_unstable();
    let median = intervals.get(intervals.len() / 2).copied();
    let gaps = median.map_or(0, |m| {
        intervals.iter().filter(|&&i| i > 2 * m).count() as u64
    });
    let span = match (t.first(), t.last()) {
        (Some(a), Some(b)) if b > a => Some((b - a) as f64 / 1e9),
        _ => None,
    };
    TopicReport {
        topic: topic.into(),
        schema: st.schema.clone(),
        message_encoding: st.encoding.clone(),
        roles: roles.cloned().unwrap_or_default(),
        messages: t.len() as u64,
        first_s: t.first().map(|&x| secs(x)),
        last_s: t.last().map(|&x| secs(x)),
        rate_hz: span.map(|s| (t.len() - 1) as f64 / s),
        gaps,
        max_interval_s: intervals.last().map(|&i| i as f64 / 1e9),
    }
}
