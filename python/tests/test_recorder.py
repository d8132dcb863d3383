"""collab.record.Recorder: round trip through the official mcap reader, validation, and
deliberately malformed output (validate=False / write_raw) for the ingest tests."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from collab import _core
from collab.record import CameraSpec, Recorder, RecordingError, read_recording
from collab.record import images as I
from collab.record import schema as S

CAM = [CameraSpec("main", 16, 12, "png")]


def _start(rec, **kw):
    args = dict(
        task="pick-place-v3",
        instruction="pick up the puck and place it at the goal",
        fps=80.0,
        robot_type="sawyer",
        source="sim/metaworld",
        policy="noisy-scripted@std1-drop0",
        expert_kind="scripted",
        operator_id="op-1",
        schedule="fixed-interval:4",
        state_dim=5,
        action_dim=4,
        cameras=CAM,
        state_names=[f"s{i}" for i in range(5)],
        extra={"variant": 3},
    )
    args.update(kw)
    return rec.start_episode(**args)


def _frame(k: int, h: int = 12, w: int = 16) -> np.ndarray:
    rng = np.random.default_rng(k)
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def _write_session(path, n_episodes=3, n_steps=11):
    written = []
    with Recorder(path, recording_uid="r" * 32) as rec:
        for e in range(n_episodes):
            uid = _start(rec)
            steps = []
            for k in range(n_steps):
                actor = "expert" if k % 5 == 4 else "policy"
                state = np.arange(5, dtype=np.float64) * (k + 1) + e
                action = np.array([0.1 * k, -0.5, 0.25, 1.0])
                img = _frame(100 * e + k)
                lt = rec.step(state, action, actor=actor, images={"main": img}, reward=float(k),
                              success=k == n_steps - 1,
                              expert_latency_s=0.5 if actor == "expert" else 0.0)
                steps.append((lt, state, action, actor, img))
            summary = rec.end_episode(success=True, reason="success")
            assert (summary.steps, summary.expert_steps) == (n_steps, n_steps // 5)
            written.append((uid, steps))
    return written


def test_round_trip_with_the_official_mcap_reader(tmp_path):
    path = tmp_path / "s.mcap"
    written = _write_session(path)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "collab.v1" and header.library.startswith("collab-record ")
        summary = reader.get_summary()
        # two chunks per episode: the start event's (closed at once, so a cut file names the
        # open episode) and the steps' (closed at the end)
        assert summary.statistics.chunk_count == 6
        assert {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()} == {
            "/collab/episode": "collab.v1.EpisodeEvent",
            "/collab/step": "collab.v1.Step",
            "/camera/main": "foxglove.CompressedImage",
        }
        for c in summary.channels.values():
            assert c.message_encoding == "protobuf" and summary.schemas[c.schema_id].encoding == "protobuf"
        (meta,) = [m for m in reader.iter_metadata() if m.name == "collab"]
        assert meta.metadata["schema_version"] == "collab.v1" and meta.metadata["recording_uid"] == "r" * 32
        assert meta.metadata["created_at"].endswith("Z")
        msgs = list(reader.iter_decoded_messages(log_time_order=False))

    # file order: start, (image, step)*, end per episode
    topics = [ch.topic for _, ch, _, _ in msgs]
    per_ep = ["/collab/episode"] + ["/camera/main", "/collab/step"] * 11 + ["/collab/episode"]
    assert topics == per_ep * 3
    log_times = [m.log_time for _, _, m, _ in msgs]
    # strictly increasing except that each image shares its step's log_time
    for (_, ch_a, a, _), (_, ch_b, b, _) in itertools.pairwise(msgs):
        if ch_a.topic == "/camera/main":
            assert b.log_time == a.log_time and ch_b.topic == "/collab/step"
        else:
            assert b.log_time > a.log_time
    assert len(log_times) == 3 * 24

    i = 0
    for uid, steps in written:
        _, _, _, start = msgs[i]
        assert start.episode_uid == uid and start.WhichOneof("event") == "start"
        st = start.start
        assert (st.task, st.fps, st.schedule, st.state_dim, st.action_dim) == (
            "pick-place-v3", 80.0, "fixed-interval:4", 5, 4)
        assert [(c.name, c.width, c.height, c.format) for c in st.cameras] == [("main", 16, 12, "png")]
        assert list(st.state_names) == [f"s{i}" for i in range(5)] and st.extra_json == '{"variant":3}'
        assert st.policy == "noisy-scripted@std1-drop0" and st.operator_id == "op-1"
        i += 1
        for k, (lt, state, action, actor, img) in enumerate(steps):
            _, _, m_img, im = msgs[i]
            _, _, m_step, step = msgs[i + 1]
            i += 2
            assert m_img.log_time == m_step.log_time == lt
            assert im.frame_id == "main" and im.format == "png"
            assert im.timestamp.ToNanoseconds() == lt
            assert np.array_equal(I.decode(im.data), img)  # PNG is lossless
            assert step.episode_uid == uid and step.step_index == k
            assert math.isclose(step.timestamp_s, k / 80.0)
            assert np.array_equal(np.asarray(step.observation_state, np.float32), state.astype(np.float32))
            assert np.array_equal(np.asarray(step.action, np.float32), action.astype(np.float32))
            assert step.actor == (S.ACTOR_EXPERT if actor == "expert" else S.ACTOR_POLICY)
            assert step.expert_kind == ("scripted" if actor == "expert" else "")
            assert step.expert_latency_s == (0.5 if actor == "expert" else 0.0)
            assert step.reward == float(k) and step.success == (k == 10)
        _, _, _, end = msgs[i]
        i += 1
        assert end.episode_uid == uid and end.WhichOneof("event") == "end"
        assert (end.end.success, end.end.steps, end.end.expert_steps, end.end.reason) == (True, 11, 2, "success")

    rec = read_recording(path)  # our lenient reader agrees
    assert not rec.truncated and rec.recording_uid == "r" * 32
    assert [e.uid for e in rec.episodes] == [u for u, _ in written]
    assert all(len(e.steps) == 11 and e.complete and e.steps[0].images["main"] for e in rec.episodes)


def test_encoded_bytes_pass_through_and_jpeg(tmp_path):
    png = I.encode_png(_frame(1))
    jpg = I.encode_jpeg(_frame(2, 20, 30))
    assert I.image_size(png) == (16, 12) and I.image_size(jpg) == (30, 20)
    path = tmp_path / "b.mcap"
    with Recorder(path) as rec:
        _start(rec, cameras=[CameraSpec("main", 16, 12, "png"), CameraSpec("wrist", 30, 20, "jpeg")])
        rec.step(np.zeros(5), np.zeros(4), images={"main": png, "wrist": jpg})
        rec.step(np.zeros(5), np.zeros(4), images={"main": _frame(3), "wrist": _frame(4, 20, 30)})
        rec.end_episode(success=False, reason="max_steps")
    (ep,) = read_recording(path).episodes
    assert ep.steps[0].images == {"main": png, "wrist": jpg}
    assert I.sniff_format(ep.steps[1].images["wrist"]) == "jpeg"
    assert I.decode(ep.steps[1].images["wrist"]).shape == (20, 30, 3)


@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(state=np.zeros(6)), r"observation_state has length 6, expected 5"),
        (dict(action=np.zeros(3)), r"action has length 3, expected 4"),
        (dict(state=[0, 0, float("nan"), 0, 0]), r"observation_state\[2\] is NaN"),
        (dict(action=[0, float("inf"), 0, 0]), r"action\[1\] is inf"),
        (dict(state=[0, 0, 0, 0, 1e300]), r"observation_state\[4\] is .*overflows float32"),
        (dict(actor="robot"), r"actor must be 'policy' or 'expert'"),
        (dict(images={}), r"camera frame missing for \['main'\]"),
        (dict(images={"main": _frame(0), "side": _frame(0)}), r"unknown camera"),
        (dict(images={"main": np.zeros((12, 16), np.uint8)}), r"expected a 12x16x3 uint8 array"),
        (dict(images={"main": b"not an image"}), r"bytes are not a png file"),
        (dict(images={"main": I.encode_png(_frame(0, 8, 8))}), r"image is \(8, 8\), expected \(16, 12\)"),
        (dict(reward=float("nan")), r"reward is not finite"),
        (dict(expert_latency_s=-1.0), r"expert_latency_s is negative"),
        (dict(timestamp_s=-1.0), r"timestamp_s .* not greater"),
    ],
)
def test_step_validation(tmp_path, bad, match):
    with Recorder(tmp_path / "v.mcap") as rec:
        _start(rec)
        rec.step(np.zeros(5), np.zeros(4), images={"main": _frame(0)})
        kw = dict(state=np.zeros(5), action=np.zeros(4), images={"main": _frame(1)})
        kw.update(bad)
        with pytest.raises(RecordingError, match=match):
            rec.step(**kw)
        # nothing half-written: the episode still ends cleanly with 1 step
        assert rec.end_episode(success=False, reason="x").steps == 1
    assert len(read_recording(tmp_path / "v.mcap").episodes[0].steps) == 1


def test_episode_validation(tmp_path):
    with Recorder(tmp_path / "e.mcap") as rec:
        with pytest.raises(RecordingError, match="step outside an episode"):
            rec.step(np.zeros(5), np.zeros(4))
        with pytest.raises(RecordingError, match="without an open episode"):
            rec.end_episode()
        with pytest.raises(RecordingError, match="fps must be"):
            _start(rec, fps=0.0)
        with pytest.raises(RecordingError, match="format must be png or jpeg"):
            _start(rec, cameras=[CameraSpec("main", 4, 4, "bmp")])
        with pytest.raises(RecordingError, match="state_names"):
            _start(rec, state_names=["a"])
        with pytest.raises(RecordingError, match="extra must be a JSON object"):
            _start(rec, extra="[1, 2]")
        uid = _start(rec)
        with pytest.raises(RecordingError, match="still open"):
            _start(rec)
        rec.step(np.zeros(5), np.zeros(4), images={"main": _frame(0)})
        with pytest.raises(RecordingError, match="end counts"):
            rec.end_episode(steps=3)
        rec.end_episode()
        with pytest.raises(RecordingError, match="duplicate episode uid"):
            _start(rec, episode_uid=uid)
        with pytest.raises(RecordingError, match="log_time .* not greater"):
            _start(rec, log_time=1)


def test_expert_step_defaults_its_kind_and_log_time_is_strictly_increasing(tmp_path):
    with Recorder(tmp_path / "k.mcap") as rec:
        _start(rec, cameras=[])
        lts = [rec.step(np.zeros(5), np.zeros(4), actor="expert") for _ in range(200)]
        rec.end_episode()
    assert all(b > a for a, b in itertools.pairwise(lts))
    (ep,) = read_recording(tmp_path / "k.mcap").episodes
    assert {s.msg.expert_kind for s in ep.steps} == {"scripted"} and ep.expert_steps == 200


def test_close_ends_an_open_episode_as_aborted(tmp_path):
    with pytest.raises(ZeroDivisionError, match="division by zero"):
        with Recorder(tmp_path / "a.mcap") as rec:
            _start(rec, cameras=[])
            rec.step(np.zeros(5), np.zeros(4))
            _ = 1 / 0
    (ep,) = read_recording(tmp_path / "a.mcap").episodes
    assert ep.complete and not ep.end.success and ep.end.reason == "aborted" and ep.end.steps == 1


def test_malformed_content_on_purpose(tmp_path):
    """What the ingest bad-input tests need: every kind is writable with validate=False."""
    path = tmp_path / "bad.mcap"
    with Recorder(path, validate=False, end_open_episode_on_close=False) as rec:
        _start(rec)
        rec.step(np.zeros(6), np.zeros(3), images={"main": _frame(0)})  # wrong lengths
        rec.step([float("nan")] * 5, [float("inf")] * 4, images={"main": b"garbage"})  # NaN/inf, no decode
        rec.step(np.zeros(5), np.zeros(4), images={"main": _frame(1)}, timestamp_s=0.0)  # timestamp repeats
        lt = rec.step(np.zeros(5), np.zeros(4), images={})  # camera frame missing
        rec.step(np.zeros(5), np.zeros(4), images={"main": _frame(2)}, log_time=lt - 10)  # log_time goes back
        rec.step(np.zeros(5), np.zeros(4), images={"main": _frame(3)}, step_index=9, actor="robot")  # gap, bad actor
        rec.end_episode(success=True, steps=99, expert_steps=7)  # counts disagree
        rec.step(np.zeros(5), np.zeros(4))  # step outside an episode
        _start(rec)  # never ended: missing episode end
        rec.write_raw("/collab/step", "collab.v1.Bogus", b"\x01\x02")  # unknown schema (empty schema data)
        rec.write_raw("/collab/step", "collab.v1.Step", b"\xff\xff\xff", message_encoding="json")  # unknown encoding
        rec.write_raw("/collab/step", "collab.v1.Step", b"\xff\xff\xff")  # does not decode
        rec.write_raw("/camera/main", "foxglove.CompressedImage", b"", schema_encoding="jsonschema",
                      schema_data=b"{}")  # unknown schema encoding
    with open(path, "rb") as f:  # still a well-formed MCAP file
        reader = make_reader(f)
        summary = reader.get_summary()
        chans = {(c.topic, summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding, c.message_encoding)
                 for c in summary.channels.values()}
        assert ("/collab/step", "collab.v1.Bogus", "protobuf", "protobuf") in chans
        assert ("/collab/step", "collab.v1.Step", "protobuf", "json") in chans
        assert ("/camera/main", "foxglove.CompressedImage", "jsonschema", "protobuf") in chans
        n = sum(1 for _ in reader.iter_messages(log_time_order=False))
    assert n == 3 + 5 + 7 + 4  # events, images, steps, raw
    rec = read_recording(path)
    first, second = rec.episodes
    assert [len(s.msg.observation_state) for s in first.steps][:2] == [6, 5]
    assert math.isnan(first.steps[1].msg.observation_state[0])
    assert first.steps[1].images["main"] == b"garbage"
    assert first.steps[3].images == {} and first.steps[5].msg.step_index == 9
    assert first.steps[5].msg.actor == S.ACTOR_UNSPECIFIED
    assert first.end.steps == 99 and second.end is None
    assert [b[0] for b in rec.bad_messages] == ["/collab/step"]  # the one that does not decode


def test_png_frames_go_through_the_native_encoder_and_round_trip_exactly(tmp_path, monkeypatch):
    """The recorder's default PNG path is `collab._core.encode_png` (timings are in bench/)."""
    from collab import _core

    assert I._native_png() is _core.encode_png
    img = _frame(7, 48, 64)  # not square: a width/height swap would not round trip
    native = _core.encode_png(img.tobytes(), 64, 48)
    data = I.encode_png(img)
    assert data == native  # byte for byte what the native encoder makes...
    import cv2

    ok, libpng = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok and libpng.tobytes() != native  # ...which the other encoder does not
    assert np.array_equal(I.decode(data), img)  # pixel-exact, decoded by another library

    calls = []

    def spy(raw, w, h):
        calls.append((w, h))
        return _core.encode_png(raw, w, h)

    monkeypatch.setattr(I, "_NATIVE_PNG", spy)
    with Recorder(tmp_path / "p.mcap") as rec:
        _start(rec, cameras=[CameraSpec("main", 64, 48, "png")])
        frames = [_frame(k, 48, 64) for k in range(3)]
        for f in frames:
            rec.step(np.zeros(5), np.zeros(4), images={"main": f})
        rec.end_episode()
    assert calls == [(64, 48)] * 3
    (ep,) = read_recording(tmp_path / "p.mcap").episodes
    for step, f in zip(ep.steps, frames, strict=True):
        assert np.array_equal(I.decode(step.images["main"]), f)


# ------------------------------------------------------------------ the reader's rules, at record time
# Each rule the Rust reader applies (docs/recording-format.md) is refused when written, with
# the field named; a file the recorder accepts is one the reader accepts.


def _one_step(rec, success=False, **kw):
    return rec.step(np.zeros(5), np.zeros(4), images={"main": _frame(0)}, success=success, **kw)


@pytest.mark.parametrize(
    "uid, why",
    [
        ("../../etc/x", "has characters other than A-Z a-z 0-9 _ -"),
        ("a/b", "has characters other than A-Z a-z 0-9 _ -"),
        ("a.b", "has characters other than A-Z a-z 0-9 _ -"),
        ("with space", "has characters other than A-Z a-z 0-9 _ -"),
        ("tab\t", "has characters other than A-Z a-z 0-9 _ -"),
        ("é", "has characters other than A-Z a-z 0-9 _ -"),
        ("x" * 65, r"is 65 bytes long \(at most 64\)"),
        ("", "is empty"),
    ],
)
def test_uids_must_be_safe(tmp_path, uid, why):
    rule = r"\(a uid must match \^\[A-Za-z0-9_-\]\{1,64\}\$\)"
    named = re.escape(repr(uid))
    with Recorder(tmp_path / "e.mcap") as rec:
        with pytest.raises(RecordingError, match=rf"start_episode: episode_uid {named} {why} {rule}"):
            _start(rec, episode_uid=uid)
        assert not rec.in_episode
    if uid:  # an empty recording_uid means "make one"
        with pytest.raises(RecordingError, match=rf"r\.mcap: recording_uid {named} {why} {rule}"):
            Recorder(tmp_path / "r.mcap", recording_uid=uid)
        assert not (tmp_path / "r.mcap").exists()  # refused before the file is made


def test_longest_uids_and_the_alphabet_pass(tmp_path):
    ruid, euid = "R" * 64, "aZ09_-" + "x" * 58
    with Recorder(tmp_path / "ok.mcap", recording_uid=ruid) as rec:
        _start(rec, episode_uid=euid)
        _one_step(rec)
        rec.end_episode()
    summary = _core.read_recording(tmp_path / "ok.mcap")
    assert summary["recording_uid"] == ruid and [e["uid"] for e in summary["episodes"]] == [euid]


@pytest.mark.parametrize("fps", [12.5, 0, 0.5, -80, 10001, 1e9, float("nan"), float("inf"), True, "80"])
def test_fps_must_be_a_whole_number_in_range(tmp_path, fps):
    with Recorder(tmp_path / "f.mcap") as rec:
        with pytest.raises(
            RecordingError, match=rf"fps must be a whole number in 1\.\.=10000 .*, got {re.escape(repr(fps))}"
        ):
            _start(rec, fps=fps)


@pytest.mark.parametrize("fps", [1, 80, 80.0, 10000])
def test_whole_fps_pass(tmp_path, fps):
    with Recorder(tmp_path / "f.mcap") as rec:
        _start(rec, fps=fps)
        _one_step(rec)
        rec.end_episode()
    (ep,) = _core.read_recording(tmp_path / "f.mcap")["episodes"]
    assert ep["fps"] == float(fps)


LIMITS = [  # (start_episode keyword, field named in the message, limit in bytes)
    ("task", "task", 256),
    ("instruction", "instruction", 4096),
    ("robot_type", "robot_type", 256),
    ("source", "source", 256),
    ("policy", "policy", 256),
    ("expert_kind", "expert_kind", 256),
    ("operator_id", "operator_id", 256),
    ("schedule", "schedule", 256),
]


@pytest.mark.parametrize("kw, field, limit", LIMITS, ids=[f for _, f, _ in LIMITS])
def test_start_strings_have_the_readers_limits(tmp_path, kw, field, limit):
    with Recorder(tmp_path / "s.mcap") as rec:
        too_long = rf"start_episode: {field} is {limit + 1} bytes long \(at most {limit}\)"
        with pytest.raises(RecordingError, match=too_long):
            _start(rec, **{kw: "x" * (limit + 1)})
        # bytes of UTF-8, not characters: "é" is two
        with pytest.raises(RecordingError, match=rf"{field} is {limit + 2} bytes long"):
            _start(rec, **{kw: "é" * (limit // 2 + 1)})
        _start(rec, **{kw: "é" * (limit // 2)})  # exactly at the limit: accepted, here and by the reader
        _one_step(rec)
        rec.end_episode()
    _core.read_recording(tmp_path / "s.mcap")


def test_other_strings_have_the_readers_limits(tmp_path):
    with Recorder(tmp_path / "o.mcap") as rec:
        with pytest.raises(RecordingError, match=r"state_names\[3\] is 257 bytes long \(at most 256\)"):
            _start(rec, state_names=["a", "b", "c", "x" * 257, "e"])
        with pytest.raises(RecordingError, match=r"cameras\[1\]\.name is 65 bytes long \(at most 64\)"):
            _start(rec, cameras=[CameraSpec("main", 16, 12), CameraSpec("w" * 65, 16, 12)])
        with pytest.raises(RecordingError, match=r"extra_json is 65544 bytes long \(at most 65536\)"):
            _start(rec, extra={"k": "x" * 65536})
        longest_extra = '{"k":"' + "x" * (65536 - 8) + '"}'
        _start(rec, state_names=["x" * 256] * 5, cameras=[CameraSpec("m" * 64, 16, 12)], extra=longest_extra)
        with pytest.raises(RecordingError, match=r"step 0: expert_kind is 257 bytes long \(at most 256\)"):
            rec.step(np.zeros(5), np.zeros(4), actor="expert", expert_kind="k" * 257, images={"m" * 64: _frame(0)})
        rec.step(np.zeros(5), np.zeros(4), actor="expert", expert_kind="k" * 256, images={"m" * 64: _frame(0)})
        with pytest.raises(RecordingError, match=r"reason is 1025 bytes long \(at most 1024\)"):
            rec.end_episode(reason="r" * 1025)
        rec.end_episode(reason="r" * 1024)
        _start(rec, cameras=[])
        rec.step(np.zeros(5), np.zeros(4))
        assert rec.abort_episode("a" * 2000).reason == "a" * 1024  # an abort cuts its reason, never raises
    _core.read_recording(tmp_path / "o.mcap")


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(cameras=[CameraSpec("a.b", 16, 12)]), r"bad camera name 'a\.b'"),
        (dict(cameras=[CameraSpec("a b", 16, 12)]), r"bad camera name 'a b'"),
        (dict(cameras=[CameraSpec("", 16, 12)]), r"bad camera name ''"),
        (dict(cameras=[CameraSpec("main", 16385, 12)]), r"camera main: width is 16385, must be in 1\.\.=16384"),
        (dict(cameras=[CameraSpec("main", 16, 0)]), r"camera main: height is 0, must be in 1\.\.=16384"),
        (dict(state_dim=0, state_names=None), r"state_dim is 0, must be in 1\.\.=65536"),
        (dict(action_dim=65537), r"action_dim is 65537, must be in 1\.\.=65536"),
    ],
)
def test_start_shapes_have_the_readers_limits(tmp_path, kw, match):
    with Recorder(tmp_path / "d.mcap") as rec:
        with pytest.raises(RecordingError, match=match):
            _start(rec, **kw)


def test_an_episode_without_steps_is_refused_or_dropped(tmp_path):
    path = tmp_path / "z.mcap"
    with Recorder(path) as rec:
        kept = _start(rec)
        _one_step(rec)
        rec.end_episode()
        dropped = _start(rec)
        with pytest.raises(RecordingError, match=rf"episode {dropped}: end_episode with no steps: .*empty_episode"):
            rec.end_episode()
        assert rec.in_episode and rec.episode_uid == dropped  # still open: a step may follow
        assert rec.abort_episode("aborted") is None  # dropped: nothing of it was written
        assert not rec.in_episode
        _start(rec, episode_uid=dropped)  # its uid is free again
        with pytest.warns(RuntimeWarning, match=rf"episode {dropped} was still open without steps at close; .*dropped"):
            rec.close()
    summary = _core.read_recording(path)
    assert [e["uid"] for e in summary["episodes"]] == [kept] and summary["truncated"] is None
    assert [e.uid for e in read_recording(path).episodes] == [kept]  # no start event of the dropped one either


def test_end_success_is_whether_some_step_succeeded(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path) as rec:
        none = _start(rec)
        _one_step(rec)
        assert not rec.episode_success
        with pytest.raises(RecordingError, match=rf"episode {none}: end success=True, but no step was recorded with "
                                                 r"success=True \(the end's success must be true exactly when"):
            rec.end_episode(success=True, reason="success")
        assert rec.end_episode().success is False  # the default is the steps' value

        dropped_again = _start(rec)  # success on step 1, then the flag drops (stop_on_success=False)
        for k in range(4):
            _one_step(rec, success=k == 1)
        assert rec.episode_success
        with pytest.raises(RecordingError, match=rf"episode {dropped_again}: end success=False, but step 1 was "
                                                 r"recorded with success=True"):
            rec.end_episode(success=False, reason="max_steps")
        summary = rec.end_episode(reason="max_steps")
        assert (summary.success, summary.reason) == (True, "max_steps")

        last = _start(rec)
        _one_step(rec)
        _one_step(rec, success=True)
        assert rec.end_episode(success=True).reason == "success"

        aborted = _start(rec)
        _one_step(rec, success=True)
        _one_step(rec)
        assert rec.abort_episode("aborted: RuntimeError").success is True  # an abort keeps the recorded success
    eps = {e["uid"]: e for e in _core.read_recording(path)["episodes"]}  # the reader agrees with every end
    assert [eps[u]["success"] for u in (none, dropped_again, last, aborted)] == [False, True, True, True]
    assert eps[aborted]["end_reason"] == "aborted: RuntimeError"


def _written_unvalidated(path, start=None, step_success=(False,), end=None):
    with Recorder(path, validate=False) as rec:
        _start(rec, **(start or {}))
        for ok in step_success:
            _one_step(rec, success=ok)
        rec.end_episode(**(end or {}))


@pytest.mark.parametrize(
    "case, kind, recorder_match",
    [
        (dict(start=dict(fps=12.5)), "bad_fps", "fps must be a whole number"),
        (dict(start=dict(episode_uid="a/b")), "invalid_uid", "episode_uid 'a/b' has characters"),
        (dict(start=dict(task="t" * 257)), "too_long", "task is 257 bytes long"),
        (dict(start=dict(instruction="i" * 4097)), "too_long", "instruction is 4097 bytes long"),
        (dict(step_success=()), "empty_episode", "end_episode with no steps"),
        (dict(end=dict(success=True)), "success_mismatch", "end success=True, but no step"),
        (dict(step_success=(True, False), end=dict(success=False)), "success_mismatch", "success=False, but step 0"),
        (dict(end=dict(reason="r" * 1025)), "too_long", "reason is 1025 bytes long"),
    ],
)
def test_what_the_recorder_refuses_the_reader_refuses(tmp_path, case, kind, recorder_match):
    """The same input written with validate=False is rejected by the Rust reader with the
    matching kind: the two sets of rules agree."""
    path = tmp_path / "bad.mcap"
    _written_unvalidated(path, **case)
    with pytest.raises(_core.IngestError, match=r"bad\.mcap") as err:
        _core.read_recording(path)
    assert err.value.kind == kind
    with Recorder(tmp_path / "checked.mcap") as rec:
        with pytest.raises(RecordingError, match=recorder_match):
            _start(rec, **case.get("start", {}))
            for ok in case.get("step_success", (False,)):
                _one_step(rec, success=ok)
            rec.end_episode(**case.get("end", {}))
        rec.abort_episode()  # what was refused stays open (or was never opened)
