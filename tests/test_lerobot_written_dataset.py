"""collab-data reads datasets that LeRobot's own writer made."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import collab_data, collab_data_json, synthetic_frames

LENGTHS = [15, 9]


@pytest.fixture
def lerobot_dataset(tmp_path, rng):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (39,), "names": None},
        "action": {"dtype": "float32", "shape": (4,), "names": None},
        "observation.images.main": {"dtype": "image", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
    }
    root = tmp_path / "lerobot-written"
    ds = LeRobotDataset.create("local/lerobot-written", fps=20, features=features, root=root,
                               robot_type="sawyer", use_videos=False)
    recorded = []
    for e, n in enumerate(LENGTHS):
        states, actions = [], []
        for img in synthetic_frames(rng, n):
            s = rng.standard_normal(39).astype(np.float32)
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            ds.add_frame({"observation.state": s, "action": a, "observation.images.main": img,
                          "task": f"task number {e}"})
            states.append(s)
            actions.append(a)
        ds.save_episode()
        recorded.append((states, actions))
    ds.finalize()
    return root, recorded


def test_info_episodes_show_validate_on_lerobot_written(lerobot_dataset, tmp_path):
    root, recorded = lerobot_dataset
    info = collab_data_json("info", root)
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == 2 and info["total_frames"] == sum(LENGTHS)
    assert info["fps"] == 20
    assert "observation.images.main" in info["features"]

    episodes = collab_data_json("episodes", root)
    assert [e["length"] for e in episodes] == LENGTHS
    assert [e["tasks"] for e in episodes] == [["task number 0"], ["task number 1"]]
    assert all(e.get("source") is None for e in episodes)  # LeRobot's writer has no collab/* columns

    shown = collab_data_json("show", root, "1")
    assert [f["frame_index"] for f in shown["frames"]] == list(range(LENGTHS[1]))
    states, actions = recorded[1]
    # JSON carries float32 values in their shortest form: exact once read back as float32.
    np.testing.assert_array_equal(np.asarray([f["observation.state"] for f in shown["frames"]], np.float32), states)
    np.testing.assert_array_equal(np.asarray([f["action"] for f in shown["frames"]], np.float32), actions)

    assert collab_data("validate", root).returncode == 0
    png = tmp_path / "frame.png"
    collab_data("frame", root, "--episode", "0", "--frame", "2", "--out", png)
    assert png.stat().st_size > 0
