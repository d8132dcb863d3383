//! The feature schema: info.json `features` (dtype, shape, names), derived from an
//! episode's meta, plus its Arrow and HuggingFace `datasets` forms.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_schema::{DataType, Field, Fields, Schema};
use collab_ingest::EpisodeMeta;
use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{json, Value};

use crate::error::{CurateError, Result};

pub const OBS_STATE: &str = "observation.state";
pub const ACTION: &str = "action";
pub const IMAGE_PREFIX: &str = "observation.images.";
pub const TIMESTAMP: &str = "timestamp";
pub const FRAME_INDEX: &str = "frame_index";
pub const EPISODE_INDEX: &str = "episode_index";
pub const INDEX: &str = "index";
pub const TASK_INDEX: &str = "task_index";
pub const REWARD: &str = "next.reward";
pub const DONE: &str = "next.done";
pub const SUCCESS: &str = "next.success";
pub const ACTOR: &str = "actor";
pub const INTERVENTION: &str = "intervention";
pub const EXPERT_LATENCY: &str = "expert_latency_s";
/// The step's recorded time (`Step.timestamp_s`, seconds since the episode's start), kept
/// exactly beside LeRobot's `timestamp` (which must be `frame_index / fps`). Not named
/// `observation.*`: LeRobot takes every `observation.*` feature for a policy input.
pub const RECORDED_TIMESTAMP: &str = "recorded_timestamp_s";

/// The columns LeRobot fills in itself (`DEFAULT_FEATURES`), in its order.
pub const DEFAULT_FEATURE_KEYS: [&str; 5] =
    [TIMESTAMP, FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX];

/// The feature key of a camera: `observation.images.<name>`.
pub fn camera_key(name: &str) -> String {
    format!("{IMAGE_PREFIX}{name}")
}

/// One entry of info.json `features`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    /// `null`, a list of names, or (in some LeRobot datasets) a dict of lists.
    #[serde(default)]
    pub names: Value,
    /// Video stream information (LeRobot writes it for `video` features).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<Value>,
    /// Keys this crate does not interpret, kept so a foreign info.json round-trips.
    #[serde(flatten)]
    pub extra: BTreeMap<String, Value>,
}

impl Feature {
    pub fn new(dtype: &str, shape: Vec<usize>, names: Value) -> Self {
        Feature {
            dtype: dtype.to_string(),
            shape,
            names,
            info: None,
            extra: BTreeMap::new(),
        }
    }

    fn scalar(dtype: &str) -> Self {
        Feature::new(dtype, vec![1], Value::Null)
    }

    pub fn is_image(&self) -> bool {
        self.dtype == "image"
    }

    pub fn is_video(&self) -> bool {
        self.dtype == "video"
    }

    /// Image or video.
    pub fn is_visual(&self) -> bool {
        self.is_image() || self.is_video()
    }

    /// Whether LeRobot computes stats for this feature (everything but strings/language).
    pub fn has_stats(&self) -> bool {
        !matches!(self.dtype.as_str(), "string" | "language")
    }

    /// The number of values per frame for a numeric feature (product of the shape).
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// The Arrow type of the column in `data/` (None for video, which lives in `videos/`).
    pub fn arrow_type(&self) -> Option<DataType> {
        if self.is_video() {
            return None;
        }
        if self.is_image() {
            return Some(image_struct_type());
        }
        let scalar = scalar_arrow_type(&self.dtype)?;
        match self.shape.as_slice() {
            [1] => Some(scalar),
            [n] => Some(DataType::FixedSizeList(
                Arc::new(Field::new("element", scalar, true)),
                *n as i32,
            )),
            _ => None,
        }
    }

    /// The HuggingFace `datasets` feature (what its writer puts in the Parquet footer).
    pub fn hf_feature(&self) -> Option<Value> {
        if self.is_video() {
            return None;
        }
        if self.is_image() {
            return Some(json!({"_type": "Image"}));
        }
        match self.shape.as_slice() {
            [1] => Some(json!({"dtype": self.dtype, "_type": "Value"})),
            [n] => Some(json!({
                "feature": {"dtype": self.dtype, "_type": "Value"},
                "length": n,
                "_type": "List",
            })),
            _ => None,
        }
    }
}

/// `struct<bytes: binary, path: string>`, HuggingFace's `Image` storage.
pub fn image_struct_type() -> DataType {
    DataType::Struct(image_struct_fields())
}

pub fn image_struct_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

/// The Arrow type of a LeRobot scalar dtype.
pub fn scalar_arrow_type(dtype: &str) -> Option<DataType> {
    Some(match dtype {
        "float32" => DataType::Float32,
        "float64" => DataType::Float64,
        "float16" => DataType::Float16,
        "int64" => DataType::Int64,
        "int32" => DataType::Int32,
        "int16" => DataType::Int16,
        "int8" => DataType::Int8,
        "uint64" => DataType::UInt64,
        "uint32" => DataType::UInt32,
        "uint16" => DataType::UInt16,
        "uint8" => DataType::UInt8,
        "bool" => DataType::Boolean,
        "string" => DataType::Utf8,
        _ => return None,
    })
}

/// info.json `features`: an ordered map (the order is the column order of `data/`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Features(pub Vec<(String, Feature)>);

impl Features {
    /// The features of a dataset holding episodes like this one: LeRobot's standard columns
    /// plus the collaboration ones (docs/dataset-format.md).
    pub fn for_episode(meta: &EpisodeMeta) -> Features {
        let mut f = Vec::new();
        let state_names =
            if !meta.state_names.is_empty() && meta.state_names.len() == meta.state_dim {
                json!(meta.state_names)
            } else {
                Value::Null
            };
        f.push((
            OBS_STATE.to_string(),
            Feature::new("float32", vec![meta.state_dim], state_names),
        ));
        f.push((
            ACTION.to_string(),
            Feature::new("float32", vec![meta.action_dim], Value::Null),
        ));
        for cam in &meta.cameras {
            f.push((
                camera_key(&cam.name),
                Feature::new(
                    "image",
                    vec![cam.height as usize, cam.width as usize, 3],
                    json!(["height", "width", "channels"]),
                ),
            ));
        }
        f.push((REWARD.to_string(), Feature::scalar("float32")));
        f.push((DONE.to_string(), Feature::scalar("bool")));
        f.push((SUCCESS.to_string(), Feature::scalar("bool")));
        f.push((ACTOR.to_string(), Feature::scalar("int64")));
        f.push((INTERVENTION.to_string(), Feature::scalar("bool")));
        f.push((EXPERT_LATENCY.to_string(), Feature::scalar("float32")));
        f.push((RECORDED_TIMESTAMP.to_string(), Feature::scalar("float64")));
        f.push((TIMESTAMP.to_string(), Feature::scalar("float32")));
        for k in [FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX] {
            f.push((k.to_string(), Feature::scalar("int64")));
        }
        Features(f)
    }

    pub fn get(&self, key: &str) -> Option<&Feature> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, f)| f)
    }

    pub fn contains(&self, key: &str) -> bool {
        self.get(key).is_some()
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, &Feature)> {
        self.0.iter().map(|(k, f)| (k.as_str(), f))
    }

    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(|(k, _)| k.as_str())
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Image features (stored in `data/`), in order.
    pub fn image_keys(&self) -> Vec<&str> {
        self.iter()
            .filter(|(_, f)| f.is_image())
            .map(|(k, _)| k)
            .collect()
    }

    /// Video features (stored in `videos/`), in order.
    pub fn video_keys(&self) -> Vec<&str> {
        self.iter()
            .filter(|(_, f)| f.is_video())
            .map(|(k, _)| k)
            .collect()
    }

    /// The Arrow schema of `data/` files: every non-video feature, in order.
    pub fn data_schema(&self) -> Result<Schema> {
        let mut fields = Vec::new();
        for (k, f) in self.iter() {
            if f.is_video() {
                continue;
            }
            let t = f.arrow_type().ok_or_else(|| {
                CurateError::format(
                    "meta/info.json",
                    format!("features.{k}"),
                    format!(
                        "dtype {} with shape {:?} has no Parquet column type here",
                        f.dtype, f.shape
                    ),
                )
            })?;
            fields.push(Field::new(k, t, true));
        }
        Ok(Schema::new(fields))
    }

    /// The `huggingface` footer JSON for `data/` files: `{"info": {"features": {...}}}`.
    pub fn hf_metadata_json(&self) -> String {
        let mut map = serde_json::Map::new();
        for (k, f) in self.iter() {
            if let Some(v) = f.hf_feature() {
                map.insert(k.to_string(), v);
            }
        }
        // serde_json's Map sorts keys; HF does not mind the order of this JSON object.
        json!({"info": {"features": Value::Object(map)}}).to_string()
    }

    /// Human-readable differences between `self` (the dataset's) and `other` (an episode's).
    /// Empty when they are equal. Column order is not a difference.
    pub fn differences(&self, other: &Features) -> Vec<String> {
        let mut out = Vec::new();
        for (k, f) in self.iter() {
            match other.get(k) {
                None => out.push(format!("`{k}` missing from the episode")),
                Some(g) => {
                    if f.dtype != g.dtype {
                        out.push(format!(
                            "`{k}` dtype {} (dataset) vs {} (episode)",
                            f.dtype, g.dtype
                        ));
                    }
                    if f.shape != g.shape {
                        out.push(format!(
                            "`{k}` shape {:?} (dataset) vs {:?} (episode)",
                            f.shape, g.shape
                        ));
                    }
                    if f.names != g.names {
                        out.push(format!(
                            "`{k}` names {} (dataset) vs {} (episode)",
                            f.names, g.names
                        ));
                    }
                }
            }
        }
        for (k, _) in other.iter() {
            if !self.contains(k) {
                out.push(format!("`{k}` not in the dataset"));
            }
        }
        out
    }
}

impl Serialize for Features {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, f) in &self.0 {
            m.serialize_entry(k, f)?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for Features {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Features;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a map of feature name to {dtype, shape, names}")
            }
            fn visit_map<A: MapAccess<'de>>(
                self,
                mut a: A,
            ) -> std::result::Result<Features, A::Error> {
                let mut v = Vec::new();
                while let Some((k, f)) = a.next_entry::<String, Feature>()? {
                    v.push((k, f));
                }
                Ok(Features(v))
            }
        }
        d.deserialize_map(V)
    }
}
