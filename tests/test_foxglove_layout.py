"""docs/foxglove/collab-v1.layout.json, the Foxglove layout for collab.v1 recordings, checked
against a real recording written by the project's recorder: every topic the layout names is a
channel of the recording (with messages), every message path resolves field by field in that
channel's protobuf schema (the FileDescriptorSet in the MCAP schema record) and on its decoded
messages, and the layout tree and configById name the same panels."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message_factory import GetMessageClass
from mcap.reader import make_reader

from collab.envs.spec import ACTION_NAMES, FULL_STATE_NAMES
from collab.record import CameraSpec, Recorder
from conftest import synthetic_frames

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove" / "collab-v1.layout.json"

# Foxglove message paths as the layout uses them: /topic.field[index].field ... (no filters,
# slices or variables).
TOPIC_RE = re.compile(r"^(/[A-Za-z0-9_/-]+)")
SEGMENT_RE = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")
C = FieldDescriptor
NUMERIC = {C.CPPTYPE_INT32, C.CPPTYPE_INT64, C.CPPTYPE_UINT32, C.CPPTYPE_UINT64, C.CPPTYPE_DOUBLE, C.CPPTYPE_FLOAT}
STATE_LIKE = NUMERIC | {C.CPPTYPE_ENUM, C.CPPTYPE_BOOL, C.CPPTYPE_STRING}
PANELS = {"Image", "Plot", "StateTransitions", "RawMessages"}


def is_repeated(f: FieldDescriptor) -> bool:
    rep = getattr(f, "is_repeated", None)
    if rep is not None:
        return rep() if callable(rep) else bool(rep)
    return f.label == C.LABEL_REPEATED  # protobuf < 6


def layout() -> dict:
    return json.loads(LAYOUT.read_text())


def leaves(node) -> list[str]:
    """Panel ids in the layout tree, checking each split node on the way."""
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict), node
    assert set(node) <= {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return leaves(node["first"]) + leaves(node["second"])


def parse_path(path: str) -> tuple[str, list[tuple[str, list[int]]]]:
    """`/collab/step.action[0]` -> ("/collab/step", [("action", [0])])."""
    m = TOPIC_RE.match(path)
    assert m, f"{path!r}: no topic"
    topic, rest = m.group(1), path[m.end() :]
    segments = []
    while rest:
        s = SEGMENT_RE.match(rest)
        assert s, f"{path!r}: cannot parse {rest!r} (only .field and [index] are used)"
        segments.append((s.group(1), [int(i) for i in re.findall(r"\[(\d+)\]", s.group(2))]))
        rest = rest[s.end() :]
    return topic, segments


def references(lay: dict) -> tuple[set[str], list[tuple[str, str, str]]]:
    """(topics, [(panel id, kind, message path)]): everything the panels subscribe to."""
    topics: set[str] = set()
    paths = []
    for pid, cfg in lay["configById"].items():
        kind = pid.split("!", 1)[0]
        if kind == "Image":
            topics.add(cfg["imageMode"]["imageTopic"])
        elif kind in ("Plot", "StateTransitions"):
            assert cfg["paths"], pid
            for p in cfg["paths"]:
                assert p["timestampMethod"] in ("receiveTime", "headerStamp"), (pid, p)
                if kind == "Plot":
                    assert p["enabled"] is True, (pid, p)
                paths.append((pid, kind, p["value"]))
        elif kind == "RawMessages":
            topic, segs = parse_path(cfg["topicPath"])
            assert not segs, f"{pid}: shows whole messages"
            topics.add(topic)
    for _pid, _kind, p in paths:
        topics.add(parse_path(p)[0])
    return topics, paths


# -- the recording --------------------------------------------------------------------------------
def write_recording(path: Path) -> None:
    """Two short episodes, the policy and the expert taking turns, one camera `main` (the runtime's)."""
    rng = np.random.default_rng(7)
    with Recorder(path) as rec:
        for e in range(2):
            steps = 6
            rec.start_episode(
                task="reach-v3",
                instruction="reach the goal position",
                fps=80.0,
                state_dim=39,
                action_dim=4,
                cameras=[CameraSpec("main", 64, 64, "png")],
                state_names=FULL_STATE_NAMES,
                schedule="fixed-interval:2",
                policy="vla@1",
            )
            for k, img in enumerate(synthetic_frames(rng, steps)):
                expert = k % 2 == 1
                rec.step(
                    rng.standard_normal(39).astype(np.float32),
                    rng.uniform(-1, 1, 4).astype(np.float32),
                    actor="expert" if expert else "policy",
                    images={"main": img},
                    reward=float(k),
                    expert_latency_s=0.01 if expert else 0.0,
                    success=e == 0 and k == steps - 1,
                )
            rec.end_episode(reason="success" if e == 0 else "max_steps")


class Recording:
    """Channels, schemas (as descriptor pools) and decoded messages of one MCAP file."""

    def __init__(self, path: Path) -> None:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None
            self.profile = reader.get_header().profile
            self.schemas = {sid: s for sid, s in summary.schemas.items()}
            self.channels = {c.topic: c for c in summary.channels.values()}
            counts = summary.statistics.channel_message_counts
            self.counts = {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}
            self.raw: dict[str, list[bytes]] = {}
            for _schema, channel, message in reader.iter_messages():
                self.raw.setdefault(channel.topic, []).append(message.data)

    def descriptor(self, topic: str):
        ch = self.channels[topic]
        schema = self.schemas[ch.schema_id]
        assert (schema.encoding, ch.message_encoding) == ("protobuf", "protobuf"), topic
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
        pool = descriptor_pool.DescriptorPool()
        pending = list(fds.file)
        while pending:  # dependencies first, whatever order the set lists them in
            added = [fp for fp in pending if all(pool_has(pool, d) for d in fp.dependency)]
            assert added, f"{topic}: unresolvable imports in {[fp.name for fp in pending]}"
            for fp in added:
                pool.Add(fp)
            pending = [fp for fp in pending if fp not in added]
        return schema.name, pool.FindMessageTypeByName(schema.name)

    def messages(self, topic: str) -> list:
        _name, desc = self.descriptor(topic)
        cls = GetMessageClass(desc)
        return [cls.FromString(b) for b in self.raw[topic]]


def pool_has(pool: descriptor_pool.DescriptorPool, name: str) -> bool:
    try:
        pool.FindFileByName(name)
        return True
    except KeyError:
        return False


def resolve(desc, segments: list[tuple[str, list[int]]], where: str) -> FieldDescriptor:
    """Walks the path through the message descriptor; returns the last field."""
    field = None
    for i, (name, index) in enumerate(segments):
        assert desc is not None, f"{where}: {name!r} follows a scalar"
        field = desc.fields_by_name.get(name)
        assert field is not None, (
            f"{where}: {desc.full_name} has no field {name!r} (it has {sorted(desc.fields_by_name)})"
        )
        if index:
            assert is_repeated(field) and len(index) == 1, f"{where}: {name} is not a repeated field"
        else:
            assert not is_repeated(field) or i == len(segments) - 1, f"{where}: {name} is repeated, index it"
        desc = field.message_type if field.cpp_type == C.CPPTYPE_MESSAGE else None
    assert field is not None, f"{where}: no field"
    return field


def evaluate(msg, segments: list[tuple[str, list[int]]], where: str):
    """The value a message path takes on one decoded message (an index past the end fails)."""
    v = msg
    for name, index in segments:
        v = getattr(v, name)
        for i in index:
            assert i < len(v), f"{where}: index {i} past the end ({len(v)} values)"
            v = v[i]
    return v


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Recording:
    path = tmp_path_factory.mktemp("foxglove") / "session.mcap"
    write_recording(path)
    return Recording(path)


# -- the tests ------------------------------------------------------------------------------------
def test_layout_is_a_foxglove_export_and_tree_and_panels_agree():
    lay = layout()
    assert set(lay) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    assert lay["playbackConfig"]["speed"] > 0
    ids = leaves(lay["layout"])
    assert len(ids) == len(set(ids)), f"a panel appears twice in the tree: {ids}"
    assert set(ids) == set(lay["configById"]), (
        f"in the tree only: {set(ids) - set(lay['configById'])}; configured only: {set(lay['configById']) - set(ids)}"
    )
    kinds = {pid.split("!", 1)[0] for pid in ids}
    assert kinds == PANELS, kinds
    for pid in ids:
        assert re.fullmatch(r"[A-Za-z]+![A-Za-z0-9_-]+", pid), pid


def test_every_topic_of_the_layout_is_a_channel_of_a_recording(recording):
    assert recording.profile == "collab.v1"
    topics, _ = references(layout())
    assert {"/collab/step", "/collab/episode", "/camera/main"} <= topics
    for t in sorted(topics):
        assert t in recording.channels, f"{t} is not a channel of the recording ({sorted(recording.channels)})"
        assert recording.counts[t] > 0, f"{t} has no messages"
    lay = layout()
    images = [c["imageMode"]["imageTopic"] for pid, c in lay["configById"].items() if pid.startswith("Image!")]
    for t in images:
        name, desc = recording.descriptor(t)
        assert name == "foxglove.CompressedImage" and {"data", "format"} <= set(desc.fields_by_name)
    raw = [c["topicPath"] for pid, c in lay["configById"].items() if pid.startswith("RawMessages!")]
    assert [recording.descriptor(t)[0] for t in raw] == ["collab.v1.EpisodeEvent"]


def test_every_message_path_resolves_in_the_schema_and_on_the_messages(recording):
    _, paths = references(layout())
    assert paths
    for pid, kind, path in paths:
        topic, segments = parse_path(path)
        assert segments, f"{pid}: {path} names no field"
        name, desc = recording.descriptor(topic)
        where = f"{pid}: {path} ({name})"
        field = resolve(desc, segments, where)
        allowed = NUMERIC if kind == "Plot" else STATE_LIKE
        assert field.cpp_type in allowed, f"{where}: {field.name} is not something {kind} can show"
        for msg in recording.messages(topic):
            evaluate(msg, segments, where)


def test_plots_cover_action_state_and_the_actor(recording):
    lay = layout()
    by_field: dict[str, list[tuple[int, str]]] = {}
    for _pid, cfg in lay["configById"].items():
        for p in cfg.get("paths", []):
            topic, segs = parse_path(p["value"])
            if topic == "/collab/step":
                by_field.setdefault(segs[0][0], []).append((segs[0][1][0] if segs[0][1] else -1, p.get("label", "")))
    # The action's components and the first state components, labelled as the runtime names them.
    assert sorted(by_field["action"]) == [(i, n) for i, n in enumerate(ACTION_NAMES)]
    assert sorted(by_field["observation_state"]) == [(i, n) for i, n in enumerate(FULL_STATE_NAMES[:4])]
    transitions = [
        p["value"] for pid, c in lay["configById"].items() if pid.startswith("StateTransitions!") for p in c["paths"]
    ]
    assert "/collab/step.actor" in transitions
    # The actor enum takes both values in the recording, so the panel shows hand-overs.
    steps = recording.messages("/collab/step")
    assert {s.actor for s in steps} == {1, 2}
