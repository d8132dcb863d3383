"""collab.record.Recorder: round trip through the official mcap reader, validation, and
deliberately malformed output (validate=False / write_raw) for the ingest tests."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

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
        assert summary.statistics.chunk_count == 3  # one chunk per episode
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
