"""Versions end to end, checked with LeRobot's own loader: an ingest killed at any point never
shows uncommitted data, every committed version loads, re-running ingests each episode exactly
once, and `checkout` of an old version gives exactly that version's frames."""

from __future__ import annotations

import os
import random
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from collab.record import CameraSpec, Recorder
from conftest import COLLAB_DATA, collab_data, collab_data_json, synthetic_frames

FPS = 10.0
# Every kill point of the commit protocol (curate/src/versions/fault.rs, in order); from
# `after-commit` on the version is committed; from `before-checkpoint` on the live link shows it.
POINTS = [
    "stage", "before-commit", "after-commit", "mid-publish", "after-publish", "mid-meta", "after-meta",
    "before-checkpoint",
]
COMMITTED_FROM = POINTS.index("after-commit")
SWITCHED_FROM = POINTS.index("before-checkpoint")


def record(path: Path, rng, lengths, recording_uid: str):
    """One session; returns [(episode_uid, states, actions)] as recorded."""
    episodes = []
    with Recorder(path, recording_uid=recording_uid) as rec:
        for n in lengths:
            uid = rec.start_episode(
                task="reach-v3", instruction="reach the goal", fps=FPS, robot_type="sawyer",
                source="test/versions", policy="noisy@0", expert_kind="scripted", operator_id="t",
                schedule="fixed-interval:4", state_dim=4, action_dim=2,
                cameras=[CameraSpec("main", 16, 16, "png")],
            )
            states, actions = [], []
            for k, img in enumerate(synthetic_frames(rng, n, size=16)):
                actor = "expert" if k % 4 == 3 else "policy"
                s = rng.standard_normal(4).astype(np.float32)
                a = rng.uniform(-1, 1, 2).astype(np.float32)
                rec.step(s, a, actor=actor, images={"main": img}, reward=0.0, success=k == n - 1,
                         expert_kind="scripted" if actor == "expert" else "",
                         expert_latency_s=0.05 if actor == "expert" else 0.0)
                states.append(s)
                actions.append(a)
            rec.end_episode(success=True, reason="success")
            episodes.append((uid, np.stack(states), np.stack(actions)))
    return episodes


def ingest(root: Path, *recordings: Path, env=None, check=True) -> subprocess.CompletedProcess:
    args = [str(COLLAB_DATA), "ingest", *map(str, recordings), "--dataset", str(root), "--quiet", "--no-quarantine"]
    full_env = {k: v for k, v in os.environ.items() if k != "COLLAB_FAULT"}
    full_env.update(env or {})
    proc = subprocess.run(args, capture_output=True, text=True, env=full_env)
    if check and proc.returncode != 0:
        raise AssertionError(f"ingest failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def lerobot(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/versions", root=root)


def assert_holds(root: Path, episodes) -> None:
    """LeRobot loads `root` and sees exactly `episodes`, in order, each once, frame by frame."""
    ds = lerobot(root)
    assert ds.meta.total_episodes == len(episodes)
    assert len(ds) == sum(len(s) for _, s, _ in episodes)
    assert list(ds.meta.episodes["collab/episode_uid"]) == [uid for uid, _, _ in episodes]
    # Every frame LeRobot's hf_dataset holds (all data/*/*.parquet), not only the first len(ds).
    assert ds.hf_dataset.num_rows == len(ds)
    i = 0
    for e, (_, states, actions) in enumerate(episodes):
        for k in range(len(states)):
            item = ds[i]
            assert (int(item["episode_index"]), int(item["frame_index"]), int(item["index"])) == (e, k, i)
            np.testing.assert_array_equal(item["observation.state"].numpy(), states[k])
            np.testing.assert_array_equal(item["action"].numpy(), actions[k])
            i += 1


def test_checkout_of_an_old_version_after_later_appends_gives_exactly_its_frames(tmp_path, rng):
    root = tmp_path / "ds"
    a = record(tmp_path / "a.mcap", rng, [5, 3], "rec-a")
    b = record(tmp_path / "b.mcap", rng, [4], "rec-b")
    c = record(tmp_path / "c.mcap", rng, [2, 6], "rec-c")
    for name in "abc":
        ingest(root, tmp_path / f"{name}.mcap")
    # A re-sent recording adds nothing (no new version).
    ingest(root, tmp_path / "b.mcap", tmp_path / "a.mcap")

    log = collab_data_json("log", root)
    assert [v["version"] for v in log] == [3, 2, 1, 0]
    assert [v["operation"] for v in log] == ["append"] * 3 + ["create"]
    assert [v["episodes_added"] for v in log] == [2, 1, 2, 0]
    assert log[0]["total_frames"] == 20

    for version, want in [(1, a), (2, a + b)]:
        out = tmp_path / f"at-{version}"
        report = collab_data_json("checkout", f"{root}@{version}", "--out", out)
        assert report["version"] == version and report["copied"] == 0
        assert_holds(out, want)
        assert collab_data("validate", out).returncode == 0
    assert_holds(root, a + b + c)

    d = collab_data_json("diff", root, "1", "HEAD")
    assert [e["episode_uid"] for e in d["episodes_added"]] == [uid for uid, _, _ in b + c]
    assert d["added"]["frames"] == 12
    # Steps 3, 7, ... are the expert's: 1 in the 4-step episode, 0 in the 2-step, 1 in the 6-step.
    assert (d["added"]["expert_frames"], d["added"]["policy_frames"]) == (2, 10)
    assert d["tasks_added"] == [] and d["episodes_removed"] == []
    assert collab_data_json("verify", root)["problems"] == []


@pytest.mark.parametrize("point", POINTS)
def test_a_kill_at_any_point_never_shows_uncommitted_data_and_every_version_loads(point, tmp_path, rng):
    root = tmp_path / "ds"
    a = record(tmp_path / "a.mcap", rng, [4, 2], "rec-a")
    b = record(tmp_path / "b.mcap", rng, [3, 5], "rec-b")
    ingest(root, tmp_path / "a.mcap")

    # A checkpoint is due at version 2 only with an interval of 2 (so `before-checkpoint` fires).
    env = {"COLLAB_FAULT": point, "COLLAB_CHECKPOINT_INTERVAL": "2"}
    proc = ingest(root, tmp_path / "b.mcap", env=env, check=False)
    assert proc.returncode < 0, f"{point}: expected the process to abort, got {proc.returncode}: {proc.stderr}"
    committed = POINTS.index(point) >= COMMITTED_FROM
    switched = POINTS.index(point) >= SWITCHED_FROM
    # Before anything repairs it, a plain LeRobot reader of the live root sees one whole
    # version: the old one until the link switched, the new one after. Never a mix.
    assert_holds(root, a + b if switched else a)

    # verify only reads: it checks HEAD as the log says and says what is unfinished.
    report = collab_data_json("verify", root)
    assert report["problems"] == [], report
    assert report["repaired"] is False
    assert report["head"] == (2 if committed else 1)
    unfinished = [n for n in report["notes"] if "interrupted after its commit" in n]
    assert bool(unfinished) == (committed and not switched), report["notes"]
    assert_holds(root, a + b if switched else a)
    # repair (or the next writer) finishes a committed append.
    fixed = collab_data_json("repair", root)
    assert fixed["found"] == [] and fixed["unrepaired"] == [], fixed
    assert fixed["version"] == (2 if committed else 1)
    assert_holds(root, a + b if committed else a)
    # Every version loads with LeRobot and is exactly what it held.
    out = tmp_path / "v1"
    collab_data("checkout", f"{root}@1", "--out", out)
    assert_holds(out, a)

    # The same ingest again: every episode exactly once.
    ingest(root, tmp_path / "b.mcap")
    assert_holds(root, a + b)
    assert collab_data_json("log", root)[0]["version"] == 2


def test_sigkill_at_random_moments_then_rerun_keeps_every_episode_exactly_once(tmp_path, rng):
    root = tmp_path / "ds"
    sessions = [record(tmp_path / f"s{i}.mcap", rng, [2 + i % 3, 3], f"rec-{i}") for i in range(6)]
    t0 = time.monotonic()
    ingest(root, tmp_path / "s0.mcap")
    span = time.monotonic() - t0
    chooser = random.Random(20261212)
    landed = 0
    for i in range(1, 6):
        p = subprocess.Popen(
            [str(COLLAB_DATA), "ingest", str(tmp_path / f"s{i}.mcap"), "--dataset", str(root),
             "--quiet", "--no-quarantine"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        time.sleep(chooser.uniform(0, span))
        running = p.poll() is None
        p.kill()
        p.wait()
        # A kill counts only if it hit a running ingest (SIGKILL, not a finished exit).
        landed += running and p.returncode == -9
        report = collab_data_json("verify", root)
        assert report["problems"] == [], report
        # The newest version loads with LeRobot: whole recordings only, each once, in order.
        uids = list(lerobot(root).meta.episodes["collab/episode_uid"])
        held = [s for s in sessions if s[0][0] in uids]
        assert uids == [uid for s in held for uid, _, _ in s]
    assert landed >= 2, f"only {landed} of 5 kills hit a running ingest: the test checked too little"
    ingest(root, *(tmp_path / f"s{i}.mcap" for i in range(6)))
    got = list(lerobot(root).meta.episodes["collab/episode_uid"])
    assert sorted(got) == sorted(uid for s in sessions for uid, _, _ in s)
    assert len(got) == len(set(got)) == 12
