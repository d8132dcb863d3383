"""The collab.v1 protobuf messages, built at import time (no protoc needed).

`FILE_PROTO` mirrors `ingest/proto/collab/v1/recording.proto` field by field (the test
`python/tests/test_schema.py` parses the .proto file and compares). Change both together.

Message classes come from a private `DescriptorPool` (so a protoc-generated module for the
same file, loaded elsewhere, cannot clash with this one):

    from collab.record.schema import Step, EpisodeEvent, ACTOR_POLICY
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf.message_factory import GetMessageClass

PACKAGE = "collab.v1"
FILE_NAME = "collab/v1/recording.proto"
SCHEMA_VERSION = "collab.v1"

_F = descriptor_pb2.FieldDescriptorProto
_STRING, _UINT32, _DOUBLE, _FLOAT, _BOOL = (
    _F.TYPE_STRING,
    _F.TYPE_UINT32,
    _F.TYPE_DOUBLE,
    _F.TYPE_FLOAT,
    _F.TYPE_BOOL,
)
_ENUM, _MESSAGE = _F.TYPE_ENUM, _F.TYPE_MESSAGE
_OPT, _REP = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED

# (message, [(field name, number, type, label, type_name or "", oneof index or None)])
_MESSAGES: list[tuple[str, list[tuple[str, int, int, int, str, int | None]]]] = [
    (
        "Step",
        [
            ("episode_uid", 1, _STRING, _OPT, "", None),
            ("step_index", 2, _UINT32, _OPT, "", None),
            ("timestamp_s", 3, _DOUBLE, _OPT, "", None),
            ("observation_state", 4, _FLOAT, _REP, "", None),
            ("action", 5, _FLOAT, _REP, "", None),
            ("actor", 6, _ENUM, _OPT, ".collab.v1.Actor", None),
            ("expert_kind", 7, _STRING, _OPT, "", None),
            ("expert_latency_s", 8, _FLOAT, _OPT, "", None),
            ("reward", 9, _FLOAT, _OPT, "", None),
            ("success", 10, _BOOL, _OPT, "", None),
        ],
    ),
    (
        "CameraSpec",
        [
            ("name", 1, _STRING, _OPT, "", None),
            ("width", 2, _UINT32, _OPT, "", None),
            ("height", 3, _UINT32, _OPT, "", None),
            ("format", 4, _STRING, _OPT, "", None),
        ],
    ),
    (
        "EpisodeStart",
        [
            ("task", 1, _STRING, _OPT, "", None),
            ("instruction", 2, _STRING, _OPT, "", None),
            ("fps", 3, _DOUBLE, _OPT, "", None),
            ("robot_type", 4, _STRING, _OPT, "", None),
            ("source", 5, _STRING, _OPT, "", None),
            ("policy", 6, _STRING, _OPT, "", None),
            ("expert_kind", 7, _STRING, _OPT, "", None),
            ("operator_id", 8, _STRING, _OPT, "", None),
            ("schedule", 9, _STRING, _OPT, "", None),
            ("state_dim", 10, _UINT32, _OPT, "", None),
            ("action_dim", 11, _UINT32, _OPT, "", None),
            ("cameras", 12, _MESSAGE, _REP, ".collab.v1.CameraSpec", None),
            ("state_names", 13, _STRING, _REP, "", None),
            ("extra_json", 14, _STRING, _OPT, "", None),
        ],
    ),
    (
        "EpisodeEnd",
        [
            ("success", 1, _BOOL, _OPT, "", None),
            ("steps", 2, _UINT32, _OPT, "", None),
            ("expert_steps", 3, _UINT32, _OPT, "", None),
            ("reason", 4, _STRING, _OPT, "", None),
        ],
    ),
    (
        "EpisodeEvent",
        [
            ("episode_uid", 1, _STRING, _OPT, "", None),
            ("start", 2, _MESSAGE, _OPT, ".collab.v1.EpisodeStart", 0),
            ("end", 3, _MESSAGE, _OPT, ".collab.v1.EpisodeEnd", 0),
        ],
    ),
]
_ONEOFS = {"EpisodeEvent": ["event"]}
_ENUMS = {"Actor": [("ACTOR_UNSPECIFIED", 0), ("ACTOR_POLICY", 1), ("ACTOR_EXPERT", 2)]}


def _json_name(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(p[:1].upper() + p[1:] for p in rest)


def build_file_proto() -> descriptor_pb2.FileDescriptorProto:
    """A fresh `FileDescriptorProto` equal to what protoc makes of recording.proto."""
    fp = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto3")
    for enum_name, values in _ENUMS.items():
        e = fp.enum_type.add(name=enum_name)
        for vname, number in values:
            e.value.add(name=vname, number=number)
    for msg_name, fields in _MESSAGES:
        m = fp.message_type.add(name=msg_name)
        for oneof in _ONEOFS.get(msg_name, []):
            m.oneof_decl.add(name=oneof)
        for fname, number, ftype, label, type_name, oneof_index in fields:
            f = m.field.add(
                name=fname, number=number, type=ftype, label=label, json_name=_json_name(fname)
            )
            if type_name:
                f.type_name = type_name
            if oneof_index is not None:
                f.oneof_index = oneof_index
    return fp


FILE_PROTO = build_file_proto()
POOL = descriptor_pool.DescriptorPool()
FILE_DESCRIPTOR = POOL.Add(FILE_PROTO)

Step = GetMessageClass(POOL.FindMessageTypeByName("collab.v1.Step"))
CameraSpecMsg = GetMessageClass(POOL.FindMessageTypeByName("collab.v1.CameraSpec"))
EpisodeStart = GetMessageClass(POOL.FindMessageTypeByName("collab.v1.EpisodeStart"))
EpisodeEnd = GetMessageClass(POOL.FindMessageTypeByName("collab.v1.EpisodeEnd"))
EpisodeEvent = GetMessageClass(POOL.FindMessageTypeByName("collab.v1.EpisodeEvent"))
ActorEnum = POOL.FindEnumTypeByName("collab.v1.Actor")

ACTOR_UNSPECIFIED = 0
ACTOR_POLICY = 1
ACTOR_EXPERT = 2
ACTOR_BY_NAME = {"policy": ACTOR_POLICY, "expert": ACTOR_EXPERT}
ACTOR_NAME = {ACTOR_POLICY: "policy", ACTOR_EXPERT: "expert", ACTOR_UNSPECIFIED: "unspecified"}

STEP_SCHEMA = "collab.v1.Step"
EPISODE_SCHEMA = "collab.v1.EpisodeEvent"
IMAGE_SCHEMA = "foxglove.CompressedImage"

STEP_TOPIC = "/collab/step"
EPISODE_TOPIC = "/collab/episode"
CAMERA_TOPIC_PREFIX = "/camera/"


def file_descriptor_set(message_class) -> bytes:
    """Serialized `FileDescriptorSet` of `message_class`'s file and all its dependencies,
    dependencies first (what Foxglove and mcap-protobuf-support expect as schema data)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


def compressed_image_class():
    """foxglove.CompressedImage (imported lazily: foxglove_schemas_protobuf is not tiny)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    return CompressedImage


__all__ = [
    "ACTOR_BY_NAME",
    "ACTOR_EXPERT",
    "ACTOR_NAME",
    "ACTOR_POLICY",
    "ACTOR_UNSPECIFIED",
    "CAMERA_TOPIC_PREFIX",
    "CameraSpecMsg",
    "EPISODE_SCHEMA",
    "EPISODE_TOPIC",
    "EpisodeEnd",
    "EpisodeEvent",
    "EpisodeStart",
    "FILE_PROTO",
    "IMAGE_SCHEMA",
    "SCHEMA_VERSION",
    "STEP_SCHEMA",
    "STEP_TOPIC",
    "Step",
    "build_file_proto",
    "compressed_image_class",
    "file_descriptor_set",
]
