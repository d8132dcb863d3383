"""A small, lenient collab.v1 reader on the official `mcap` package (for tests and quick looks).

It reads the file front to back (mcap's `StreamReader`), so a file cut short by a killed
recorder reads up to the cut: `Recording.truncated` is then True, the episodes that ended
are complete, and the cut one (if any) has ``end is None``.

It does not validate: the Rust reader in ``ingest/`` is the one that decides what is
ingested. This one decodes what is there, for round-trip checks and inspection.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from . import schema as S


@dataclass
class RecordedStep:
    log_time: int
    msg: object  # collab.v1.Step
    images: dict[str, bytes] = field(default_factory=dict)

    @property
    def state(self) -> np.ndarray:
        return np.asarray(self.msg.observation_state, dtype=np.float32)

    @property
    def action(self) -> np.ndarray:
        return np.asarray(self.msg.action, dtype=np.float32)

    @property
    def actor(self) -> str:
        return S.ACTOR_NAME.get(self.msg.actor, str(self.msg.actor))


@dataclass
class RecordedEpisode:
    uid: str
    start: object  # collab.v1.EpisodeStart
    start_log_time: int
    steps: list[RecordedStep] = field(default_factory=list)
    end: object | None = None  # collab.v1.EpisodeEnd, None when the file was cut inside it
    end_log_time: int | None = None

    @property
    def complete(self) -> bool:
        return self.end is not None

    @property
    def expert_steps(self) -> int:
        return sum(1 for s in self.steps if s.msg.actor == S.ACTOR_EXPERT)


@dataclass
class Diagnostic:
    """One JSON message on a diagnostics channel (`Recorder.diagnostic`)."""

    topic: str
    log_time: int
    payload: dict


@dataclass
class Recording:
    path: Path
    profile: str = ""
    library: str = ""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    episodes: list[RecordedEpisode] = field(default_factory=list)
    truncated: bool = False
    error: str = ""  # what stopped the read early, when truncated
    other_messages: int = 0  # messages on channels this reader does not know
    diagnostics: list[Diagnostic] = field(default_factory=list)  # JSON messages on other topics, in file order
    bad_messages: list[tuple[str, int, str]] = field(default_factory=list)  # (topic, log_time, why)
    channels: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> (topic, schema, encoding)

    @property
    def recording_uid(self) -> str:
        return self.metadata.get("collab", {}).get("recording_uid", "")

    @property
    def complete_episodes(self) -> list[RecordedEpisode]:
        return [e for e in self.episodes if e.complete]


def iter_records(path: str | os.PathLike):
    """Yield (record) from the file in order, chunk contents inlined; stops quietly at a cut
    (re-raises nothing: the caller sees the generator end). Returns (truncated, error) via
    StopIteration.value."""
    with open(path, "rb") as f:
        try:
            yield from StreamReader(f).records
        except (McapError, EOFError, ValueError, OSError) as e:  # EndOfFile is an McapError
            return True, f"{type(e).__name__}: {e}"
    return False, ""


def read_recording(path: str | os.PathLike) -> Recording:
    """Read a collab.v1 recording (leniently; see the module doc)."""
    out = Recording(path=Path(path))
    schemas: dict[int, Schema] = {}
    chans: dict[int, Channel] = {}
    image_cls = S.compressed_image_class()
    pending_images: dict[int, dict[str, bytes]] = {}
    by_uid: dict[str, RecordedEpisode] = {}
    current: RecordedEpisode | None = None
    saw_footer = False

    gen = iter_records(path)
    while True:
        try:
            rec = next(gen)
        except StopIteration as stop:
            truncated, err = stop.value if stop.value else (False, "")
            out.truncated = truncated or not saw_footer
            out.error = err or ("" if saw_footer else "no footer")
            break
        if isinstance(rec, Header):
            out.profile, out.library = rec.profile, rec.library
        elif isinstance(rec, Metadata):
            out.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            chans[rec.id] = rec
            sch = schemas.get(rec.schema_id)
            out.channels[rec.id] = (rec.topic, sch.name if sch else "", rec.message_encoding)
        elif isinstance(rec, Footer):
            saw_footer = True
        elif isinstance(rec, Message):
            ch = chans.get(rec.channel_id)
            sch = schemas.get(ch.schema_id) if ch else None
            if ch is not None and ch.message_encoding == "json" and not _collab_topic(ch.topic):
                try:
                    out.diagnostics.append(Diagnostic(ch.topic, rec.log_time, json.loads(rec.data)))
                except ValueError as e:
                    out.bad_messages.append((ch.topic, rec.log_time, f"not JSON: {e}"))
                continue
            if ch is None or sch is None or sch.encoding != "protobuf" or ch.message_encoding != "protobuf":
                out.other_messages += 1
                continue
            try:
                current = _handle(rec, ch.topic, sch.name, out, by_uid, current, pending_images, image_cls)
            except DecodeError as e:
                out.bad_messages.append((ch.topic, rec.log_time, f"does not decode: {e}"))
    return out


def _collab_topic(topic: str) -> bool:
    return topic in (S.EPISODE_TOPIC, S.STEP_TOPIC) or topic.startswith(S.CAMERA_TOPIC_PREFIX)


def _handle(rec, topic, name, out, by_uid, current, pending_images, image_cls):
    """Decode one protobuf message into the recording; returns the open episode."""
    if topic == S.EPISODE_TOPIC and name == S.EPISODE_SCHEMA:
        ev = S.EpisodeEvent.FromString(rec.data)
        which = ev.WhichOneof("event")
        if which == "start":
            current = RecordedEpisode(uid=ev.episode_uid, start=ev.start, start_log_time=rec.log_time)
            out.episodes.append(current)
            by_uid[ev.episode_uid] = current
        elif which == "end":
            ep = by_uid.get(ev.episode_uid)
            if ep is not None:
                ep.end, ep.end_log_time = ev.end, rec.log_time
            if current is ep:
                current = None
    elif topic == S.STEP_TOPIC and name == S.STEP_SCHEMA:
        st = S.Step.FromString(rec.data)
        ep = by_uid.get(st.episode_uid)
        step = RecordedStep(log_time=rec.log_time, msg=st, images=pending_images.pop(rec.log_time, {}))
        if ep is not None:
            ep.steps.append(step)
        else:
            out.other_messages += 1
    elif topic.startswith(S.CAMERA_TOPIC_PREFIX) and name == S.IMAGE_SCHEMA:
        im = image_cls.FromString(rec.data)
        pending_images.setdefault(rec.log_time, {})[topic[len(S.CAMERA_TOPIC_PREFIX) :]] = bytes(im.data)
    else:
        out.other_messages += 1
    return current


__all__ = ["Diagnostic", "Recording", "RecordedEpisode", "RecordedStep", "iter_records", "read_recording"]
