//! The collab.v1 wire schema: prost mirrors of `ingest/proto/collab/v1/recording.proto` and
//! of `foxglove.CompressedImage`, the FileDescriptorSets the writer puts into schema records,
//! and the check of a channel's schema data against what the reader decodes.
//!
//! There is no protoc here: the structs and descriptors are written by hand from one table
//! ([`MESSAGES`]), so the descriptor we write and the one we check against cannot drift apart.

use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{
    DescriptorProto, EnumDescriptorProto, EnumValueDescriptorProto, FieldDescriptorProto,
    FileDescriptorProto, FileDescriptorSet, OneofDescriptorProto,
};
use std::sync::OnceLock;

/// MCAP header profile of a collab.v1 recording.
pub const PROFILE: &str = "collab.v1";
/// `schema_version` in the `collab` metadata record.
pub const SCHEMA_VERSION: &str = "collab.v1";
/// Name of the recording's metadata record.
pub const METADATA_NAME: &str = "collab";

pub const TOPIC_EPISODE: &str = "/collab/episode";
pub const TOPIC_STEP: &str = "/collab/step";
/// Camera channels are `/camera/<name>`.
pub const CAMERA_TOPIC_PREFIX: &str = "/camera/";

pub const SCHEMA_EPISODE_EVENT: &str = "collab.v1.EpisodeEvent";
pub const SCHEMA_STEP: &str = "collab.v1.Step";
pub const SCHEMA_COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
/// Schema and message encoding of every collab.v1 channel.
pub const ENCODING: &str = "protobuf";

pub fn camera_topic(name: &str) -> String {
    format!("{CAMERA_TOPIC_PREFIX}{name}")
}

// ---------------------------------------------------------------------------------------------
// prost messages

/// Who produced a step's action (wire enum; see [`crate::Actor`] for the model's).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum Actor {
    Unspecified = 0,
    Policy = 1,
    Expert = 2,
}

/// One control step, on channel `/collab/step`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Step {
    #[prost(string, tag = "1")]
    pub episode_uid: String,
    #[prost(uint32, tag = "2")]
    pub step_index: u32,
    #[prost(double, tag = "3")]
    pub timestamp_s: f64,
    #[prost(float, repeated, tag = "4")]
    pub observation_state: Vec<f32>,
    #[prost(float, repeated, tag = "5")]
    pub action: Vec<f32>,
    #[prost(enumeration = "Actor", tag = "6")]
    pub actor: i32,
    #[prost(string, tag = "7")]
    pub expert_kind: String,
    #[prost(float, tag = "8")]
    pub expert_latency_s: f32,
    #[prost(float, tag = "9")]
    pub reward: f32,
    #[prost(bool, tag = "10")]
    pub success: bool,
}

#[derive(Clone, PartialEq, prost::Message)]
pub struct CameraSpec {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(uint32, tag = "2")]
    pub width: u32,
    #[prost(uint32, tag = "3")]
    pub height: u32,
    #[prost(string, tag = "4")]
    pub format: String,
}

#[derive(Clone, PartialEq, prost::Message)]
pub struct EpisodeStart {
    #[prost(string, tag = "1")]
    pub task: String,
    #[prost(string, tag = "2")]
    pub instruction: String,
    #[prost(double, tag = "3")]
    pub fps: f64,
    #[prost(string, tag = "4")]
    pub robot_type: String,
    #[prost(string, tag = "5")]
    pub source: String,
    #[prost(string, tag = "6")]
    pub policy: String,
    #[prost(string, tag = "7")]
    pub expert_kind: String,
    #[prost(string, tag = "8")]
    pub operator_id: String,
    #[prost(string, tag = "9")]
    pub schedule: String,
    #[prost(uint32, tag = "10")]
    pub state_dim: u32,
    #[prost(uint32, tag = "11")]
    pub action_dim: u32,
    #[prost(message, repeated, tag = "12")]
    pub cameras: Vec<CameraSpec>,
    #[prost(string, repeated, tag = "13")]
    pub state_names: Vec<String>,
    #[prost(string, tag = "14")]
    pub extra_json: String,
}

#[derive(Clone, PartialEq, prost::Message)]
pub struct EpisodeEnd {
    #[prost(bool, tag = "1")]
    pub success: bool,
    #[prost(uint32, tag = "2")]
    pub steps: u32,
    #[prost(uint32, tag = "3")]
    pub expert_steps: u32,
    #[prost(string, tag = "4")]
    pub reason: String,
}

/// Episode boundaries, on channel `/collab/episode`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct EpisodeEvent {
    #[prost(string, tag = "1")]
    pub episode_uid: String,
    #[prost(oneof = "episode_event::Event", tags = "2, 3")]
    pub event: Option<episode_event::Event>,
}

pub mod episode_event {
    // As prost-build would generate it: the start is much larger than the end, and rare.
    #[allow(clippy::large_enum_variant)]
    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum Event {
        #[prost(message, tag = "2")]
        Start(super::EpisodeStart),
        #[prost(message, tag = "3")]
        End(super::EpisodeEnd),
    }
}

/// `foxglove.CompressedImage`, as in Foxglove's `foxglove/CompressedImage.proto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct CompressedImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<prost_types::Timestamp>,
    #[prost(string, tag = "4")]
    pub frame_id: String,
    #[prost(bytes = "vec", tag = "2")]
    pub data: Vec<u8>,
    #[prost(string, tag = "3")]
    pub format: String,
}

// ---------------------------------------------------------------------------------------------
// descriptor table

/// One field as the descriptor must have it.
#[derive(Debug, Clone, Copy)]
pub struct FieldSpec {
    pub name: &'static str,
    pub number: i32,
    pub ty: Type,
    pub repeated: bool,
    /// Full name (no leading dot) of the message or enum type, for message and enum fields.
    pub type_name: Option<&'static str>,
    /// Index into the message's oneofs, where the field is part of one.
    pub oneof: Option<i32>,
}

/// One message as the descriptor must have it.
#[derive(Debug, Clone, Copy)]
pub struct MessageSpec {
    pub package: &'static str,
    pub name: &'static str,
    pub fields: &'static [FieldSpec],
    pub oneofs: &'static [&'static str],
}

impl MessageSpec {
    pub fn full_name(&self) -> String {
        format!("{}.{}", self.package, self.name)
    }
}

const fn f(name: &'static str, number: i32, ty: Type) -> FieldSpec {
    FieldSpec {
        name,
        number,
        ty,
        repeated: false,
        type_name: None,
        oneof: None,
    }
}

const fn rep(name: &'static str, number: i32, ty: Type) -> FieldSpec {
    FieldSpec {
        name,
        number,
        ty,
        repeated: true,
        type_name: None,
        oneof: None,
    }
}

const fn msg(name: &'static str, number: i32, type_name: &'static str) -> FieldSpec {
    FieldSpec {
        name,
        number,
        ty: Type::Message,
        repeated: false,
        type_name: Some(type_name),
        oneof: None,
    }
}

const COLLAB: &str = "collab.v1";

pub const STEP: MessageSpec = MessageSpec {
    package: COLLAB,
    name: "Step",
    fields: &[
        f("episode_uid", 1, Type::String),
        f("step_index", 2, Type::Uint32),
        f("timestamp_s", 3, Type::Double),
        rep("observation_state", 4, Type::Float),
        rep("action", 5, Type::Float),
        FieldSpec {
            name: "actor",
            number: 6,
            ty: Type::Enum,
            repeated: false,
            type_name: Some("collab.v1.Actor"),
            oneof: None,
        },
        f("expert_kind", 7, Type::String),
        f("expert_latency_s", 8, Type::Float),
        f("reward", 9, Type::Float),
        f("success", 10, Type::Bool),
    ],
    oneofs: &[],
};

pub const CAMERA_SPEC: MessageSpec = MessageSpec {
    package: COLLAB,
    name: "CameraSpec",
    fields: &[
        f("name", 1, Type::String),
        f("width", 2, Type::Uint32),
        f("height", 3, Type::Uint32),
        f("format", 4, Type::String),
    ],
    oneofs: &[],
};

pub const EPISODE_START: MessageSpec = MessageSpec {
    package: COLLAB,
    name: "EpisodeStart",
    fields: &[
        f("task", 1, Type::String),
        f("instruction", 2, Type::String),
        f("fps", 3, Type::Double),
        f("robot_type", 4, Type::String),
        f("source", 5, Type::String),
        f("policy", 6, Type::String),
        f("expert_kind", 7, Type::String),
        f("operator_id", 8, Type::String),
        f("schedule", 9, Type::String),
        f("state_dim", 10, Type::Uint32),
        f("action_dim", 11, Type::Uint32),
        FieldSpec {
            name: "cameras",
            number: 12,
            ty: Type::Message,
            repeated: true,
            type_name: Some("collab.v1.CameraSpec"),
            oneof: None,
        },
        rep("state_names", 13, Type::String),
        f("extra_json", 14, Type::String),
    ],
    oneofs: &[],
};

pub const EPISODE_END: MessageSpec = MessageSpec {
    package: COLLAB,
    name: "EpisodeEnd",
    fields: &[
        f("success", 1, Type::Bool),
        f("steps", 2, Type::Uint32),
        f("expert_steps", 3, Type::Uint32),
        f("reason", 4, Type::String),
    ],
    oneofs: &[],
};

pub const EPISODE_EVENT: MessageSpec = MessageSpec {
    package: COLLAB,
    name: "EpisodeEvent",
    fields: &[
        f("episode_uid", 1, Type::String),
        FieldSpec {
            oneof: Some(0),
            ..msg("start", 2, "collab.v1.EpisodeStart")
        },
        FieldSpec {
            oneof: Some(0),
            ..msg("end", 3, "collab.v1.EpisodeEnd")
        },
    ],
    oneofs: &["event"],
};

pub const COMPRESSED_IMAGE: MessageSpec = MessageSpec {
    package: "foxglove",
    name: "CompressedImage",
    fields: &[
        msg("timestamp", 1, "google.protobuf.Timestamp"),
        f("frame_id", 4, Type::String),
        f("data", 2, Type::Bytes),
        f("format", 3, Type::String),
    ],
    oneofs: &[],
};

pub const TIMESTAMP: MessageSpec = MessageSpec {
    package: "google.protobuf",
    name: "Timestamp",
    fields: &[f("seconds", 1, Type::Int64), f("nanos", 2, Type::Int32)],
    oneofs: &[],
};

/// Every message of the table.
pub const MESSAGES: &[MessageSpec] = &[
    STEP,
    CAMERA_SPEC,
    EPISODE_START,
    EPISODE_END,
    EPISODE_EVENT,
    COMPRESSED_IMAGE,
    TIMESTAMP,
];

/// `collab.v1.Actor` values the reader relies on.
pub const ACTOR_VALUES: &[(&str, i32)] = &[
    ("ACTOR_UNSPECIFIED", 0),
    ("ACTOR_POLICY", 1),
    ("ACTOR_EXPERT", 2),
];

/// Message types whose definition must not be checked (well-known types a descriptor set
/// may leave out).
const EXTERNAL: &[&str] = &["google.protobuf.Timestamp"];

/// The three channel schemas of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RecordingSchema {
    EpisodeEvent,
    Step,
    CompressedImage,
}

impl RecordingSchema {
    pub fn name(self) -> &'static str {
        match self {
            RecordingSchema::EpisodeEvent => SCHEMA_EPISODE_EVENT,
            RecordingSchema::Step => SCHEMA_STEP,
            RecordingSchema::CompressedImage => SCHEMA_COMPRESSED_IMAGE,
        }
    }

    fn root(self) -> &'static MessageSpec {
        match self {
            RecordingSchema::EpisodeEvent => &EPISODE_EVENT,
            RecordingSchema::Step => &STEP,
            RecordingSchema::CompressedImage => &COMPRESSED_IMAGE,
        }
    }

    /// Serialized `google.protobuf.FileDescriptorSet` for this schema's channel: the message's
    /// file and its dependencies, dependencies first (as mcap-protobuf-support builds them).
    pub fn file_descriptor_set(self) -> &'static [u8] {
        static SETS: OnceLock<[Vec<u8>; 3]> = OnceLock::new();
        let sets = SETS.get_or_init(|| {
            use prost::Message;
            let collab = FileDescriptorSet {
                file: vec![collab_file()],
            }
            .encode_to_vec();
            let image = FileDescriptorSet {
                file: vec![timestamp_file(), compressed_image_file()],
            }
            .encode_to_vec();
            [collab.clone(), collab, image]
        });
        match self {
            RecordingSchema::EpisodeEvent => &sets[0],
            RecordingSchema::Step => &sets[1],
            RecordingSchema::CompressedImage => &sets[2],
        }
    }
}

/// What a topic carries in a collab.v1 recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TopicKind {
    Episode,
    Step,
    /// `/camera/<name>`, with the name.
    Camera(String),
}

impl TopicKind {
    /// `None` for topics the reader ignores.
    pub fn of(topic: &str) -> Option<TopicKind> {
        match topic {
            TOPIC_EPISODE => Some(TopicKind::Episode),
            TOPIC_STEP => Some(TopicKind::Step),
            t => t
                .strip_prefix(CAMERA_TOPIC_PREFIX)
                .map(|name| TopicKind::Camera(name.to_string())),
        }
    }

    pub fn schema(&self) -> RecordingSchema {
        match self {
            TopicKind::Episode => RecordingSchema::EpisodeEvent,
            TopicKind::Step => RecordingSchema::Step,
            TopicKind::Camera(_) => RecordingSchema::CompressedImage,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// descriptor building

fn field_proto(spec: &FieldSpec) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(spec.name.to_string()),
        number: Some(spec.number),
        label: Some(if spec.repeated {
            Label::Repeated
        } else {
            Label::Optional
        } as i32),
        r#type: Some(spec.ty as i32),
        type_name: spec.type_name.map(|t| format!(".{t}")),
        oneof_index: spec.oneof,
        json_name: Some(json_name(spec.name)),
        ..Default::default()
    }
}

fn json_name(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

fn message_proto(spec: &MessageSpec) -> DescriptorProto {
    DescriptorProto {
        name: Some(spec.name.to_string()),
        field: spec.fields.iter().map(field_proto).collect(),
        oneof_decl: spec
            .oneofs
            .iter()
            .map(|n| OneofDescriptorProto {
                name: Some(n.to_string()),
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    }
}

fn collab_file() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some("collab/v1/recording.proto".into()),
        package: Some(COLLAB.into()),
        enum_type: vec![EnumDescriptorProto {
            name: Some("Actor".into()),
            value: ACTOR_VALUES
                .iter()
                .map(|(n, v)| EnumValueDescriptorProto {
                    name: Some(n.to_string()),
                    number: Some(*v),
                    ..Default::default()
                })
                .collect(),
            ..Default::default()
        }],
        message_type: [STEP, CAMERA_SPEC, EPISODE_START, EPISODE_END, EPISODE_EVENT]
            .iter()
            .map(message_proto)
            .collect(),
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

fn timestamp_file() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![message_proto(&TIMESTAMP)],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

fn compressed_image_file() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some("foxglove/CompressedImage.proto".into()),
        package: Some("foxglove".into()),
        dependency: vec!["google/protobuf/timestamp.proto".into()],
        message_type: vec![message_proto(&COMPRESSED_IMAGE)],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

// ---------------------------------------------------------------------------------------------
// descriptor checking

/// Checks a channel's schema data (a serialized FileDescriptorSet) for `schema`: the set must
/// define the message by its full name, and every field the reader decodes, in that message and
/// in the collab.v1 messages and enum it refers to, must have the same number, type, label and
/// (for message and enum fields) type. Extra fields, files and messages are fine; well-known
/// dependencies (google.protobuf.Timestamp) may be left out. Returns the reason on mismatch.
pub fn check_descriptor_set(schema: RecordingSchema, data: &[u8]) -> Result<(), String> {
    use prost::Message;
    let set = FileDescriptorSet::decode(data)
        .map_err(|e| format!("schema data is not a FileDescriptorSet: {e}"))?;
    let index = Index::new(&set);
    let mut checked: Vec<&str> = Vec::new();
    check_message(&index, schema.root(), &mut checked)
}

struct Index<'a> {
    messages: Vec<(String, &'a DescriptorProto)>,
    enums: Vec<(String, &'a EnumDescriptorProto)>,
}

impl<'a> Index<'a> {
    fn new(set: &'a FileDescriptorSet) -> Self {
        let mut index = Index {
            messages: Vec::new(),
            enums: Vec::new(),
        };
        for file in &set.file {
            let prefix = file.package.clone().unwrap_or_default();
            for e in &file.enum_type {
                index.enums.push((join(&prefix, e.name()), e));
            }
            for m in &file.message_type {
                index.add_message(&prefix, m);
            }
        }
        index
    }

    fn add_message(&mut self, prefix: &str, m: &'a DescriptorProto) {
        let full = join(prefix, m.name());
        for e in &m.enum_type {
            self.enums.push((join(&full, e.name()), e));
        }
        for n in &m.nested_type {
            self.add_message(&full, n);
        }
        self.messages.push((full, m));
    }

    fn message(&self, full: &str) -> Option<&'a DescriptorProto> {
        self.messages
            .iter()
            .find(|(n, _)| n == full)
            .map(|(_, m)| *m)
    }

    fn enumeration(&self, full: &str) -> Option<&'a EnumDescriptorProto> {
        self.enums.iter().find(|(n, _)| n == full).map(|(_, e)| *e)
    }
}

fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

/// Whether a descriptor's `type_name` (normally fully qualified, `.pkg.Name`) names `expected`.
fn type_name_matches(got: &str, expected: &str) -> bool {
    match got.strip_prefix('.') {
        Some(full) => full == expected,
        // A relative name (unresolved descriptor): accept a trailing match.
        None => expected == got || expected.ends_with(&format!(".{got}")),
    }
}

fn check_message<'s>(
    index: &Index<'_>,
    spec: &'s MessageSpec,
    checked: &mut Vec<&'s str>,
) -> Result<(), String> {
    if checked.contains(&spec.name) {
        return Ok(());
    }
    checked.push(spec.name);
    let full = spec.full_name();
    let Some(desc) = index.message(&full) else {
        return Err(format!("the FileDescriptorSet has no message {full}"));
    };
    for want in spec.fields {
        let Some(got) = desc.field.iter().find(|f| f.name() == want.name) else {
            return Err(format!("{full} has no field {}", want.name));
        };
        if got.number() != want.number {
            return Err(format!(
                "{full}.{} has number {}, expected {}",
                want.name,
                got.number(),
                want.number
            ));
        }
        if got.r#type() != want.ty {
            return Err(format!(
                "{full}.{} has type {}, expected {}",
                want.name,
                got.r#type().as_str_name(),
                want.ty.as_str_name()
            ));
        }
        let repeated = got.label() == Label::Repeated;
        if repeated != want.repeated {
            return Err(format!(
                "{full}.{} is {}, expected {}",
                want.name,
                if repeated { "repeated" } else { "singular" },
                if want.repeated {
                    "repeated"
                } else {
                    "singular"
                }
            ));
        }
        if let Some(type_name) = want.type_name {
            if !type_name_matches(got.type_name(), type_name) {
                return Err(format!(
                    "{full}.{} has type {}, expected .{type_name}",
                    want.name,
                    got.type_name()
                ));
            }
            if EXTERNAL.contains(&type_name) {
                continue;
            }
            if want.ty == Type::Enum {
                check_actor_enum(index, type_name)?;
            } else {
                let nested = MESSAGES
                    .iter()
                    .find(|m| m.full_name() == type_name)
                    .expect("every referenced collab message is in MESSAGES");
                check_message(index, nested, checked)?;
            }
        }
    }
    Ok(())
}

fn check_actor_enum(index: &Index<'_>, full: &str) -> Result<(), String> {
    let Some(desc) = index.enumeration(full) else {
        return Err(format!("the FileDescriptorSet has no enum {full}"));
    };
    for (name, number) in ACTOR_VALUES {
        match desc.value.iter().find(|v| v.number() == *number) {
            Some(v) if v.name() == *name => {}
            Some(v) => {
                return Err(format!(
                    "{full} value {number} is {}, expected {name}",
                    v.name()
                ))
            }
            None => return Err(format!("{full} has no value {name} = {number}")),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn own_descriptor_sets_pass_the_check() {
        for s in [
            RecordingSchema::EpisodeEvent,
            RecordingSchema::Step,
            RecordingSchema::CompressedImage,
        ] {
            check_descriptor_set(s, s.file_descriptor_set()).unwrap();
        }
    }

    #[test]
    fn wrong_schema_is_caught() {
        let err = check_descriptor_set(
            RecordingSchema::Step,
            RecordingSchema::CompressedImage.file_descriptor_set(),
        )
        .unwrap_err();
        assert!(err.contains("no message collab.v1.Step"), "{err}");
        let err = check_descriptor_set(RecordingSchema::Step, b"\xff\xff").unwrap_err();
        assert!(err.contains("not a FileDescriptorSet"), "{err}");
    }

    fn edited(edit: impl FnOnce(&mut FileDescriptorProto)) -> Vec<u8> {
        let mut file = collab_file();
        edit(&mut file);
        FileDescriptorSet { file: vec![file] }.encode_to_vec()
    }

    fn step_field<'a>(
        file: &'a mut FileDescriptorProto,
        name: &str,
    ) -> &'a mut FieldDescriptorProto {
        file.message_type
            .iter_mut()
            .find(|m| m.name() == "Step")
            .unwrap()
            .field
            .iter_mut()
            .find(|f| f.name() == name)
            .unwrap()
    }

    #[test]
    fn field_number_type_label_changes_are_caught() {
        let data = edited(|f| step_field(f, "reward").number = Some(99));
        let err = check_descriptor_set(RecordingSchema::Step, &data).unwrap_err();
        assert!(err.contains("reward has number 99"), "{err}");

        let data = edited(|f| step_field(f, "reward").r#type = Some(Type::Double as i32));
        let err = check_descriptor_set(RecordingSchema::Step, &data).unwrap_err();
        assert!(err.contains("reward has type TYPE_DOUBLE"), "{err}");

        let data = edited(|f| step_field(f, "action").label = Some(Label::Optional as i32));
        let err = check_descriptor_set(RecordingSchema::Step, &data).unwrap_err();
        assert!(err.contains("action is singular"), "{err}");

        let data = edited(|f| {
            let m = f
                .message_type
                .iter_mut()
                .find(|m| m.name() == "Step")
                .unwrap();
            m.field.retain(|x| x.name() != "success");
        });
        let err = check_descriptor_set(RecordingSchema::Step, &data).unwrap_err();
        assert!(err.contains("no field success"), "{err}");
    }

    #[test]
    fn nested_messages_and_enum_are_checked() {
        let data = edited(|f| {
            let m = f
                .message_type
                .iter_mut()
                .find(|m| m.name() == "CameraSpec")
                .unwrap();
            m.field
                .iter_mut()
                .find(|x| x.name() == "width")
                .unwrap()
                .number = Some(7);
        });
        let err = check_descriptor_set(RecordingSchema::EpisodeEvent, &data).unwrap_err();
        assert!(err.contains("CameraSpec.width has number 7"), "{err}");

        let data = edited(|f| f.enum_type[0].value[2].number = Some(3));
        let err = check_descriptor_set(RecordingSchema::Step, &data).unwrap_err();
        assert!(err.contains("ACTOR_EXPERT"), "{err}");
    }

    #[test]
    fn extra_fields_and_missing_timestamp_file_are_accepted() {
        let data = edited(|f| {
            let m = f
                .message_type
                .iter_mut()
                .find(|m| m.name() == "Step")
                .unwrap();
            m.field.push(FieldDescriptorProto {
                name: Some("future".into()),
                number: Some(42),
                label: Some(Label::Optional as i32),
                r#type: Some(Type::String as i32),
                ..Default::default()
            });
        });
        check_descriptor_set(RecordingSchema::Step, &data).unwrap();
        let image_only = FileDescriptorSet {
            file: vec![compressed_image_file()],
        }
        .encode_to_vec();
        check_descriptor_set(RecordingSchema::CompressedImage, &image_only).unwrap();
    }

    #[test]
    fn json_names() {
        assert_eq!(json_name("observation_state"), "observationState");
        assert_eq!(json_name("fps"), "fps");
    }
}
