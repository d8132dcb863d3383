//! The mapping file (TOML, docs/mapping.md): which topics and fields of a foreign MCAP become
//! which LeRobot features, and how they are aligned to the control clock.
//!
//! Parsed with serde (unknown keys refused, so a typo is an error, not a silently ignored
//! setting), then checked as a whole by [`Mapping::parse`]: every error names the mapping file
//! and the key.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::error::{IngestError, Location};

/// A whole mapping file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// A label for reports and the commit (default: the file's stem).
    #[serde(default)]
    pub name: String,
    /// The control rate in Hz: one dataset frame per tick (a whole number, as LeRobot's fps).
    pub fps: f64,
    #[serde(default)]
    pub robot_type: String,
    /// The episodes' `source` (default `ros2`).
    #[serde(default = "default_source")]
    pub source: String,
    #[serde(default)]
    pub alignment: Alignment,
    #[serde(default)]
    pub episodes: Episodes,
    /// The task name (LeRobot's `task`): a constant, a topic field or a metadata key.
    pub task: Text,
    /// The instruction (default: the task).
    #[serde(default)]
    pub instruction: Option<Text>,
    /// `observation.state`: the streams concatenated in this order.
    pub state: Vec<Numbers>,
    /// `action`: the streams concatenated in this order.
    pub action: Vec<Numbers>,
    /// Cameras, stored as PNG (`sensor_msgs/Image`) or as sent (`sensor_msgs/CompressedImage`).
    #[serde(default, rename = "camera")]
    pub cameras: Vec<Camera>,
    /// Who commanded each step.
    #[serde(default)]
    pub actor: ActorSource,
    /// A per-step reward (default 0).
    #[serde(default)]
    pub reward: Option<Scalar>,
    /// Per-step success (default: every step false, or this constant).
    #[serde(default)]
    pub success: Option<SuccessSource>,
    /// Constant episode metadata (`expert_kind`, `operator_id`, `policy`, `schedule`).
    #[serde(default)]
    pub meta: MetaConstants,
}

fn default_source() -> String {
    "ros2".into()
}

/// How a stream's samples are chosen for a control tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    /// The latest sample at or before the tick (causal: what a controller could have seen).
    #[default]
    Previous,
    /// The sample closest in time, before or after.
    Nearest,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Alignment {
    pub rule: Rule,
    /// A step whose sample of a required stream is further than this from the tick is
    /// dropped (and counted); every stream can set its own.
    pub max_staleness_s: f64,
}

impl Default for Alignment {
    fn default() -> Self {
        Alignment {
            rule: Rule::Previous,
            max_staleness_s: 0.1,
        }
    }
}

/// Where episodes begin and end.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Episodes {
    pub split: Split,
    /// `split = "marker"`: every message on this topic starts an episode.
    pub marker_topic: Option<String>,
    /// `split = "gap"`: a gap longer than this in the first state stream ends an episode.
    pub gap_s: Option<f64>,
    /// Dropped ticks end an episode and the next kept tick starts another (`<uid>-0`,
    /// `<uid>-1`, ...), so no frame's history or action chunk spans a drop. Default: the
    /// kept steps stay one episode, numbered on.
    pub split_at_drops: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// The whole file is one episode.
    #[default]
    File,
    Marker,
    Gap,
}

/// Which time a message is placed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stamp {
    /// The MCAP message's `log_time` (when the recorder received it).
    #[default]
    LogTime,
    /// The message's own `header.stamp` (`builtin_interfaces/Time`).
    Header,
}

/// Numbers from one topic: one field (a number or a numeric array, optionally picked by
/// index or by name), or several, concatenated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Numbers {
    pub topic: String,
    /// The schema name the topic must have (`sensor_msgs/msg/JointState`); checked when given.
    #[serde(default)]
    pub schema: Option<String>,
    /// One field path (`position`, `pose.position.x`, `data[2]`).
    #[serde(default)]
    pub field: Option<String>,
    /// Several field paths, each a number or a numeric array, concatenated in this order.
    #[serde(default)]
    pub fields: Vec<String>,
    /// Pick these elements of `field` by name, matched against the string array `names_field`
    /// of the same message (JointState's `name`), in this order.
    #[serde(default)]
    pub names: Vec<String>,
    #[serde(default = "default_names_field")]
    pub names_field: String,
    /// Pick these elements of `field` by position.
    #[serde(default)]
    pub index: Vec<usize>,
    /// Feature names for the values (default: the names, or `field[i]`, or the field paths).
    #[serde(default)]
    pub labels: Vec<String>,
    #[serde(default)]
    pub stamp: Stamp,
    #[serde(default)]
    pub max_staleness_s: Option<f64>,
}

fn default_names_field() -> String {
    "name".into()
}

/// One number (or bool) from one topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scalar {
    pub topic: String,
    #[serde(default)]
    pub schema: Option<String>,
    #[serde(default = "default_data_field")]
    pub field: String,
    #[serde(default)]
    pub stamp: Stamp,
    #[serde(default)]
    pub max_staleness_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// The LeRobot feature is `observation.images.<name>`.
    pub name: String,
    pub topic: String,
    #[serde(default)]
    pub schema: Option<String>,
    #[serde(default)]
    pub stamp: Stamp,
    #[serde(default)]
    pub max_staleness_s: Option<f64>,
}

/// A string per episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "expected a string, { topic = \"/t\", field = \"data\" } or { metadata = \"name\", key = \"k\" }"
)]
pub enum Text {
    Constant(String),
    /// A string field of a topic (`std_msgs/String`'s `data`): its latest message at or before
    /// the episode's first step, else its first message.
    Topic(TextTopic),
    /// A key of an MCAP metadata record.
    Metadata(TextMetadata),
}

// The tables of untagged enums are structs of their own: only a struct can refuse unknown
// keys, and a table with a typo must not quietly match another variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextTopic {
    pub topic: String,
    #[serde(default = "default_data_field")]
    pub field: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextMetadata {
    pub metadata: String,
    pub key: String,
}

fn default_data_field() -> String {
    "data".into()
}

/// Who commanded each step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "expected \"policy\", \"expert\", or a table with topic (field, expert_when, schema, stamp, max_staleness_s)"
)]
pub enum ActorSource {
    /// `"policy"` or `"expert"` for every step.
    Constant(String),
    /// A boolean (or numeric, non-zero = true) field, aligned like the other streams.
    Topic(ActorTopic),
}

/// The actor from a topic: the expert commanded the steps where the field equals
/// `expert_when`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorTopic {
    pub topic: String,
    #[serde(default = "default_data_field")]
    pub field: String,
    #[serde(default = "default_true")]
    pub expert_when: bool,
    #[serde(default)]
    pub schema: Option<String>,
    #[serde(default)]
    pub stamp: Stamp,
    #[serde(default)]
    pub max_staleness_s: Option<f64>,
}

impl Default for ActorSource {
    fn default() -> Self {
        ActorSource::Constant("expert".into())
    }
}

fn default_true() -> bool {
    true
}

/// Per-step success.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "expected true, false, or a table with topic (field, schema, stamp, max_staleness_s)"
)]
pub enum SuccessSource {
    Constant(bool),
    /// A boolean (or numeric, non-zero = true) field aligned like the other streams.
    Topic(Scalar),
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetaConstants {
    pub expert_kind: String,
    pub operator_id: String,
    pub policy: String,
    pub schedule: String,
}

/// A mapping as the importer uses it: the file's settings, where it came from and its digest
/// (part of every imported episode's content hash, so another mapping of the same file is
/// other content).
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedMapping {
    pub mapping: Mapping,
    pub path: PathBuf,
    /// BLAKE3 of the file's bytes, hex.
    pub digest: String,
}

impl LoadedMapping {
    /// Reads and checks the mapping file at `path`.
    pub fn load(path: &Path) -> Result<LoadedMapping, IngestError> {
        let bytes = std::fs::read(path).map_err(|e| IngestError::io(path, e))?;
        let text = std::str::from_utf8(&bytes).map_err(|e| IngestError::Mapping {
            at: Box::new(Location::file(path)),
            key: String::new(),
            reason: format!("not UTF-8: {e}"),
        })?;
        let mut mapping = Mapping::parse(path, text)?;
        if mapping.name.is_empty() {
            mapping.name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
        }
        Ok(LoadedMapping {
            mapping,
            path: path.into(),
            digest: blake3::hash(&bytes).to_hex().to_string(),
        })
    }
}

impl Mapping {
    /// Parses and checks a mapping; `label` names the file in errors.
    pub fn parse(label: &Path, text: &str) -> Result<Mapping, IngestError> {
        let bad = |key: &str, reason: String| IngestError::Mapping {
            at: Box::new(Location::file(label)),
            key: key.into(),
            reason,
        };
        let m: Mapping = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            let reason = e.message().to_string();
            bad(
                "",
                match line {
                    Some(l) => format!("line {l}: {reason}"),
                    None => reason,
                },
            )
        })?;
        if !crate::reader::fps_is_valid(m.fps) {
            return Err(bad(
                "fps",
                format!(
                    "{} is not a whole number of Hz in 1..={}",
                    m.fps,
                    crate::reader::MAX_FPS
                ),
            ));
        }
        check_staleness("alignment.max_staleness_s", m.alignment.max_staleness_s)
            .map_err(|r| bad("alignment.max_staleness_s", r))?;
        if m.state.is_empty() {
            return Err(bad(
                "state",
                "at least one [[state]] stream is needed".into(),
            ));
        }
        if m.action.is_empty() {
            return Err(bad(
                "action",
                "at least one [[action]] stream is needed".into(),
            ));
        }
        for (i, s) in m.state.iter().enumerate() {
            s.check()
                .map_err(|(k, r)| bad(&format!("state[{i}].{k}"), r))?;
        }
        for (i, s) in m.action.iter().enumerate() {
            s.check()
                .map_err(|(k, r)| bad(&format!("action[{i}].{k}"), r))?;
        }
        let mut names = std::collections::HashSet::new();
        for (i, c) in m.cameras.iter().enumerate() {
            crate::reader::check_camera_name(&c.name)
                .map_err(|r| bad(&format!("camera[{i}].name"), r))?;
            if !names.insert(&c.name) {
                return Err(bad(
                    &format!("camera[{i}].name"),
                    format!("camera {:?} is named twice", c.name),
                ));
            }
            if let Some(s) = c.max_staleness_s {
                check_staleness("", s)
                    .map_err(|r| bad(&format!("camera[{i}].max_staleness_s"), r))?;
            }
        }
        if let ActorSource::Constant(c) = &m.actor {
            if c != "policy" && c != "expert" {
                return Err(bad(
                    "actor",
                    format!("{c:?} is neither \"policy\" nor \"expert\" (or a table with topic and field)"),
                ));
            }
        }
        match (m.episodes.split, &m.episodes.marker_topic, m.episodes.gap_s) {
            (Split::Marker, None, _) => {
                return Err(bad(
                    "episodes.marker_topic",
                    "split = \"marker\" needs marker_topic".into(),
                ))
            }
            (Split::Gap, _, None) => {
                return Err(bad("episodes.gap_s", "split = \"gap\" needs gap_s".into()))
            }
            (Split::Gap, _, Some(g)) if !(g.is_finite() && g > 0.0) => {
                return Err(bad(
                    "episodes.gap_s",
                    format!("{g} is not a positive number of seconds"),
                ))
            }
            _ => {}
        }
        Ok(m)
    }
}

fn check_staleness(_key: &str, s: f64) -> Result<(), String> {
    if s.is_nan() || s < 0.0 {
        return Err(format!("{s} is not a number of seconds >= 0 (inf allowed)"));
    }
    Ok(())
}

impl Numbers {
    /// The field paths read from each message.
    pub fn paths(&self) -> Vec<&str> {
        match &self.field {
            Some(f) => vec![f.as_str()],
            None => self.fields.iter().map(String::as_str).collect(),
        }
    }

    fn check(&self) -> Result<(), (&'static str, String)> {
        match (&self.field, self.fields.is_empty()) {
            (None, true) => return Err(("field", "give field or fields".into())),
            (Some(_), false) => return Err(("fields", "give field or fields, not both".into())),
            _ => {}
        }
        if !self.names.is_empty() && !self.index.is_empty() {
            return Err(("names", "give names or index, not both".into()));
        }
        if (!self.names.is_empty() || !self.index.is_empty()) && self.field.is_none() {
            return Err((
                "names",
                "names and index pick elements of one array `field`".into(),
            ));
        }
        if let Some(s) = self.max_staleness_s {
            check_staleness("", s).map_err(|r| ("max_staleness_s", r))?;
        }
        Ok(())
    }
}
