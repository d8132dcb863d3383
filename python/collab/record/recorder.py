"""The collab.v1 MCAP recorder (see docs/recording-format.md).

One `Recorder` is one recording session = one MCAP file holding episodes one after the
other. It writes with the official `mcap` package (zstd chunks) and Foxglove's
`foxglove.CompressedImage` for camera frames, so a file opens in Foxglove as it is.

Crash safety: the chunk in progress is closed and written out (``Writer.flush()``, then the
file object is flushed to the OS) at every episode end, so a process killed mid-session
leaves a file whose finished episodes all read back; only the open episode is lost (or,
when it outgrew ``chunk_size``, left cut, which the readers report).

Inputs are validated with the rules the Rust reader applies at ingest (vector lengths,
finite values, actors, image sizes, strictly increasing timestamps, episode bracketing, uid
alphabet, whole-number fps, string lengths, at least one step per episode, end success = some
step succeeded) and a violation raises `RecordingError` (a ``ValueError``) naming the field,
before anything is written. For tests that must produce malformed recordings on purpose, pass
``validate=False`` and/or use the low-level `write_raw` / `register_channel`.

An episode's start event is written with its first step (then its chunk is closed, so a cut
file still names the open episode). An episode aborted before any step (`abort_episode`,
`close`) therefore leaves nothing in the file: an episode without steps is refused at ingest
(``empty_episode``), and a start without an end would make the whole file fail. With
``validate=False`` the start is written at once.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import numbers
import os
import re
import time
import uuid
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from . import images as _images
from . import schema as S

PROFILE = "collab.v1"
_F32_MAX = float(np.finfo(np.float32).max)
METADATA_NAME = "collab"

# The reader's limits (ingest/src/reader.rs, docs/recording-format.md); lengths in UTF-8 bytes.
MAX_UID_LEN = 64
MAX_TASK_LEN = 256
MAX_INSTRUCTION_LEN = 4096
MAX_NAME_LEN = 256  # robot_type, source, policy, expert_kind, operator_id, schedule, state_names, Step.expert_kind
MAX_CAMERA_NAME_LEN = 64
MAX_EXTRA_JSON_LEN = 64 << 10
MAX_REASON_LEN = 1024
MAX_FPS = 10_000
MAX_DIM = 1 << 16
MAX_IMAGE_SIDE = 1 << 14
_SAFE = re.compile(r"[A-Za-z0-9_-]+")


def _library() -> str:
    from collab import __version__

    return f"collab-record {__version__}"


class RecordingError(ValueError):
    """An input the recorder refuses to write (the message says which and why)."""


def check_uid(value: object, field: str = "uid") -> str:
    """``value`` if it is a valid episode / recording uid: 1 to 64 bytes of ``A-Z a-z 0-9 _ -``
    (``^[A-Za-z0-9_-]{1,64}$``, the reader's rule), else `RecordingError` naming ``field``."""
    if not isinstance(value, str):
        raise RecordingError(f"{field} must be a str, got {type(value).__name__}")
    if not value:
        reason = "is empty"
    elif len(value.encode()) > MAX_UID_LEN:
        reason = f"is {len(value.encode())} bytes long (at most {MAX_UID_LEN})"
    elif not _SAFE.fullmatch(value):
        reason = "has characters other than A-Z a-z 0-9 _ -"
    else:
        return value
    raise RecordingError(f"{field} {value!r} {reason} (a uid must match ^[A-Za-z0-9_-]{{1,{MAX_UID_LEN}}}$)")


def check_fps(fps: object) -> None:
    """A LeRobot dataset stores an integer fps: a whole number in 1..=10000 (else `RecordingError`)."""
    ok = isinstance(fps, numbers.Real) and not isinstance(fps, (bool, np.bool_))
    ok = ok and math.isfinite(fps) and 1 <= fps <= MAX_FPS and float(fps).is_integer()
    if not ok:
        raise RecordingError(
            f"fps must be a whole number in 1..={MAX_FPS} (a LeRobot dataset stores an integer fps), got {fps!r}"
        )


def _check_len(field: str, value: str, limit: int) -> None:
    if not isinstance(value, str):
        raise RecordingError(f"{field} must be a str, got {type(value).__name__}")
    n = len(value.encode())
    if n > limit:
        raise RecordingError(f"{field} is {n} bytes long (at most {limit})")


@dataclass(frozen=True)
class CameraSpec:
    """One camera of an episode: channel ``/camera/<name>``, pixel size, ``png`` or ``jpeg``."""

    name: str
    width: int
    height: int
    format: str = "png"

    @property
    def topic(self) -> str:
        return S.CAMERA_TOPIC_PREFIX + self.name


@dataclass
class EpisodeSummary:
    """What `Recorder.end_episode` wrote."""

    episode_uid: str
    steps: int
    expert_steps: int
    success: bool
    reason: str


@dataclass
class _Episode:
    uid: str
    fps: float
    state_dim: int
    action_dim: int
    cameras: dict[str, CameraSpec]
    expert_kind: str
    steps: int = 0
    expert_steps: int = 0
    last_timestamp_s: float = -math.inf
    image_bytes: int = 0
    first_success_step: int | None = None  # the first step recorded with success=True
    pending_start: tuple[int, bytes] | None = None  # (log_time, message) until the first step
    extra: dict = field(default_factory=dict)


class Recorder:
    """Writes one collab.v1 recording session (one MCAP file).

    >>> with Recorder("s.mcap") as rec:                                   # doctest: +SKIP
    ...     uid = rec.start_episode(task="reach-v3", instruction="reach the goal", fps=80.0,
    ...                             state_dim=39, action_dim=4, cameras=[CameraSpec("main", 64, 64)])
    ...     rec.step(state, action, actor="policy", images={"main": rgb}, success=True)
    ...     rec.end_episode(reason="success")      # success: whether some step succeeded

    Keyword options:
      recording_uid  UUID4 hex by default; else ``^[A-Za-z0-9_-]{1,64}$``.
      chunk_size     a chunk is also closed when it grows past this many bytes (4 MiB).
      validate       False writes whatever it is given (for bad-input tests).
      png_compression / jpeg_quality  encoder settings for ndarray frames.
      fsync          also ``os.fsync`` at each episode end (survives power loss, not only kills).
      end_open_episode_on_close  close() / an exception in the ``with`` block ends an open
                     episode with ``reason="aborted"`` (see `abort_episode`); False leaves it
                     without an end event.
      metadata       extra key/values for the ``collab`` metadata record.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        recording_uid: str | None = None,
        chunk_size: int = 4 << 20,
        validate: bool = True,
        png_compression: int = 1,
        jpeg_quality: int = 90,
        fsync: bool = False,
        end_open_episode_on_close: bool = True,
        metadata: Mapping[str, str] | None = None,
        compression: str = "zstd",
    ) -> None:
        self.path = Path(path)
        self.recording_uid = recording_uid or uuid.uuid4().hex
        if validate:
            check_uid(self.recording_uid, f"{self.path}: recording_uid")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.validate = validate
        self.png_compression = png_compression
        self.jpeg_quality = jpeg_quality
        self.fsync = fsync
        self.end_open_episode_on_close = end_open_episode_on_close
        self._episode: _Episode | None = None
        self._episode_uids: set[str] = set()
        self._last_log_time = 0
        self._closed = False
        self.episodes_written = 0
        self.messages_written = 0

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
            self._writer.start(profile=PROFILE, library=_library())
            meta = {
                "schema_version": S.SCHEMA_VERSION,
                "recording_uid": self.recording_uid,
                "recorder": _library(),
                "created_at": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z"),
            }
            if metadata:
                meta.update({str(k): str(v) for k, v in metadata.items()})
            self._writer.add_metadata(METADATA_NAME, meta)
            self._schemas: dict[tuple[str, str, bytes], int] = {}
            self._channels: dict[tuple[str, str, str, str, bytes], int] = {}
            self._image_cls = S.compressed_image_class()
            self._fds_cache: dict[str, bytes] = {}
            self._camera_channels: dict[str, int] = {}
            self._episode_channel = self._proto_channel(S.EPISODE_TOPIC, S.EpisodeEvent)
            self._step_channel = self._proto_channel(S.STEP_TOPIC, S.Step)
            self._flush_to_os()
        except BaseException:
            self._file.close()
            raise

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    # ------------------------------------------------------------------ channels
    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        sid = self._schemas.get(key)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[key] = sid
        return sid

    def register_channel(
        self,
        topic: str,
        schema_name: str,
        *,
        schema_encoding: str = "protobuf",
        message_encoding: str = "protobuf",
        schema_data: bytes | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Register (or find) a channel; returns its id. With ``schema_data=None`` the schema
        data is looked up for our known schema names and is empty for any other name, so
        ``register_channel("/collab/step", "collab.v1.Bogus")`` makes an unknown-schema
        channel. ``schema_encoding=""`` registers a channel without a schema."""
        if schema_data is None:
            schema_data = self._known_schema_data(schema_name, schema_encoding)
        key = (topic, schema_name, schema_encoding, message_encoding, schema_data)
        cid = self._channels.get(key)
        if cid is not None:
            return cid
        no_schema = schema_encoding == "" and not schema_name
        sid = 0 if no_schema else self._schema_id(schema_name, schema_encoding, schema_data)
        cid = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=sid, metadata=dict(metadata or {})
        )
        self._channels[key] = cid
        return cid

    def _known_schema_data(self, schema_name: str, schema_encoding: str) -> bytes:
        if schema_encoding != "protobuf":
            return b""
        known = {S.STEP_SCHEMA: S.Step, S.EPISODE_SCHEMA: S.EpisodeEvent, S.IMAGE_SCHEMA: self._image_cls}
        cls = known.get(schema_name)
        if cls is None:
            return b""
        data = self._fds_cache.get(schema_name)
        if data is None:
            data = self._fds_cache[schema_name] = S.file_descriptor_set(cls)
        return data

    def _proto_channel(self, topic: str, cls) -> int:
        name = cls.DESCRIPTOR.full_name
        data = self._fds_cache.get(name)
        if data is None:
            data = self._fds_cache[name] = S.file_descriptor_set(cls)
        return self.register_channel(topic, name, schema_data=data)

    def _camera_channel(self, name: str) -> int:
        cid = self._camera_channels.get(name)
        if cid is None:
            cid = self._camera_channels[name] = self._proto_channel(S.CAMERA_TOPIC_PREFIX + name, self._image_cls)
        return cid

    # ------------------------------------------------------------------ time
    def next_log_time(self) -> int:
        """Wall-clock ns since the Unix epoch, strictly greater than any log_time written so far."""
        t = max(time.time_ns(), self._last_log_time + 1)
        self._last_log_time = t
        return t

    def _take_log_time(self, log_time: int | None) -> int:
        if log_time is None:
            return self.next_log_time()
        log_time = int(log_time)
        if self.validate and log_time <= self._last_log_time:
            raise RecordingError(
                f"{self.path}: log_time {log_time} is not greater than the previous one ({self._last_log_time})"
            )
        self._last_log_time = max(self._last_log_time, log_time)
        return log_time

    # ------------------------------------------------------------------ low level
    def write_raw(
        self,
        topic: str,
        schema_name: str,
        data: bytes,
        log_time: int | None = None,
        *,
        schema_encoding: str = "protobuf",
        message_encoding: str = "protobuf",
        schema_data: bytes | None = None,
        publish_time: int | None = None,
    ) -> int:
        """Write one message as given, no validation (its channel is registered on first
        use; see `register_channel`). ``log_time=None`` takes the next log time. Returns the
        log_time written. An episode start still held back (see `start_episode`) is written
        first, so the file keeps the order of the calls."""
        self._check_open()
        self._write_pending_start()
        cid = self.register_channel(
            topic,
            schema_name,
            schema_encoding=schema_encoding,
            message_encoding=message_encoding,
            schema_data=schema_data,
        )
        if log_time is None:
            log_time = self.next_log_time()
        else:
            log_time = int(log_time)
            self._last_log_time = max(self._last_log_time, log_time)
        self._add(cid, log_time, bytes(data), publish_time)
        return log_time

    def _add(self, channel_id: int, log_time: int, data: bytes, publish_time: int | None = None) -> None:
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time,
            data=data,
            publish_time=log_time if publish_time is None else publish_time,
            sequence=self.messages_written & 0xFFFFFFFF,
        )
        self.messages_written += 1

    def _write_pending_start(self) -> None:
        """Write the open episode's held-back start event and close its chunk (as the Rust
        writer does), so a file cut later still names the episode."""
        ep = self._episode
        if ep is None or ep.pending_start is None:
            return
        log_time, data = ep.pending_start
        ep.pending_start = None
        self._add(self._episode_channel, log_time, data)
        self._close_chunk()
        self._file.flush()

    def diagnostic(self, topic: str, payload: Mapping[str, Any], *, schema_name: str = "collab.Diagnostic") -> int:
        """Write ``payload`` as one JSON message on the diagnostics channel ``topic`` (schema
        encoding ``jsonschema``, message encoding ``json``; Foxglove shows it as a message
        tree) and return its log_time.

        A diagnostics topic is one the collab.v1 reader ignores (not ``/collab/episode``,
        ``/collab/step`` or ``/camera/...``): it changes neither what is ingested nor an
        episode's content hash, and carries what the dataset has no column for (the runner's
        asynchronous expert requests and dropped decisions, on ``/collab/expert_decision``).
        It takes the next log_time, so it sorts with the steps around it; an episode start
        still held back is written first."""
        self._check_open()
        if self.validate and (
            topic in (S.STEP_TOPIC, S.EPISODE_TOPIC) or topic.startswith(S.CAMERA_TOPIC_PREFIX) or not topic
        ):
            raise RecordingError(f"{self.path}: {topic!r} is a collab.v1 topic, not a diagnostics topic")
        data = json.dumps(dict(payload), sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
        return self.write_raw(
            topic,
            schema_name,
            data,
            schema_encoding="jsonschema",
            message_encoding="json",
            schema_data=b'{"type":"object"}',
        )

    def flush(self) -> None:
        """Close the chunk in progress, write it out and flush the file to the OS (an episode
        start still held back until its first step stays held back)."""
        self._check_open()
        self._close_chunk()
        self._flush_to_os()

    def _close_chunk(self) -> None:
        w = self._writer
        if hasattr(w, "flush"):  # mcap >= 1.6: public, finishes the chunk in progress
            w.flush()
        else:  # older mcap: the same private method flush() calls
            w._Writer__finalize_chunk()  # type: ignore[attr-defined]

    def _flush_to_os(self) -> None:
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: recorder is closed")

    # ------------------------------------------------------------------ episodes
    @property
    def in_episode(self) -> bool:
        return self._episode is not None

    @property
    def episode_uid(self) -> str | None:
        return self._episode.uid if self._episode else None

    @property
    def steps(self) -> int:
        return self._episode.steps if self._episode else 0

    @property
    def expert_steps(self) -> int:
        return self._episode.expert_steps if self._episode else 0

    @property
    def episode_success(self) -> bool:
        """Whether some step of the open episode was recorded with ``success=True`` (what
        `end_episode` writes by default)."""
        return self._episode is not None and self._episode.first_success_step is not None

    def start_episode(
        self,
        *,
        task: str,
        instruction: str,
        fps: float,
        robot_type: str = "sawyer",
        source: str = "sim/metaworld",
        policy: str = "",
        expert_kind: str = "scripted",
        operator_id: str = "",
        schedule: str = "fixed-interval:4",
        state_dim: int = 39,
        action_dim: int = 4,
        cameras: Sequence[CameraSpec] = (),
        state_names: Sequence[str] | None = None,
        extra: Mapping[str, Any] | str | None = None,
        episode_uid: str | None = None,
        log_time: int | None = None,
    ) -> str:
        """Open an episode; returns its uid (UUID4 hex unless given; a given one must match
        ``^[A-Za-z0-9_-]{1,64}$``).

        The start event is checked now and written with the first step (`step`), so an
        episode that gets no step leaves nothing in the file (`abort_episode`); with
        ``validate=False`` it is written at once. ``fps`` must be a whole number in
        1..=10000; string lengths are limited as in docs/recording-format.md."""
        self._check_open()
        uid = uuid.uuid4().hex if episode_uid is None else episode_uid
        cameras = list(cameras or ())
        if isinstance(extra, str):
            extra_json = extra
        elif extra is None:
            extra_json = ""
        else:
            extra_json = json.dumps(dict(extra), sort_keys=True, separators=(",", ":"))
        if self.validate:
            where = f"{self.path}: start_episode"
            if self._episode is not None:
                raise RecordingError(f"{where}: episode {self._episode.uid} is still open (end it first)")
            try:
                check_uid(uid, "episode_uid")
                check_fps(fps)
            except RecordingError as e:
                raise RecordingError(f"{where}: {e}") from None
            if uid in self._episode_uids:
                raise RecordingError(f"{where}: duplicate episode uid {uid}")
            if not task:
                raise RecordingError(f"{where}: task is empty")
            strings = [
                ("task", task, MAX_TASK_LEN),
                ("instruction", instruction, MAX_INSTRUCTION_LEN),
                ("robot_type", robot_type, MAX_NAME_LEN),
                ("source", source, MAX_NAME_LEN),
                ("policy", policy, MAX_NAME_LEN),
                ("expert_kind", expert_kind, MAX_NAME_LEN),
                ("operator_id", operator_id, MAX_NAME_LEN),
                ("schedule", schedule, MAX_NAME_LEN),
                ("extra_json", extra_json, MAX_EXTRA_JSON_LEN),
            ]
            strings += [(f"state_names[{i}]", n, MAX_NAME_LEN) for i, n in enumerate(state_names or ())]
            strings += [(f"cameras[{i}].name", c.name, MAX_CAMERA_NAME_LEN) for i, c in enumerate(cameras)]
            for name, value, limit in strings:
                try:
                    _check_len(name, value, limit)
                except RecordingError as e:
                    raise RecordingError(f"{where}: {e}") from None
            for name, v in (("state_dim", state_dim), ("action_dim", action_dim)):
                if not 1 <= int(v) <= MAX_DIM:
                    raise RecordingError(f"{where}: {name} is {v}, must be in 1..={MAX_DIM}")
            names = [c.name for c in cameras]
            if len(set(names)) != len(names):
                raise RecordingError(f"{where}: duplicate camera names {names}")
            for c in cameras:
                if not _SAFE.fullmatch(c.name):
                    raise RecordingError(
                        f"{where}: bad camera name {c.name!r} (must be non-empty A-Z a-z 0-9 _ -: it becomes "
                        "a topic suffix and a LeRobot feature key)"
                    )
                if c.format not in _images.FORMATS:
                    raise RecordingError(f"{where}: camera {c.name}: format must be png or jpeg, got {c.format!r}")
                for side, v in (("width", c.width), ("height", c.height)):
                    if not 1 <= int(v) <= MAX_IMAGE_SIDE:
                        raise RecordingError(
                            f"{where}: camera {c.name}: {side} is {v}, must be in 1..={MAX_IMAGE_SIDE}"
                        )
            if state_names is not None and len(state_names) not in (0, int(state_dim)):
                raise RecordingError(f"{where}: {len(state_names)} state_names for state_dim {state_dim}")
            if extra_json:
                try:
                    obj = json.loads(extra_json)
                except ValueError as e:
                    raise RecordingError(f"{where}: extra is not JSON: {e}") from e
                if not isinstance(obj, dict):
                    raise RecordingError(f"{where}: extra must be a JSON object")
        for c in cameras:
            self._camera_channel(c.name)
        msg = S.EpisodeEvent(episode_uid=uid)
        st = msg.start
        st.task = task
        st.instruction = instruction
        st.fps = float(fps)
        st.robot_type = robot_type
        st.source = source
        st.policy = policy
        st.expert_kind = expert_kind
        st.operator_id = operator_id
        st.schedule = schedule
        st.state_dim = int(state_dim)
        st.action_dim = int(action_dim)
        for c in cameras:
            st.cameras.add(name=c.name, width=int(c.width), height=int(c.height), format=c.format)
        if state_names:
            st.state_names.extend(list(state_names))
        st.extra_json = extra_json
        self._episode = _Episode(
            uid=uid,
            fps=float(fps),
            state_dim=int(state_dim),
            action_dim=int(action_dim),
            cameras={c.name: c for c in cameras},
            expert_kind=expert_kind,
            pending_start=(self._take_log_time(log_time), msg.SerializeToString()),
        )
        self._episode_uids.add(uid)
        if not self.validate:
            self._write_pending_start()
        return uid

    def _vector(self, name: str, value, dim: int, where: str) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):
            arr = np.asarray(value, dtype=np.float32)
        if not self.validate:
            return arr.reshape(-1)
        if arr.ndim != 1:
            raise RecordingError(f"{where}: {name} must be a 1-d vector, got shape {arr.shape}")
        if arr.shape[0] != dim:
            raise RecordingError(f"{where}: {name} has length {arr.shape[0]}, expected {dim}")
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            i = int(bad[0])
            src = np.asarray(value, dtype=np.float64).reshape(-1)[i]
            what = "NaN" if np.isnan(src) else ("inf" if np.isinf(src) else f"{src!r} (overflows float32)")
            raise RecordingError(f"{where}: {name}[{i}] is {what}")
        return arr

    def step(
        self,
        state,
        action,
        actor: str | int = "policy",
        images: Mapping[str, np.ndarray | bytes] | None = None,
        reward: float = 0.0,
        success: bool = False,
        expert_kind: str = "",
        expert_latency_s: float = 0.0,
        timestamp_s: float | None = None,
        *,
        log_time: int | None = None,
        step_index: int | None = None,
        episode_uid: str | None = None,
    ) -> int:
        """Write one control step: its camera frames, then the `Step`, all with one log_time.

        ``images`` maps camera name -> HxWx3 uint8 RGB array (encoded here) or the bytes of
        an already-encoded PNG/JPEG file. ``timestamp_s`` defaults to step_index / fps.
        ``expert_kind`` defaults to the episode's where the expert acted. Returns the log_time.
        ``log_time``, ``step_index`` and ``episode_uid`` override the recorder's own values
        (for writing malformed files with ``validate=False``)."""
        self._check_open()
        ep = self._episode
        if ep is None and self.validate:
            raise RecordingError(f"{self.path}: step outside an episode (call start_episode first)")
        k = (ep.steps if ep else 0) if step_index is None else int(step_index)
        where = f"{self.path}: episode {ep.uid if ep else '-'}, step {k}"

        if isinstance(actor, str):
            a = S.ACTOR_BY_NAME.get(actor)
            if a is None:
                if self.validate:
                    raise RecordingError(f"{where}: actor must be 'policy' or 'expert', got {actor!r}")
                a = S.ACTOR_UNSPECIFIED
        else:
            a = int(actor)
            if self.validate and a not in (S.ACTOR_POLICY, S.ACTOR_EXPERT):
                raise RecordingError(f"{where}: actor must be ACTOR_POLICY or ACTOR_EXPERT, got {a}")
        if a == S.ACTOR_EXPERT and not expert_kind and ep is not None:
            expert_kind = ep.expert_kind
        state_arr = self._vector("observation_state", state, ep.state_dim if ep else 0, where)
        action_arr = self._vector("action", action, ep.action_dim if ep else 0, where)
        if timestamp_s is None:
            timestamp_s = k / ep.fps if ep else 0.0
        timestamp_s = float(timestamp_s)
        if self.validate:
            if a == S.ACTOR_EXPERT and not expert_kind:
                raise RecordingError(f"{where}: expert_kind is empty for an expert step")
            if a == S.ACTOR_EXPERT:
                try:
                    _check_len("expert_kind", expert_kind, MAX_NAME_LEN)
                except RecordingError as e:
                    raise RecordingError(f"{where}: {e}") from None
            for nm, v in (("reward", reward), ("expert_latency_s", expert_latency_s)):
                fv = float(v)
                if not (math.isfinite(fv) and abs(fv) <= _F32_MAX):
                    raise RecordingError(f"{where}: {nm} is not finite as a float32 ({v!r})")
            if not math.isfinite(timestamp_s):
                raise RecordingError(f"{where}: timestamp_s is not finite ({timestamp_s!r})")
            if float(expert_latency_s) < 0:
                raise RecordingError(f"{where}: expert_latency_s is negative ({expert_latency_s!r})")
            if timestamp_s <= ep.last_timestamp_s:
                raise RecordingError(
                    f"{where}: timestamp_s {timestamp_s} is not greater than the previous step's "
                    f"({ep.last_timestamp_s})"
                )

        # frames
        frames: list[tuple[int, str, str, bytes]] = []
        images = dict(images or {})
        if self.validate and ep is not None:
            missing = [n for n in ep.cameras if n not in images]
            extra = [n for n in images if n not in ep.cameras]
            if missing:
                raise RecordingError(f"{where}: camera frame missing for {missing}")
            if extra:
                raise RecordingError(f"{where}: image for unknown camera(s) {extra} (not in the start event)")
        for name, img in images.items():
            spec = ep.cameras.get(name) if ep else None
            fmt = spec.format if spec else "png"
            if isinstance(img, (bytes, bytearray, memoryview)):
                data = bytes(img)
                if self.validate and spec is not None:
                    got = _images.sniff_format(data)
                    if got != fmt:
                        raise RecordingError(f"{where}: camera {name}: bytes are not a {fmt} file")
                    size = _images.image_size(data)
                    if size != (spec.width, spec.height):
                        raise RecordingError(
                            f"{where}: camera {name}: image is {size}, expected {(spec.width, spec.height)}"
                        )
            else:
                arr = np.asarray(img)
                if self.validate and spec is not None:
                    if arr.dtype != np.uint8 or arr.shape != (spec.height, spec.width, 3):
                        raise RecordingError(
                            f"{where}: camera {name}: expected a {spec.height}x{spec.width}x3 uint8 array, "
                            f"got {arr.shape} {arr.dtype}"
                        )
                data = _images.encode(arr, fmt, png_compression=self.png_compression, jpeg_quality=self.jpeg_quality)
            frames.append((self._camera_channel(name), name, fmt, data))

        self._write_pending_start()
        lt = self._take_log_time(log_time)
        for cid, name, fmt, data in frames:
            im = self._image_cls(frame_id=name, data=data, format=fmt)
            im.timestamp.FromNanoseconds(lt)
            self._add(cid, lt, im.SerializeToString())
            if ep is not None:
                ep.image_bytes += len(data)

        msg = S.Step(
            episode_uid=(ep.uid if ep else "") if episode_uid is None else episode_uid,
            step_index=k,
            timestamp_s=timestamp_s,
            actor=a,
            expert_kind=expert_kind if a == S.ACTOR_EXPERT or not self.validate else "",
            expert_latency_s=float(expert_latency_s),
            reward=float(reward),
            success=bool(success),
        )
        msg.observation_state.extend(state_arr.tolist())
        msg.action.extend(action_arr.tolist())
        self._add(self._step_channel, lt, msg.SerializeToString())
        if ep is not None:
            ep.steps += 1
            if a == S.ACTOR_EXPERT:
                ep.expert_steps += 1
            if success and ep.first_success_step is None:
                ep.first_success_step = k
            ep.last_timestamp_s = max(ep.last_timestamp_s, timestamp_s)
        return lt

    def end_episode(
        self,
        success: bool | None = None,
        reason: str = "",
        *,
        steps: int | None = None,
        expert_steps: int | None = None,
        log_time: int | None = None,
    ) -> EpisodeSummary:
        """Write the end event and flush the chunk to disk.

        ``success`` defaults to whether some step was recorded with ``success=True``; the
        reader requires exactly that (``success_mismatch``), so a value that contradicts the
        steps is refused, as is an episode without steps (``empty_episode``; drop it with
        `abort_episode`). ``reason`` defaults to ``"success"`` / ``"ended"`` (at most 1024
        bytes). The counts come from the recorder unless overridden, which needs
        ``validate=False`` when they disagree."""
        self._check_open()
        ep = self._episode
        if ep is None and self.validate:
            raise RecordingError(f"{self.path}: end_episode without an open episode")
        tracked = ep is not None and ep.first_success_step is not None
        success = tracked if success is None else bool(success)
        n = (ep.steps if ep else 0) if steps is None else int(steps)
        ne = (ep.expert_steps if ep else 0) if expert_steps is None else int(expert_steps)
        if not reason:
            reason = "success" if success else "ended"
        if self.validate:
            where = f"{self.path}: episode {ep.uid}"
            if ep.steps == 0:
                raise RecordingError(
                    f"{where}: end_episode with no steps: an episode needs at least one (ingest refuses "
                    "empty_episode); abort_episode() drops it"
                )
            if n != ep.steps or ne != ep.expert_steps:
                raise RecordingError(
                    f"{where}: end counts ({n}, {ne}) disagree with the steps recorded ({ep.steps}, {ep.expert_steps})"
                )
            if success != tracked:
                why = (
                    f"step {ep.first_success_step} was recorded with success=True"
                    if tracked
                    else "no step was recorded with success=True"
                )
                raise RecordingError(
                    f"{where}: end success={success}, but {why} (the end's success must be true exactly when "
                    "some step succeeded; leave success out to write the steps' value)"
                )
            try:
                _check_len("reason", reason, MAX_REASON_LEN)
            except RecordingError as e:
                raise RecordingError(f"{where}: {e}") from None
        return self._write_end(success, reason, n, ne, log_time)

    def _write_end(self, success: bool, reason: str, n: int, ne: int, log_time: int | None) -> EpisodeSummary:
        ep = self._episode
        self._write_pending_start()
        uid = ep.uid if ep else ""
        msg = S.EpisodeEvent(episode_uid=uid)
        msg.end.success = success
        msg.end.steps = n
        msg.end.expert_steps = ne
        msg.end.reason = reason
        self._add(self._episode_channel, self._take_log_time(log_time), msg.SerializeToString())
        self._episode = None
        self.episodes_written += 1
        self.flush()
        return EpisodeSummary(uid, n, ne, success, reason)

    def abort_episode(self, reason: str = "aborted") -> EpisodeSummary | None:
        """End the open episode early with ``reason`` (cut to 1024 bytes); its success is
        whether some step succeeded. Returns None when no episode is open, and when the open
        one has no step yet: it is then dropped, nothing of it having been written (an
        episode without steps is refused at ingest). Its uid may then be used again."""
        ep = self._episode
        if ep is None:
            return None
        if ep.steps == 0 and ep.pending_start is not None:
            self._episode = None
            self._episode_uids.discard(ep.uid)
            return None
        self._check_open()
        reason = reason.encode()[:MAX_REASON_LEN].decode(errors="ignore") or "aborted"
        return self._write_end(ep.first_success_step is not None, reason, ep.steps, ep.expert_steps, None)

    def close(self) -> None:
        """End an open episode (`abort_episode` with ``reason="aborted"``, unless
        ``end_open_episode_on_close`` is False), write the summary section and close the file.
        An open episode without steps is dropped, with a warning. Idempotent."""
        if self._closed:
            return
        try:
            ep = self._episode
            if ep is not None and ep.steps == 0 and ep.pending_start is not None:
                self._episode = None
                warnings.warn(
                    f"{self.path}: episode {ep.uid} was still open without steps at close; it is dropped "
                    "(an episode without steps is refused at ingest)",
                    RuntimeWarning,
                    stacklevel=2,
                )
            elif ep is not None and self.end_open_episode_on_close:
                self.abort_episode("aborted")
            self._writer.finish()
            self._flush_to_os()
        finally:
            self._closed = True
            self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __del__(self) -> None:  # pragma: no cover - best effort only
        try:
            if not self._closed:
                self._file.close()
        except Exception:
            pass


__all__ = ["CameraSpec", "EpisodeSummary", "PROFILE", "Recorder", "RecordingError", "check_fps", "check_uid"]
