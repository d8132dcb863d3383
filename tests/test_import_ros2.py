"""ROS 2 MCAP files (written with the official mcap_ros2 writer) imported with
`collab-data import --mapping`, loaded back with LeRobot's own loader: every frame's state,
action, actor and pixels is the sample the alignment rule picks, computed here in plain numpy
from the messages written; the same file again adds nothing; files that do not fit the mapping
are quarantined with a located reason while good ones land; stale ticks are dropped and
counted, never filled in; a ROS 2 file and a collab.v1 recording share a dataset exactly when
their features agree."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import ros2_fixtures as F
from conftest import collab_data, collab_data_json, tree_digest

FPS = 10
LIMIT_S = 0.1
SEED = 20261224


# ---------------------------------------------------------------------------------------------
# helpers


def write_mapping(path: Path, **kw) -> Path:
    path.write_text(F.mapping_toml(**kw))
    return path


def run_import(*inputs: Path, mapping: Path, dataset: Path) -> tuple[int, dict, str]:
    """`collab-data import ... --json`: (exit code, the Report, stderr)."""
    proc = collab_data("import", *inputs, "--mapping", mapping, "--dataset", dataset, "--json", check=False)
    assert proc.returncode in (0, 1), f"exit {proc.returncode}:\n{proc.stderr}"
    return proc.returncode, json.loads(proc.stdout), proc.stderr


def bag(tmp_path: Path, name: str, seed: int = SEED, skip=(), retype=None, **scene_kw) -> tuple[Path, F.Scene]:
    """A ROS 2 recording of a fresh scene, in `tmp_path/in/` (`skip`, `retype`: see write_scene)."""
    rng = np.random.default_rng(seed)
    scene = F.make_scene(rng, **scene_kw)
    folder = tmp_path / "in"
    folder.mkdir(exist_ok=True)
    return F.write_scene(folder / name, scene, rng, skip=skip, retype=retype), scene


def load_lerobot(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/ros2", root=root)


def roles(cameras=("front", "wrist")) -> dict[str, str]:
    return {r: t for r, t in F.ROLE_TOPICS.items() if not r.startswith("camera.") or r[7:] in cameras}


def expected_frames(scene: F.Scene, exp: F.Expected, names=F.MAPPED_JOINTS, cameras=("front", "wrist")) -> dict:
    """The dataset columns of the kept ticks, from the messages written."""
    cols = [F.JOINTS.index(n) for n in names]
    out = {
        "observation.state": scene[F.STATE_TOPIC].values[exp.kept_pick("state[0]")][:, cols].astype(np.float32),
        "action": scene[F.ACTION_TOPIC].values[exp.kept_pick("action[0]")].astype(np.float32),
        "actor": (scene[F.ACTOR_TOPIC].values[exp.kept_pick("actor"), 0] != 0).astype(np.int64),
        "recorded_timestamp_s": (exp.ticks[exp.kept] - exp.ticks[0]) / 1e9,
    }
    topics = {"front": F.FRONT_TOPIC, "wrist": F.WRIST_TOPIC}
    for c in cameras:
        frames = scene[topics[c]].frames
        out[f"observation.images.{c}"] = np.stack([frames[j] for j in exp.kept_pick(f"camera.{c}")])
    return out


def assert_frames(ds, expected: dict, episode_index: int, start: int) -> None:
    """Frames start.. of the LeRobot dataset are exactly `expected`, one by one."""
    n = len(expected["action"])
    cams = [k for k in expected if k.startswith("observation.images.")]
    for k in range(n):
        item = ds[start + k]
        at = f"episode {episode_index} frame {k}"
        assert int(item["episode_index"]) == episode_index, at
        assert int(item["frame_index"]) == k, at
        np.testing.assert_array_equal(item["observation.state"].numpy(), expected["observation.state"][k], at)
        np.testing.assert_array_equal(item["action"].numpy(), expected["action"][k], at)
        assert int(item["actor"]) == expected["actor"][k], at
        assert bool(item["intervention"]) == bool(expected["actor"][k]), at
        assert float(item["timestamp"]) == pytest.approx(k / FPS, abs=1e-6), at
        if "recorded_timestamp_s" in expected:
            # Stored as float64; LeRobot's torch conversion makes a Python float a float32.
            assert float(item["recorded_timestamp_s"]) == np.float32(expected["recorded_timestamp_s"][k]), at
        for key in cams:
            # LeRobot gives float CHW in [0, 1]: PNG is lossless and the JPEG decodes as here.
            pixels = (item[key].numpy() * 255).round().astype(np.uint8).transpose(1, 2, 0)
            np.testing.assert_array_equal(pixels, expected[key][k], f"{at} {key}")


def assert_quarantined(report: dict, row: dict, original: Path) -> None:
    q = Path(report["quarantine"])
    assert row["quarantined"] == str(q / original.name), row
    assert not original.exists() and (q / original.name).is_file()
    reason = json.loads((q / f"{original.name}.reason.json").read_text())
    assert reason["kind"] == row["error_kind"] and reason["message"] == row["error"], reason


def by_name(report: dict) -> dict[str, dict]:
    return {Path(r["path"]).name: r for r in report["recordings"]}


# ---------------------------------------------------------------------------------------------
# 1. every frame is what the rule selects


@pytest.mark.parametrize(
    ("rule", "header_stamps"),
    [("previous", False), ("nearest", False), ("previous", True)],
    ids=["previous", "nearest", "previous-header-stamp"],
)
def test_every_frame_is_the_sample_the_rule_selects(tmp_path, rule, header_stamps):
    path, scene = bag(tmp_path, "arm.mcap")
    mapping = write_mapping(tmp_path / "arm.toml", rule=rule, header_stamps=header_stamps)
    root = tmp_path / "ds"
    rc, report, stderr = run_import(path, mapping=mapping, dataset=root)
    assert rc == 0, stderr

    exp = F.expected_alignment(scene, roles(), FPS, rule, LIMIT_S, header_stamps=header_stamps)
    assert len(exp.ticks) >= 25 and exp.steps == len(exp.ticks), "a healthy file: no tick is stale"
    want = expected_frames(scene, exp)
    assert 0 < want["actor"].sum() < exp.steps, "the Bool toggles: both actors appear"

    (row,) = report["recordings"]
    assert row["status"] == "ingested", row
    assert (row["episodes"], row["frames"], row["episodes_added"]) == (1, exp.steps, 1)
    assert report["total_episodes"] == 1 and report["total_frames"] == exp.steps

    ds = load_lerobot(root)
    assert len(ds) == exp.steps and ds.meta.total_episodes == 1 and ds.fps == FPS
    assert list(ds.meta.features["observation.state"]["names"]) == F.MAPPED_JOINTS
    assert tuple(ds.meta.features["observation.images.front"]["shape"]) == (F.HEIGHT, F.WIDTH, 3)
    assert tuple(ds.meta.features["observation.images.wrist"]["shape"]) == (F.HEIGHT, F.WIDTH, 3)
    assert list(ds.meta.tasks.index) == ["pick the cube"]
    assert_frames(ds, want, 0, 0)

    (ep,) = collab_data_json("episodes", root)
    imp = row["import"]
    assert ep["episode_uid"] == "e0000" and ep["source"] == "ros2" and ep["length"] == exp.steps
    assert ep["recording_uid"] == f"ros2-{imp['file_blake3'][:32]}" and len(imp["file_blake3"]) == 64
    assert ep["expert_steps"] == int(want["actor"].sum())
    assert collab_data("validate", root).returncode == 0

    # The report: the clock, every topic, how each stream met the clock, the cameras.
    origin = min(int(s.times[0]) for s in scene.streams.values())
    assert (imp["fps"], imp["rule"], imp["max_staleness_s"], imp["mapping"]) == (FPS, rule, LIMIT_S, "test-arm")
    assert (imp["ticks"], imp["steps"], imp["dropped"], imp["dropped_by"]) == (len(exp.ticks), exp.steps, 0, {})
    (eps,) = imp["episodes"]
    assert (eps["uid"], eps["ticks"], eps["steps"], eps["dropped"]) == ("e0000", len(exp.ticks), exp.steps, 0)
    # Exact to the ns: a header stamp is two integers (sec, nanosec), and so is log_time.
    assert eps["start_s"] == pytest.approx((exp.ticks[0] - origin) / 1e9, abs=1e-9)
    topics = {t["topic"]: t for t in imp["topics"]}
    assert set(topics) == set(scene.streams)
    for topic, s in scene.streams.items():
        t = topics[topic]
        assert (t["schema"], t["message_encoding"], t["messages"]) == (s.schema, "cdr", len(s.times)), t
        assert t["first_s"] == pytest.approx((s.times[0] - origin) / 1e9, abs=1e-9)
        assert t["last_s"] == pytest.approx((s.times[-1] - origin) / 1e9, abs=1e-9)
    assert topics[F.OTHER_TOPIC]["roles"] == []
    assert topics[F.STATE_TOPIC]["roles"] == ["state[0]"]
    streams = {s["role"]: s for s in imp["streams"]}
    assert set(streams) == set(roles())
    for role, topic in roles().items():
        s = streams[role]
        assert s["topic"] == topic and s["stale_ticks"] == 0 and s["max_staleness_s"] == LIMIT_S
        for key, q in [("staleness_p50_s", 0.5), ("staleness_p95_s", 0.95), ("staleness_max_s", 1.0)]:
            assert s[key] == pytest.approx(F.percentile(exp.staleness_s[role], q), abs=1e-9), (role, key)
    cams = {c["name"]: c for c in imp["cameras"]}
    for name, topic, fmt, enc in [("front", F.FRONT_TOPIC, "png", "rgb8"), ("wrist", F.WRIST_TOPIC, "jpeg", "jpeg")]:
        c, idx = cams[name], exp.kept_pick(f"camera.{name}")
        used = len(np.unique(idx))
        assert (c["topic"], c["width"], c["height"], c["format"], c["encoding"]) == (topic, F.WIDTH, F.HEIGHT, fmt, enc)
        assert (c["frames_in_span"], c["frames_used"]) == (len(scene[topic].times), used), c
        assert (c["steps_repeating"], c["frames_unused"]) == (exp.steps - used, len(scene[topic].times) - used), c
        offsets = (F.sample_times(scene[topic], header_stamps)[idx] - exp.ticks[exp.kept]) / 1e9
        assert c["offset_mean_s"] == pytest.approx(offsets.mean(), abs=1e-9)
        assert c["offset_max_abs_s"] == pytest.approx(np.abs(offsets).max(), abs=1e-9)


def test_the_fixture_file_reads_back_with_mcap_ros2(tmp_path):
    """The files these tests import are what they claim: ROS 2 messages the official reader
    decodes, each topic with its own type."""
    path, scene = bag(tmp_path, "arm.mcap")
    got = F.read_back(path)
    assert {t: (len(m), m[0][1]) for t, m in got.items()} == {
        t: (len(s.times), s.schema) for t, s in scene.streams.items()
    }
    js = got[F.STATE_TOPIC][7][2]
    assert sorted(js.name) == sorted(F.JOINTS)
    assert [js.position[js.name.index(j)] for j in F.JOINTS] == list(scene[F.STATE_TOPIC].values[7])
    img = got[F.FRONT_TOPIC][3][2]
    assert (img.encoding, img.width, img.height, img.step) == ("rgb8", F.WIDTH, F.HEIGHT, 3 * F.WIDTH)
    assert bytes(img.data) == scene[F.FRONT_TOPIC].frames[3].tobytes()
    assert bytes(got[F.WRIST_TOPIC][2][2].data) == scene[F.WRIST_TOPIC].jpeg[2]


# ---------------------------------------------------------------------------------------------
# 2. exactly once


def test_the_same_file_again_adds_nothing(tmp_path):
    path, _ = bag(tmp_path, "arm.mcap")
    mapping = write_mapping(tmp_path / "arm.toml")
    root = tmp_path / "ds"
    rc, first, _ = run_import(path, mapping=mapping, dataset=root)
    assert rc == 0 and first["version"] is not None and first["episodes_added"] == 1
    log_before = collab_data_json("log", root)
    digest = tree_digest(root)

    rc, again, stderr = run_import(path, mapping=mapping, dataset=root)
    assert rc == 0, stderr
    (row,) = again["recordings"]
    assert row["status"] == "already_present" and row["episodes_skipped"] == 1, row
    assert again["episodes_added"] == 0 and again["frames_added"] == 0
    assert again["version"] is None and again["commits"] == []
    assert (again["total_episodes"], again["total_frames"]) == (first["total_episodes"], first["total_frames"])
    assert [s["episode_uid"] for s in again["skipped"]] == ["e0000"]
    assert collab_data_json("log", root) == log_before
    assert tree_digest(root) == digest
    assert path.exists()


def test_the_same_bytes_under_another_name_are_the_same_recording(tmp_path):
    """The recording uid is the file's hash, not its name: a renamed copy (another upload, a
    bag moved to an inbox) is already present, not other content under the same uid."""
    path, _ = bag(tmp_path, "arm.mcap")
    mapping = write_mapping(tmp_path / "arm.toml")
    root = tmp_path / "ds"
    rc, first, _ = run_import(path, mapping=mapping, dataset=root)
    assert rc == 0
    digest = tree_digest(root)
    copy = tmp_path / "elsewhere" / "2026-12-24-arm.mcap"
    copy.parent.mkdir()
    shutil.copyfile(path, copy)
    rc, again, stderr = run_import(copy, mapping=mapping, dataset=root)
    (row,) = again["recordings"]
    assert (rc, row["status"]) == (0, "already_present"), row.get("error", row)
    assert again["version"] is None and again["total_episodes"] == first["total_episodes"]
    assert tree_digest(root) == digest and copy.exists()


def test_the_same_file_under_another_mapping_is_other_content(tmp_path):
    path, _ = bag(tmp_path, "arm.mcap")
    root = tmp_path / "ds"
    rc, _, _ = run_import(path, mapping=write_mapping(tmp_path / "a.toml"), dataset=root)
    assert rc == 0
    digest = tree_digest(root)
    rc, report, _ = run_import(path, mapping=write_mapping(tmp_path / "b.toml", rule="nearest"), dataset=root)
    assert rc == 1
    (row,) = report["recordings"]
    assert row["status"] == "rejected" and row["error_kind"] == "episode_conflict", row
    assert report["total_episodes"] == 1 and tree_digest(root) == digest
    assert_quarantined(report, row, path)


# ---------------------------------------------------------------------------------------------
# 3. files that do not fit the mapping


def drop_a_joint(topic, i, msg):
    """Message 17 of /joint_states lists only two of the three joints."""
    if topic == F.STATE_TOPIC and i == 17:
        keep = [k for k, n in enumerate(msg["name"]) if n != "elbow"]
        msg = {**msg, **{f: [msg[f][k] for k in keep] for f in ("name", "position", "velocity", "effort")}}
    return msg


def test_bad_files_are_quarantined_and_good_ones_land(tmp_path):
    good, scene = bag(tmp_path, "good.mcap")
    no_action, _ = bag(tmp_path, "no-action.mcap", seed=2, skip=(F.ACTION_TOPIC,))
    twist, _ = bag(tmp_path, "state-is-twist.mcap", seed=3, retype={F.STATE_TOPIC: F.ACTION_TOPIC})
    root = tmp_path / "ds"
    rng = np.random.default_rng(4)
    short = F.write_scene(tmp_path / "in" / "short-joint.mcap", F.make_scene(rng), rng, edit=drop_a_joint)
    assert F.read_back(twist)[F.STATE_TOPIC][0][1] == "geometry_msgs/msg/Twist"

    rc, report, stderr = run_import(tmp_path / "in", mapping=write_mapping(tmp_path / "arm.toml"), dataset=root)
    assert rc == 1, stderr
    rows = by_name(report)
    assert set(rows) == {"good.mcap", "no-action.mcap", "state-is-twist.mcap", "short-joint.mcap"}

    assert rows["good.mcap"]["status"] == "ingested" and rows["good.mcap"]["episodes_added"] == 1
    assert good.exists()
    exp = F.expected_alignment(scene, roles(), FPS, "previous", LIMIT_S)
    ds = load_lerobot(root)
    assert len(ds) == exp.steps and ds.meta.total_episodes == 1 == report["total_episodes"]
    assert_frames(ds, expected_frames(scene, exp), 0, 0)

    row = rows["no-action.mcap"]
    assert (row["status"], row["error_kind"]) == ("rejected", "missing_topic"), row
    assert row["location"]["channel"] == F.ACTION_TOPIC
    assert F.ACTION_TOPIC in row["error"] and "action[0]" in row["error"], row["error"]
    assert_quarantined(report, row, no_action)

    row = rows["state-is-twist.mcap"]
    assert (row["status"], row["error_kind"]) == ("rejected", "field_mismatch"), row
    assert (row["location"]["channel"], row["location"]["field"]) == (F.STATE_TOPIC, "position"), row
    for text in (F.STATE_TOPIC, "geometry_msgs/msg/Twist", "position"):
        assert text in row["error"], row["error"]
    assert_quarantined(report, row, twist)

    row = rows["short-joint.mcap"]
    assert (row["status"], row["error_kind"]) == ("rejected", "bad_message"), row
    assert row["location"]["channel"] == F.STATE_TOPIC, row
    assert row["location"]["field"] in ("name", "position"), row
    assert "message 17" in row["error"], row["error"]
    assert_quarantined(report, row, short)
    assert f"error: {row['error']}" in stderr


@pytest.mark.parametrize(
    "case",
    [
        # (mapping settings, what the error must name besides the topic, location.field)
        ("no such field", {"state_field": "positionz"}, ["positionz", "sensor_msgs/msg/JointState"], "positionz"),
        (
            "another type",
            {"state_schema": "sensor_msgs/msg/JointState"},
            ["sensor_msgs/msg/JointState", "geometry_msgs/msg/Twist"],
            None,
        ),
    ],
    ids=lambda c: c[0],
)
def test_a_mapping_the_file_does_not_fit_is_refused_naming_topic_and_field(tmp_path, case):
    _, settings, texts, field = case
    retype = {F.STATE_TOPIC: F.ACTION_TOPIC} if "state_schema" in settings else None
    path, _ = bag(tmp_path, "arm.mcap", retype=retype)
    root = tmp_path / "ds"
    rc, report, stderr = run_import(path, mapping=write_mapping(tmp_path / "m.toml", **settings), dataset=root)
    assert rc == 1, stderr
    (row,) = report["recordings"]
    assert (row["status"], row["error_kind"]) == ("rejected", "field_mismatch"), row
    assert row["location"]["channel"] == F.STATE_TOPIC, row
    if field is not None:
        assert row["location"]["field"] == field, row
    for text in [F.STATE_TOPIC, *texts]:
        assert text in row["error"], row["error"]
    assert report["episodes_added"] == 0 and report["version"] is None
    assert_quarantined(report, row, path)


def test_a_file_refused_under_a_wrong_mapping_lands_on_retry_with_the_fixed_one(tmp_path):
    path, scene = bag(tmp_path, "arm.mcap")
    root = tmp_path / "ds"
    bad = write_mapping(tmp_path / "bad.toml", state_field="positionz")
    rc, report, _ = run_import(path, mapping=bad, dataset=root)
    assert rc == 1 and report["recordings"][0]["status"] == "rejected"
    assert not path.exists(), "moved into the quarantine"
    (entry,) = collab_data_json("quarantine", "ls", root)
    assert (entry["reason"]["kind"], entry["reason"]["field"]) == ("field_mismatch", "positionz"), entry
    good = write_mapping(tmp_path / "good.toml")
    proc = collab_data("quarantine", "retry", root, "--all", "--mapping", good, "--quiet", check=False)
    assert proc.returncode == 0, proc.stderr
    assert collab_data_json("quarantine", "ls", root) == [], "released once committed"
    exp = F.expected_alignment(scene, roles(), FPS, "previous", LIMIT_S)
    info = collab_data_json("info", root)
    assert (info["total_episodes"], info["total_frames"]) == (1, exp.steps)


# ---------------------------------------------------------------------------------------------
# 4. staleness


@pytest.mark.parametrize("camera_limit", [None, 1.5], ids=["dropped", "per-stream-limit"])
def test_a_gap_in_a_stream_drops_its_ticks_and_invents_nothing(tmp_path, camera_limit):
    """The front camera sends nothing for 1 s. With the 0.1 s limit the ticks in the gap are
    dropped and counted; with a per-stream limit of 1.5 s the frames before the gap repeat."""
    path, scene = bag(tmp_path, "gap.mcap", camera_gap_s=(1.2, 2.2))
    limits = {} if camera_limit is None else {"camera.front": camera_limit}
    mapping = write_mapping(tmp_path / "gap.toml", camera_staleness={"front": camera_limit} if camera_limit else None)
    root = tmp_path / "ds"
    rc, report, stderr = run_import(path, mapping=mapping, dataset=root)
    assert rc == 0, stderr

    exp = F.expected_alignment(scene, roles(), FPS, "previous", LIMIT_S, limits)
    stale_front = int(exp.stale["camera.front"].sum())
    if camera_limit is None:
        assert 8 <= exp.dropped == stale_front, "the gap's ticks, and only those, are stale"
    else:
        assert exp.dropped == 0
    assert all(not exp.stale[r].any() for r in roles() if r != "camera.front")

    (row,) = report["recordings"]
    imp = row["import"]
    assert row["frames"] == exp.steps and report["total_frames"] == exp.steps
    assert (imp["ticks"], imp["steps"], imp["dropped"]) == (len(exp.ticks), exp.steps, exp.dropped)
    assert imp["dropped_by"] == ({"camera.front": stale_front} if stale_front else {})
    (eps,) = imp["episodes"]
    assert (eps["ticks"], eps["steps"], eps["dropped"]) == (len(exp.ticks), exp.steps, exp.dropped)
    streams = {s["role"]: s for s in imp["streams"]}
    front = streams["camera.front"]
    assert front["stale_ticks"] == stale_front
    assert front["max_staleness_s"] == (camera_limit or LIMIT_S)
    assert front["staleness_max_s"] == pytest.approx(exp.staleness_s["camera.front"].max(), abs=1e-9)
    assert front["staleness_max_s"] > 0.9  # the gap is what the report shows
    assert all(streams[r]["stale_ticks"] == 0 for r in roles() if r != "camera.front")
    cam = {c["name"]: c for c in imp["cameras"]}["front"]
    used = len(np.unique(exp.kept_pick("camera.front")))
    assert (cam["frames_used"], cam["steps_repeating"]) == (used, exp.steps - used)

    want = expected_frames(scene, exp)
    gap = (F.T_BASE + int(1.2e9), F.T_BASE + int(2.2e9))
    in_gap = (exp.ticks >= gap[0] + int(LIMIT_S * 1e9)) & (exp.ticks < gap[1])
    assert in_gap.sum() >= 8
    if camera_limit is None:
        assert not (exp.kept & in_gap).any()
    ds = load_lerobot(root)
    assert len(ds) == exp.steps
    assert_frames(ds, want, 0, 0)
    # The kept steps' times, as stored (float64): the gap shows in them.
    recorded = np.asarray(ds.hf_dataset.with_format(None)["recorded_timestamp_s"], dtype=np.float64)
    np.testing.assert_allclose(recorded, want["recorded_timestamp_s"], rtol=0, atol=1e-9)


def test_no_tick_within_the_limits_is_no_steps(tmp_path):
    """The front camera's frames all come after every other stream has ended: the clock
    (from the latest first sample to the earliest last sample + limit) has no tick."""
    path, scene = bag(tmp_path, "apart.mcap", duration_s=2.0)
    scene[F.FRONT_TOPIC].times = scene[F.FRONT_TOPIC].times + int(3e9)
    F.write_scene(path, scene, np.random.default_rng(9))
    root = tmp_path / "ds"
    rc, report, _ = run_import(path, mapping=write_mapping(tmp_path / "m.toml"), dataset=root)
    assert rc == 1
    (row,) = report["recordings"]
    assert (row["status"], row["error_kind"]) == ("rejected", "no_steps"), row
    assert_quarantined(report, row, path)


# ---------------------------------------------------------------------------------------------
# 5. one dataset for collab.v1 recordings and ROS 2 files


COLLAB_STEPS = 12


def record_collab(path: Path, rng: np.random.Generator) -> dict:
    """A collab.v1 recording made by the project's Python recorder, with the features the
    default mapping gives: 3 named joints, 4 actions, cameras front (PNG) and wrist (JPEG),
    64x48, 10 fps. Returns its columns."""
    from collab.record import CameraSpec, Recorder

    cols = {k: [] for k in ("observation.state", "action", "actor", "observation.images.front")}
    cols["observation.images.wrist"] = []
    with Recorder(path) as rec:
        rec.start_episode(
            task="pick the cube",
            instruction="pick the cube",
            fps=FPS,
            robot_type="test_arm",
            source="test/collab",
            state_dim=3,
            action_dim=4,
            state_names=F.MAPPED_JOINTS,
            cameras=[CameraSpec("front", F.WIDTH, F.HEIGHT, "png"), CameraSpec("wrist", F.WIDTH, F.HEIGHT, "jpeg")],
        )
        for k in range(COLLAB_STEPS):
            state = rng.uniform(-3, 3, 3).astype(np.float32)
            action = rng.uniform(-1, 1, 4).astype(np.float32)
            actor = "expert" if k % 4 == 3 else "policy"
            front = F.image(rng)
            wrist_jpeg, wrist = F.jpeg(F.image(rng))
            rec.step(state, action, actor=actor, images={"front": front, "wrist": wrist_jpeg}, timestamp_s=k / FPS)
            for key, v in [
                ("observation.state", state),
                ("action", action),
                ("actor", int(actor == "expert")),
                ("observation.images.front", front),
                ("observation.images.wrist", wrist),
            ]:
                cols[key].append(v)
        rec.end_episode(success=False, reason="timeout")
    return {k: np.asarray(v) for k, v in cols.items()}


@pytest.fixture
def collab_dataset(tmp_path):
    """A dataset created by ingesting one collab.v1 recording; (root, its columns)."""
    rng = np.random.default_rng(77)
    cols = record_collab(tmp_path / "collab.mcap", rng)
    root = tmp_path / "ds"
    report = collab_data_json("ingest", tmp_path / "collab.mcap", "--dataset", root)
    assert report["episodes_added"] == 1 and report["total_frames"] == COLLAB_STEPS
    return root, cols


def test_a_ros2_file_and_a_collab_recording_share_a_dataset_when_features_agree(tmp_path, collab_dataset):
    root, collab_cols = collab_dataset
    path, scene = bag(tmp_path, "arm.mcap")
    rc, report, stderr = run_import(path, mapping=write_mapping(tmp_path / "arm.toml"), dataset=root)
    assert rc == 0, stderr
    (row,) = report["recordings"]
    assert row["status"] == "ingested" and report["total_episodes"] == 2, row

    exp = F.expected_alignment(scene, roles(), FPS, "previous", LIMIT_S)
    ds = load_lerobot(root)
    assert len(ds) == COLLAB_STEPS + exp.steps and ds.meta.total_episodes == 2
    assert list(ds.meta.tasks.index) == ["pick the cube"]
    assert_frames(ds, collab_cols, 0, 0)
    assert_frames(ds, expected_frames(scene, exp), 1, COLLAB_STEPS)
    assert [e["source"] for e in collab_data_json("episodes", root)] == ["test/collab", "ros2"]
    assert collab_data("validate", root).returncode == 0


@pytest.mark.parametrize(
    "case",
    [
        # (mapping settings, the feature the error names, text of the difference)
        ("state names", {"names": F.JOINTS}, "observation.state", "names"),
        ("state size", {"names": ["wrist", "elbow"]}, "observation.state", "shape"),
        ("a camera fewer", {"cameras": ("front",)}, "observation.images.wrist", "missing from the episode"),
        ("fps", {"fps": 20}, "fps", "fps 10 (dataset) vs 20 (episode)"),
    ],
    ids=lambda c: c[0],
)
def test_features_that_differ_are_refused_naming_the_feature(tmp_path, collab_dataset, case):
    _, settings, feature, text = case
    root, _ = collab_dataset
    path, _ = bag(tmp_path, "arm.mcap")
    before = collab_data_json("log", root)
    rc, report, stderr = run_import(path, mapping=write_mapping(tmp_path / "m.toml", **settings), dataset=root)
    assert rc == 1, stderr
    (row,) = report["recordings"]
    assert row["status"] == "rejected" and row["stage"] == "dataset", row
    assert row["dataset_error_kind"] == "feature_mismatch", row
    assert row["location"]["field"] == feature, row
    assert feature in row["error"] and text in row["error"], row["error"]
    assert report["episodes_added"] == 0 and report["total_episodes"] == 1
    assert collab_data_json("log", root) == before
    assert_quarantined(report, row, path)
