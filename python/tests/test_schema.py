"""collab/record/schema.py must mirror ingest/proto/collab/v1/recording.proto exactly."""

from __future__ import annotations

import re

from google.protobuf import descriptor_pb2

from collab.record import schema as S

F = descriptor_pb2.FieldDescriptorProto
SCALARS = {
    "string": F.TYPE_STRING,
    "uint32": F.TYPE_UINT32,
    "double": F.TYPE_DOUBLE,
    "float": F.TYPE_FLOAT,
    "bool": F.TYPE_BOOL,
    "int32": F.TYPE_INT32,
    "int64": F.TYPE_INT64,
    "uint64": F.TYPE_UINT64,
    "bytes": F.TYPE_BYTES,
}


def _strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*", "", text)


def parse_proto(text: str):
    """A tiny parser for the subset recording.proto uses (messages, enums, oneofs, repeated)."""
    text = _strip_comments(text)
    package = re.search(r"package\s+([\w.]+)\s*;", text).group(1)
    syntax = re.search(r'syntax\s*=\s*"(\w+)"', text).group(1)
    enums = {}
    for m in re.finditer(r"enum\s+(\w+)\s*\{([^}]*)\}", text):
        enums[m.group(1)] = [(n, int(v)) for n, v in re.findall(r"(\w+)\s*=\s*(\d+)\s*;", m.group(2))]
    messages = {}
    for m in re.finditer(r"message\s+(\w+)\s*\{((?:[^{}]|\{[^{}]*\})*)\}", text):
        name, body = m.group(1), m.group(2)
        fields = []
        oneofs = []
        for o in re.finditer(r"oneof\s+(\w+)\s*\{([^}]*)\}", body):
            oneofs.append(o.group(1))
            for typ, fname, num in re.findall(r"([\w.]+)\s+(\w+)\s*=\s*(\d+)\s*;", o.group(2)):
                fields.append((fname, int(num), typ, False, len(oneofs) - 1))
        rest = re.sub(r"oneof\s+\w+\s*\{[^}]*\}", "", body)
        for rep, typ, fname, num in re.findall(r"(repeated\s+)?([\w.]+)\s+(\w+)\s*=\s*(\d+)\s*;", rest):
            fields.append((fname, int(num), typ, bool(rep), None))
        messages[name] = (sorted(fields, key=lambda f: f[1]), oneofs)
    return package, syntax, enums, messages


def test_schema_mirrors_recording_proto(repo_root):
    text = (repo_root / "ingest/proto/collab/v1/recording.proto").read_text()
    package, syntax, enums, messages = parse_proto(text)
    fp = S.FILE_PROTO
    assert fp.package == package == "collab.v1"
    assert fp.syntax == syntax == "proto3"
    assert {e.name: [(v.name, v.number) for v in e.value] for e in fp.enum_type} == enums
    got = {}
    for m in fp.message_type:
        fields = []
        for f in m.field:
            if f.type in (F.TYPE_MESSAGE, F.TYPE_ENUM):
                typ = f.type_name.rsplit(".", 1)[-1]
            else:
                typ = {v: k for k, v in SCALARS.items()}[f.type]
            oneof = f.oneof_index if f.HasField("oneof_index") else None
            fields.append((f.name, f.number, typ, f.label == F.LABEL_REPEATED, oneof))
        got[m.name] = (sorted(fields, key=lambda x: x[1]), [o.name for o in m.oneof_decl])
    assert got == messages
    # message / enum type references resolve to the right kind
    for m in fp.message_type:
        for f in m.field:
            if f.type == F.TYPE_ENUM:
                assert f.type_name.rsplit(".", 1)[-1] in enums
            if f.type == F.TYPE_MESSAGE:
                assert f.type_name.rsplit(".", 1)[-1] in messages


def test_message_classes_round_trip():
    step = S.Step(episode_uid="e", step_index=3, timestamp_s=0.0375, actor=S.ACTOR_EXPERT, expert_kind="scripted")
    step.observation_state.extend([1.0, 2.5])
    step.action.extend([0.5, -1.0, 0.0, 1.0])
    back = S.Step.FromString(step.SerializeToString())
    assert back == step and list(back.action) == [0.5, -1.0, 0.0, 1.0]
    ev = S.EpisodeEvent(episode_uid="e")
    ev.start.task = "reach-v3"
    ev.start.cameras.add(name="main", width=64, height=64, format="png")
    assert S.EpisodeEvent.FromString(ev.SerializeToString()).WhichOneof("event") == "start"
    ev2 = S.EpisodeEvent(episode_uid="e")
    ev2.end.steps = 7
    assert S.EpisodeEvent.FromString(ev2.SerializeToString()).WhichOneof("event") == "end"


def test_schema_data_is_a_file_descriptor_set_with_dependencies():
    fds = descriptor_pb2.FileDescriptorSet.FromString(S.file_descriptor_set(S.Step))
    assert [f.name for f in fds.file] == [S.FILE_NAME]
    img = S.compressed_image_class()
    fds = descriptor_pb2.FileDescriptorSet.FromString(S.file_descriptor_set(img))
    names = [f.name for f in fds.file]
    assert names[-1].endswith("CompressedImage.proto")
    assert "google/protobuf/timestamp.proto" in names  # dependencies come first
    assert names.index("google/protobuf/timestamp.proto") < len(names) - 1
    assert img.DESCRIPTOR.full_name == S.IMAGE_SCHEMA
