"""Record with collab.record, ingest with collab-data, load with LeRobot's own loader."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from collab.record import CameraSpec, Recorder
from conftest import collab_data, collab_data_json, synthetic_frames, tree_digest

FPS = 80.0


@dataclass
class RecordedEpisode:
    task: str
    instruction: str
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    actors: list[str] = field(default_factory=list)
    images: list[np.ndarray] = field(default_factory=list)
    success: bool = False


def record_session(path: Path, rng: np.random.Generator, lengths, tasks) -> list[RecordedEpisode]:
    """Writes one session; returns what was recorded, to compare against what loads back."""
    episodes = []
    with Recorder(path) as rec:
        for n, (task, instruction) in zip(lengths, tasks, strict=True):
            ep = RecordedEpisode(task, instruction)
            rec.start_episode(
                task=task, instruction=instruction, fps=FPS, robot_type="sawyer",
                source="test/synthetic", policy="noisy-scripted@0", expert_kind="scripted",
                operator_id="tester", schedule="fixed-interval:4", state_dim=39, action_dim=4,
                cameras=[CameraSpec("main", 64, 64, "png")],
            )
            for k, img in enumerate(synthetic_frames(rng, n)):
                actor = "expert" if k % 5 == 4 else "policy"
                state = rng.standard_normal(39).astype(np.float32)
                action = rng.uniform(-1, 1, 4).astype(np.float32)
                rec.step(state, action, actor=actor, images={"main": img}, reward=float(k),
                         success=k == n - 1, expert_kind="scripted" if actor == "expert" else "",
                         expert_latency_s=0.01 if actor == "expert" else 0.0)
                ep.states.append(state)
                ep.actions.append(action)
                ep.actors.append(actor)
                ep.images.append(img)
            ep.success = True
            rec.end_episode(success=True, reason="success")
            episodes.append(ep)
    return episodes


TASKS = [
    ("reach-v3", "reach the goal position"),
    ("push-v3", "push the puck to the goal"),
    ("reach-v3", "reach the goal position"),
]


def load_lerobot(root: Path, repo_id: str = "local/test"):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


def assert_dataset_matches(ds, recorded: list[RecordedEpisode]) -> None:
    frames = [(e, k) for e, ep in enumerate(recorded) for k in range(len(ep.actors))]
    assert len(ds) == len(frames)
    assert ds.meta.total_episodes == len(recorded)
    for i, (e, k) in enumerate(frames):
        item = ds[i]
        ep = recorded[e]
        assert int(item["episode_index"]) == e
        assert int(item["frame_index"]) == k
        assert int(item["index"]) == i
        np.testing.assert_array_equal(item["observation.state"].numpy(), ep.states[k])
        np.testing.assert_array_equal(item["action"].numpy(), ep.actions[k])
        assert int(item["actor"]) == (1 if ep.actors[k] == "expert" else 0)
        assert bool(item["intervention"]) == (ep.actors[k] == "expert")
        assert float(item["timestamp"]) == pytest.approx(k / FPS, abs=1e-6)
        assert item["task"] == ep.instruction
        # LeRobot returns images as float CHW in [0, 1]; PNG is lossless, so exact after scaling.
        pixels = (item["observation.images.main"].numpy() * 255).round().astype(np.uint8)
        np.testing.assert_array_equal(pixels.transpose(1, 2, 0), ep.images[k])


def test_recorded_episodes_load_in_lerobot_frame_by_frame(tmp_path, rng):
    recorded = record_session(tmp_path / "s1.mcap", rng, [12, 7, 9], TASKS)
    root = tmp_path / "ds"
    report = collab_data_json("ingest", tmp_path / "s1.mcap", "--dataset", root)
    assert report["episodes_added"] == 3
    assert report["frames_added"] == 28

    ds = load_lerobot(root)
    assert_dataset_matches(ds, recorded)
    assert ds.fps == FPS
    assert sorted(ds.meta.tasks.index) == sorted({t[1] for t in TASKS})

    assert collab_data("validate", root).returncode == 0


def test_append_adds_files_and_keeps_old_ones_byte_identical(tmp_path, rng):
    first = record_session(tmp_path / "a.mcap", rng, [6, 5], TASKS[:2])
    second = record_session(tmp_path / "b.mcap", rng, [8], TASKS[2:])
    root = tmp_path / "ds"
    collab_data("ingest", tmp_path / "a.mcap", "--dataset", root)
    before = tree_digest(root)
    collab_data("ingest", tmp_path / "b.mcap", "--dataset", root)
    after = tree_digest(root)

    old_data = {p: h for p, h in before.items() if p.startswith(("data/", "meta/episodes/"))}
    assert old_data and all(after[p] == h for p, h in old_data.items())
    assert len([p for p in after if p.startswith("data/")]) == len([p for p in before if p.startswith("data/")]) + 1

    assert_dataset_matches(load_lerobot(root), first + second)
    info = collab_data_json("info", root)
    assert info["total_episodes"] == 3 and info["total_frames"] == 19


def test_episode_metadata_and_cli_views(tmp_path, rng):
    record_session(tmp_path / "s.mcap", rng, [10, 10], TASKS[:2])
    root = tmp_path / "ds"
    collab_data("ingest", tmp_path / "s.mcap", "--dataset", root)

    episodes = collab_data_json("episodes", root)
    assert [e["episode_index"] for e in episodes] == [0, 1]
    assert all(e["source"] == "test/synthetic" and e["schedule"] == "fixed-interval:4" for e in episodes)
    assert [e["expert_steps"] for e in episodes] == [2, 2]
    assert collab_data_json("episodes", root, "--task", "push-v3")[0]["episode_index"] == 1

    shown = collab_data_json("show", root, "1")
    assert [f["actor"] for f in shown["frames"]] == ["policy"] * 4 + ["expert"] + ["policy"] * 4 + ["expert"]

    png = tmp_path / "f.png"
    collab_data("frame", root, "--episode", "1", "--frame", "3", "--out", png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stats = collab_data_json("stats", root)
    assert stats["actor"]["max"] == [1] and stats["observation.state"]["count"] == [20]


def test_a_resent_recording_is_ingested_once(tmp_path, rng):
    recorded = record_session(tmp_path / "s.mcap", rng, [5, 6], TASKS[:2])
    root = tmp_path / "ds"
    first = collab_data_json("ingest", tmp_path / "s.mcap", "--dataset", root)
    again = collab_data_json("ingest", tmp_path / "s.mcap", "--dataset", root)
    assert first["episodes_added"] == 2 and first["version"] is not None
    assert again["episodes_added"] == 0 and again["version"] is None and len(again["skipped"]) == 2
    assert again["total_frames"] == 11
    assert_dataset_matches(load_lerobot(root), recorded)
