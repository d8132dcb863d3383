//! Decoding a foreign channel's messages, and reaching fields in them by path.
//!
//! Three encodings (docs/mapping.md, "Encodings"):
//! - ROS 2: `cdr` messages with a `ros2msg` schema, parsed and decoded by Rerun's `re_ros_msg`
//!   (the `.msg` grammar, dependent `MSG:` sections, CDR on `re_cdr`, both byte orders);
//! - `protobuf` with a `FileDescriptorSet` schema, by `prost-reflect`;
//! - `json` (any schema or none), by `serde_json`.
//!
//! A path (`pose.position.x`, `data[2]`) is checked against the schema when the channel is
//! opened, so a mapping that names a field the topic's type lacks is refused before a single
//! message is decoded, naming the topic, its schema and the field.

use std::borrow::Cow;
use std::collections::HashMap;

use prost_reflect::{DescriptorPool, DynamicMessage, Kind, MessageDescriptor, ReflectMessage};
use re_ros_msg::deserialize::primitive_array::PrimitiveArray;
use re_ros_msg::deserialize::{decode_message, TypeResolver, Value as RosValue};
use re_ros_msg::message_spec::{
    message_package, ArraySize, BuiltInType, ComplexType, MessageSpecification, Type,
};
use re_ros_msg::MessageSchema;

/// One segment of a field path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Segment {
    Key(String),
    Index(usize),
}

/// A parsed field path, e.g. `pose.position.x` or `data[2]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct FieldPath {
    pub text: String,
    pub segments: Vec<Segment>,
}

impl FieldPath {
    pub fn parse(text: &str) -> Result<FieldPath, String> {
        let mut segments = Vec::new();
        for part in text.split('.') {
            let (name, mut rest) = match part.find('[') {
                Some(i) => (&part[..i], &part[i..]),
                None => (part, ""),
            };
            if name.is_empty() && (segments.is_empty() || rest.is_empty()) {
                return Err(format!("field path {text:?} has an empty name"));
            }
            if !name.is_empty() {
                segments.push(Segment::Key(name.into()));
            }
            while !rest.is_empty() {
                let close = rest
                    .find(']')
                    .ok_or_else(|| format!("field path {text:?}: `[` without `]`"))?;
                let n: usize = rest[1..close].parse().map_err(|_| {
                    format!("field path {text:?}: {:?} is not an index", &rest[1..close])
                })?;
                segments.push(Segment::Index(n));
                rest = &rest[close + 1..];
                if !rest.is_empty() && !rest.starts_with('[') {
                    return Err(format!("field path {text:?}: unexpected {rest:?}"));
                }
            }
        }
        Ok(FieldPath {
            text: text.into(),
            segments,
        })
    }
}

/// What a mapped field must hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Want {
    /// A number, a bool, or an array of them.
    Numbers,
    /// A string array (JointState's `name`).
    Strings,
    /// A string.
    Text,
    /// A byte array (image data).
    Bytes,
    /// A bool or a number.
    Flag,
}

impl Want {
    fn describe(self) -> &'static str {
        match self {
            Want::Numbers => "a number or a numeric array",
            Want::Strings => "a string array",
            Want::Text => "a string",
            Want::Bytes => "a byte array (uint8[])",
            Want::Flag => "a bool or a number",
        }
    }
}

/// A channel's decoder.
pub(crate) enum Codec {
    Ros2(Box<RosCodec>),
    Protobuf(MessageDescriptor),
    Json,
}

pub(crate) struct RosCodec {
    /// Every message type the schema defines, by `pkg/Type` (and `pkg/msg/Type`).
    specs: HashMap<String, MessageSpecification>,
    main: String,
}

/// A decoded message.
pub(crate) enum Decoded {
    Ros(RosValue),
    Protobuf(DynamicMessage),
    Json(serde_json::Value),
}

/// ROS 2's own message types that schemas may refer to without defining them.
const BUILTIN_INTERFACES: &str = "\
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: builtin_interfaces/Duration
int32 sec
uint32 nanosec
";

impl Codec {
    /// The decoder for a channel with this message encoding and schema (name, encoding, data).
    pub fn open(
        message_encoding: &str,
        schema: Option<(&str, &str, &[u8])>,
    ) -> Result<Codec, String> {
        match (message_encoding, schema) {
            ("cdr", Some((name, "ros2msg", data))) => {
                let text = std::str::from_utf8(data)
                    .map_err(|e| format!("schema {name}: not UTF-8: {e}"))?;
                let parsed = MessageSchema::parse(name, text)
                    .map_err(|e| format!("schema {name}: {e:#}"))?;
                let builtin = MessageSchema::parse("builtin_interfaces/None", BUILTIN_INTERFACES)
                    .expect("the builtin interfaces parse");
                let mut specs = HashMap::new();
                for spec in builtin.dependencies.into_iter().chain(parsed.dependencies) {
                    insert_spec(&mut specs, spec);
                }
                let main = parsed.spec.name.clone();
                insert_spec(&mut specs, parsed.spec);
                Ok(Codec::Ros2(Box::new(RosCodec { specs, main })))
            }
            ("cdr", Some((name, enc, _))) => Err(format!(
                "schema {name} is encoded as {enc:?}; cdr messages need a \"ros2msg\" schema (IDL is not supported)"
            )),
            ("protobuf", Some((name, "protobuf", data))) => {
                let pool = DescriptorPool::decode(data)
                    .map_err(|e| format!("schema {name}: bad FileDescriptorSet: {e}"))?;
                let desc = pool
                    .get_message_by_name(name)
                    .ok_or_else(|| format!("schema {name}: the FileDescriptorSet does not define it"))?;
                Ok(Codec::Protobuf(desc))
            }
            ("json", _) => Ok(Codec::Json),
            (enc, _) => Err(format!(
                "message encoding {enc:?} with this schema is not supported (cdr + ros2msg, protobuf, json)"
            )),
        }
    }

    pub fn decode(&self, data: &[u8]) -> Result<Decoded, String> {
        match self {
            Codec::Ros2(c) => c.decode(data).map(Decoded::Ros),
            Codec::Protobuf(d) => DynamicMessage::decode(d.clone(), data)
                .map(Decoded::Protobuf)
                .map_err(|e| e.to_string()),
            Codec::Json => serde_json::from_slice(data)
                .map(Decoded::Json)
                .map_err(|e| e.to_string()),
        }
    }

    /// Checks that `path` exists in the schema and holds `want`; returns the field's type as
    /// the schema names it. JSON has no schema to check: messages are checked as decoded.
    pub fn check(&self, path: &FieldPath, want: Want) -> Result<String, String> {
        match self {
            Codec::Ros2(c) => c.check(path, want),
            Codec::Protobuf(d) => check_protobuf(d, path, want),
            Codec::Json => Ok("json".into()),
        }
    }
}

fn insert_spec(specs: &mut HashMap<String, MessageSpecification>, spec: MessageSpecification) {
    // `pkg/msg/Type` and `pkg/Type` both name it: fields refer to the short form.
    let short = match spec.name.split('/').collect::<Vec<_>>()[..] {
        [pkg, "msg", ty] => Some(format!("{pkg}/{ty}")),
        _ => None,
    };
    if let Some(s) = short {
        specs.insert(s, spec.clone());
    }
    specs.insert(spec.name.clone(), spec);
}

impl RosCodec {
    fn decode(&self, data: &[u8]) -> Result<RosValue, String> {
        if data.len() < 4 {
            return Err(format!("{} bytes: shorter than the CDR header", data.len()));
        }
        let resolver = self;
        let spec = &self.specs[&self.main];
        // The encapsulation header: 0x00 0x01 little endian, 0x00 0x00 big endian (plain CDR).
        let body = &data[4..];
        let out = match (data[0], data[1]) {
            (0, 1) => decode_message(
                &mut re_cdr::CdrReader::<re_cdr::LittleEndian>::new(body),
                spec,
                resolver,
            ),
            (0, 0) => decode_message(
                &mut re_cdr::CdrReader::<re_cdr::BigEndian>::new(body),
                spec,
                resolver,
            ),
            (a, b) => {
                return Err(format!(
                    "CDR encapsulation {a:#04x} {b:#04x} is not plain CDR (PL_CDR and XCDR2 are not supported)"
                ))
            }
        };
        out.map_err(|e| e.to_string())
    }

    fn lookup<'a>(
        &'a self,
        scope: &MessageSpecification,
        ty: &ComplexType,
    ) -> Option<&'a MessageSpecification> {
        let name = match ty {
            ComplexType::Absolute { package, name } => format!("{package}/{name}"),
            ComplexType::Relative { name } => match message_package(&scope.name) {
                Some(p) => format!("{p}/{name}"),
                None => name.clone(),
            },
        };
        self.specs.get(&name)
    }

    fn check(&self, path: &FieldPath, want: Want) -> Result<String, String> {
        let mut scope = &self.specs[&self.main];
        let mut ty: Option<&Type> = None;
        for seg in &path.segments {
            match (seg, ty) {
                (Segment::Key(k), None) => {
                    ty = Some(field_of(scope, k)?);
                }
                (Segment::Key(k), Some(Type::Complex(c))) => {
                    scope = self
                        .lookup(scope, c)
                        .ok_or_else(|| format!("type {c:?} is not defined in the schema"))?;
                    ty = Some(field_of(scope, k)?);
                }
                (Segment::Index(_), Some(Type::Array { ty: elem, .. })) => {
                    ty = Some(elem);
                }
                (seg, Some(t)) => {
                    return Err(format!(
                        "{} cannot be followed by {}",
                        ros_type_name(t),
                        match seg {
                            Segment::Key(k) => format!(".{k}"),
                            Segment::Index(i) => format!("[{i}]"),
                        }
                    ))
                }
                (Segment::Index(_), None) => return Err("a path cannot start with [i]".into()),
            }
        }
        let t = ty.ok_or("empty path")?;
        let name = ros_type_name(t);
        let scalar_numeric =
            |b: &BuiltInType| !matches!(b, BuiltInType::String(_) | BuiltInType::WString(_));
        let ok = match (want, t) {
            (Want::Numbers, Type::BuiltIn(b)) => scalar_numeric(b),
            (Want::Numbers, Type::Array { ty, .. }) => {
                matches!(ty.as_ref(), Type::BuiltIn(b) if scalar_numeric(b))
            }
            (Want::Flag, Type::BuiltIn(b)) => scalar_numeric(b),
            (Want::Strings, Type::Array { ty, .. }) => {
                matches!(ty.as_ref(), Type::BuiltIn(BuiltInType::String(_)))
            }
            (Want::Text, Type::BuiltIn(BuiltInType::String(_))) => true,
            (Want::Bytes, Type::Array { ty, .. }) => matches!(
                ty.as_ref(),
                Type::BuiltIn(BuiltInType::UInt8 | BuiltInType::Byte | BuiltInType::Char)
            ),
            _ => false,
        };
        if !ok {
            return Err(format!("is {name}, expected {}", want.describe()));
        }
        Ok(name)
    }
}

/// The schema's own types, looked up without building a resolver per message.
impl TypeResolver for RosCodec {
    fn resolve(
        &self,
        scope: &MessageSpecification,
        ty: &ComplexType,
    ) -> Option<&MessageSpecification> {
        self.lookup(scope, ty)
    }
}

fn field_of<'a>(scope: &'a MessageSpecification, key: &str) -> Result<&'a Type, String> {
    scope
        .fields
        .iter()
        .find(|f| f.name == key)
        .map(|f| &f.ty)
        .ok_or_else(|| {
            format!(
                "{} has no field {key:?} (it has {})",
                scope.name,
                scope
                    .fields
                    .iter()
                    .map(|f| f.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
}

fn ros_type_name(t: &Type) -> String {
    match t {
        Type::BuiltIn(b) => match b {
            BuiltInType::Bool => "bool",
            BuiltInType::Byte => "byte",
            BuiltInType::Char => "char",
            BuiltInType::Float32 => "float32",
            BuiltInType::Float64 => "float64",
            BuiltInType::Int8 => "int8",
            BuiltInType::Int16 => "int16",
            BuiltInType::Int32 => "int32",
            BuiltInType::Int64 => "int64",
            BuiltInType::UInt8 => "uint8",
            BuiltInType::UInt16 => "uint16",
            BuiltInType::UInt32 => "uint32",
            BuiltInType::UInt64 => "uint64",
            BuiltInType::String(_) => "string",
            BuiltInType::WString(_) => "wstring",
        }
        .to_string(),
        Type::Complex(ComplexType::Absolute { package, name }) => format!("{package}/{name}"),
        Type::Complex(ComplexType::Relative { name }) => name.clone(),
        Type::Array { ty, size } => format!(
            "{}[{}]",
            ros_type_name(ty),
            match size {
                ArraySize::Fixed(n) => n.to_string(),
                ArraySize::Bounded(n) => format!("<={n}"),
                ArraySize::Unbounded => String::new(),
            }
        ),
    }
}

fn check_protobuf(
    desc: &MessageDescriptor,
    path: &FieldPath,
    want: Want,
) -> Result<String, String> {
    let mut msg = desc.clone();
    let mut field: Option<prost_reflect::FieldDescriptor> = None;
    let mut indexed = false;
    for seg in &path.segments {
        match seg {
            Segment::Key(k) => {
                if let Some(f) = &field {
                    match f.kind() {
                        Kind::Message(m) if !f.is_list() || indexed => msg = m,
                        _ => return Err(format!("{} has no field {k:?}", f.full_name())),
                    }
                }
                let f = msg
                    .get_field_by_name(k)
                    .ok_or_else(|| format!("{} has no field {k:?}", msg.full_name()))?;
                field = Some(f);
                indexed = false;
            }
            Segment::Index(_) => match &field {
                Some(f) if f.is_list() && !indexed => indexed = true,
                _ => return Err("only a repeated field can be indexed".into()),
            },
        }
    }
    let f = field.ok_or("empty path")?;
    let list = f.is_list() && !indexed;
    let kind = f.kind();
    let numeric = matches!(
        kind,
        Kind::Double
            | Kind::Float
            | Kind::Int32
            | Kind::Int64
            | Kind::Uint32
            | Kind::Uint64
            | Kind::Sint32
            | Kind::Sint64
            | Kind::Fixed32
            | Kind::Fixed64
            | Kind::Sfixed32
            | Kind::Sfixed64
            | Kind::Bool
            | Kind::Enum(_)
    );
    let name = format!("{kind:?}{}", if list { "[]" } else { "" });
    let ok = match want {
        Want::Numbers => numeric,
        Want::Flag => numeric && !list,
        Want::Strings => list && matches!(kind, Kind::String),
        Want::Text => !list && matches!(kind, Kind::String),
        Want::Bytes => !list && matches!(kind, Kind::Bytes),
    };
    if !ok {
        return Err(format!("is {name}, expected {}", want.describe()));
    }
    Ok(name)
}

/// A field's value, borrowed from a decoded message where it can be.
pub(crate) enum Node<'a> {
    Ros(&'a RosValue),
    Protobuf(Cow<'a, prost_reflect::Value>),
    Json(&'a serde_json::Value),
}

impl Decoded {
    /// The value at `path`, or why there is none.
    pub fn get(&self, path: &FieldPath) -> Result<Node<'_>, String> {
        match self {
            Decoded::Ros(v) => {
                let mut cur = v;
                for seg in &path.segments {
                    cur = match (seg, cur) {
                        (Segment::Key(k), RosValue::Message(m)) => {
                            m.get(k).ok_or_else(|| format!("no field {k:?}"))?
                        }
                        (Segment::Index(i), RosValue::Array(a) | RosValue::Sequence(a)) => a
                            .get(*i)
                            .ok_or_else(|| format!("index {i} past the end ({} elements)", a.len()))?,
                        // A primitive element is not a node of its own: `numbers` reads it.
                        (Segment::Index(i), RosValue::PrimitiveArray(_) | RosValue::PrimitiveSeq(_)) => {
                            return Err(format!("[{i}] picks a number out of a primitive array; only numbers can be read from there"))
                        }
                        (seg, _) => return Err(format!("cannot apply {seg:?} here")),
                    };
                }
                Ok(Node::Ros(cur))
            }
            Decoded::Protobuf(m) => {
                let mut cur: Cow<'_, prost_reflect::Value> =
                    Cow::Owned(prost_reflect::Value::Message(m.clone()));
                for seg in &path.segments {
                    let next = match (seg, cur.as_ref()) {
                        (Segment::Key(k), prost_reflect::Value::Message(m)) => {
                            let f = m
                                .descriptor()
                                .get_field_by_name(k)
                                .ok_or_else(|| format!("no field {k:?}"))?;
                            m.get_field(&f).into_owned()
                        }
                        (Segment::Index(i), prost_reflect::Value::List(l)) => {
                            l.get(*i).cloned().ok_or_else(|| {
                                format!("index {i} past the end ({} elements)", l.len())
                            })?
                        }
                        (seg, _) => return Err(format!("cannot apply {seg:?} here")),
                    };
                    cur = Cow::Owned(next);
                }
                Ok(Node::Protobuf(cur))
            }
            Decoded::Json(v) => {
                let mut cur = v;
                for seg in &path.segments {
                    cur = match seg {
                        Segment::Key(k) => cur.get(k).ok_or_else(|| format!("no field {k:?}"))?,
                        Segment::Index(i) => {
                            cur.get(*i).ok_or_else(|| format!("no element {i}"))?
                        }
                    };
                }
                Ok(Node::Json(cur))
            }
        }
    }

    /// The numbers at `path` (a number, a bool as 0/1, or a numeric array), appended to `out`.
    pub fn numbers(&self, path: &FieldPath, out: &mut Vec<f64>) -> Result<(), String> {
        // A primitive array's element is not a node of its own in re_ros_msg's tree.
        if let (Decoded::Ros(_), Some((Segment::Index(i), head))) =
            (self, path.segments.split_last())
        {
            if let Ok(Node::Ros(RosValue::PrimitiveArray(a) | RosValue::PrimitiveSeq(a))) = self
                .get(&FieldPath {
                    text: path.text.clone(),
                    segments: head.to_vec(),
                })
            {
                out.push(ros_element(a, *i)?);
                return Ok(());
            }
        }
        match self.get(path)? {
            Node::Ros(v) => ros_numbers(v, out),
            Node::Protobuf(v) => pb_numbers(&v, out),
            Node::Json(v) => json_numbers(v, out),
        }
    }

    /// Exactly one number at `path`.
    pub fn numbers_one(&self, path: &FieldPath) -> Result<f64, String> {
        let mut v = Vec::with_capacity(1);
        self.numbers(path, &mut v)?;
        match v[..] {
            [x] => Ok(x),
            _ => Err(format!("{} values, expected one", v.len())),
        }
    }

    pub fn strings(&self, path: &FieldPath) -> Result<Vec<String>, String> {
        match self.get(path)? {
            Node::Ros(RosValue::PrimitiveArray(PrimitiveArray::String(s)))
            | Node::Ros(RosValue::PrimitiveSeq(PrimitiveArray::String(s))) => Ok(s.clone()),
            Node::Protobuf(v) => match v.as_ref() {
                prost_reflect::Value::List(l) => all_strings(l.iter().map(|v| v.as_str())),
                _ => Err("not a string array".into()),
            },
            Node::Json(serde_json::Value::Array(a)) => all_strings(a.iter().map(|v| v.as_str())),
            _ => Err("not a string array".into()),
        }
    }

    pub fn text(&self, path: &FieldPath) -> Result<String, String> {
        match self.get(path)? {
            Node::Ros(RosValue::String(s)) => Ok(s.clone()),
            Node::Protobuf(v) => v.as_str().map(str::to_owned).ok_or("not a string".into()),
            Node::Json(serde_json::Value::String(s)) => Ok(s.clone()),
            _ => Err("not a string".into()),
        }
    }

    pub fn bytes(&self, path: &FieldPath) -> Result<Cow<'_, [u8]>, String> {
        match self.get(path)? {
            Node::Ros(RosValue::PrimitiveArray(PrimitiveArray::U8(b)))
            | Node::Ros(RosValue::PrimitiveSeq(PrimitiveArray::U8(b))) => Ok(Cow::Borrowed(b)),
            Node::Protobuf(v) => match v.as_ref() {
                prost_reflect::Value::Bytes(b) => Ok(Cow::Owned(b.to_vec())),
                _ => Err("not bytes".into()),
            },
            _ => Err("not a byte array".into()),
        }
    }
}

/// Every element a string, or which one is not.
fn all_strings<'a>(items: impl Iterator<Item = Option<&'a str>>) -> Result<Vec<String>, String> {
    items
        .enumerate()
        .map(|(i, v)| {
            v.map(str::to_owned)
                .ok_or(format!("element {i} is not a string"))
        })
        .collect()
}

fn ros_element(a: &PrimitiveArray, i: usize) -> Result<f64, String> {
    let past = |n: usize| format!("index {i} past the end ({n} elements)");
    macro_rules! at {
        ($v:expr) => {
            $v.get(i).map(|x| *x as f64).ok_or_else(|| past($v.len()))
        };
    }
    match a {
        PrimitiveArray::Bool(v) => v
            .get(i)
            .map(|b| f64::from(u8::from(*b)))
            .ok_or_else(|| past(v.len())),
        PrimitiveArray::I8(v) => at!(v),
        PrimitiveArray::U8(v) => at!(v),
        PrimitiveArray::I16(v) => at!(v),
        PrimitiveArray::U16(v) => at!(v),
        PrimitiveArray::I32(v) => at!(v),
        PrimitiveArray::U32(v) => at!(v),
        PrimitiveArray::I64(v) => at!(v),
        PrimitiveArray::U64(v) => at!(v),
        PrimitiveArray::F32(v) => at!(v),
        PrimitiveArray::F64(v) => at!(v),
        PrimitiveArray::String(_) => Err("a string array".into()),
    }
}

fn ros_numbers(v: &RosValue, out: &mut Vec<f64>) -> Result<(), String> {
    macro_rules! all {
        ($v:expr) => {{
            out.extend($v.iter().map(|x| *x as f64));
            Ok(())
        }};
    }
    match v {
        RosValue::Bool(b) => out.push(f64::from(u8::from(*b))),
        RosValue::I8(x) => out.push(f64::from(*x)),
        RosValue::U8(x) => out.push(f64::from(*x)),
        RosValue::I16(x) => out.push(f64::from(*x)),
        RosValue::U16(x) => out.push(f64::from(*x)),
        RosValue::I32(x) => out.push(f64::from(*x)),
        RosValue::U32(x) => out.push(f64::from(*x)),
        RosValue::I64(x) => out.push(*x as f64),
        RosValue::U64(x) => out.push(*x as f64),
        RosValue::F32(x) => out.push(f64::from(*x)),
        RosValue::F64(x) => out.push(*x),
        RosValue::PrimitiveArray(a) | RosValue::PrimitiveSeq(a) => {
            return match a {
                PrimitiveArray::Bool(v) => {
                    out.extend(v.iter().map(|b| f64::from(u8::from(*b))));
                    Ok(())
                }
                PrimitiveArray::I8(v) => all!(v),
                PrimitiveArray::U8(v) => all!(v),
                PrimitiveArray::I16(v) => all!(v),
                PrimitiveArray::U16(v) => all!(v),
                PrimitiveArray::I32(v) => all!(v),
                PrimitiveArray::U32(v) => all!(v),
                PrimitiveArray::I64(v) => all!(v),
                PrimitiveArray::U64(v) => all!(v),
                PrimitiveArray::F32(v) => all!(v),
                PrimitiveArray::F64(v) => all!(v),
                PrimitiveArray::String(_) => Err("a string array, not numbers".into()),
            }
        }
        other => return Err(format!("{other:?} is not a number")),
    }
    Ok(())
}

fn pb_numbers(v: &prost_reflect::Value, out: &mut Vec<f64>) -> Result<(), String> {
    use prost_reflect::Value as V;
    match v {
        V::Bool(b) => out.push(f64::from(u8::from(*b))),
        V::I32(x) | V::EnumNumber(x) => out.push(f64::from(*x)),
        V::I64(x) => out.push(*x as f64),
        V::U32(x) => out.push(f64::from(*x)),
        V::U64(x) => out.push(*x as f64),
        V::F32(x) => out.push(f64::from(*x)),
        V::F64(x) => out.push(*x),
        V::List(l) => {
            for x in l {
                pb_numbers(x, out)?;
            }
        }
        other => return Err(format!("{other:?} is not a number")),
    }
    Ok(())
}

fn json_numbers(v: &serde_json::Value, out: &mut Vec<f64>) -> Result<(), String> {
    use serde_json::Value as V;
    match v {
        V::Bool(b) => out.push(f64::from(u8::from(*b))),
        V::Number(n) => out.push(n.as_f64().ok_or("not a finite number")?),
        V::Array(a) => {
            for x in a {
                json_numbers(x, out)?;
            }
        }
        other => return Err(format!("{other} is not a number")),
    }
    Ok(())
}
