"""The Rust data path (`collab._core.FrameLoader`) against LeRobot's own loader: for the same
indices it returns the same state, action, decoded images (exact uint8), history windows and
chunk padding; a past version (`DIR@1`) reads what `collab-data checkout DIR@1` loaded with
LeRobot gives; actor selection keeps exactly the expert frames; bad input is named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from collab._core import DatasetError, FrameLoader, NoSuchVersionError
from collab.record import CameraSpec, Recorder
from conftest import collab_data, synthetic_frames

FPS = 10
SIZE = 16
HISTORY = 2
CHUNK = 4


def record(path: Path, rng, lengths, recording_uid: str, task: str = "reach-v3", success=True) -> None:
    """One session: every third step the expert's, two cameras of different content."""
    with Recorder(path, recording_uid=recording_uid) as rec:
        for n in lengths:
            rec.start_episode(
                task=task, instruction=f"do {task}", fps=float(FPS), robot_type="sawyer",
                source="test/loader", policy="noisy@0", expert_kind="scripted", operator_id="t",
                schedule="fixed-interval:3", state_dim=4, action_dim=2,
                cameras=[CameraSpec("main", SIZE, SIZE, "png"), CameraSpec("wrist", SIZE, SIZE, "png")],
            )
            main, wrist = synthetic_frames(rng, n, size=SIZE), synthetic_frames(rng, n, size=SIZE)
            for k in range(n):
                actor = "expert" if k % 3 == 2 else "policy"
                rec.step(
                    rng.standard_normal(4).astype(np.float32), rng.uniform(-1, 1, 2).astype(np.float32),
                    actor=actor, images={"main": main[k], "wrist": wrist[k][::-1].copy()},
                    reward=float(k), success=success and k == n - 1,
                    expert_kind="scripted" if actor == "expert" else "",
                    expert_latency_s=0.01 if actor == "expert" else 0.0,
                )
            rec.end_episode(success=success, reason="success" if success else "max_steps")


def ingest(root: Path, *recordings: Path) -> None:
    collab_data("ingest", *recordings, "--dataset", root, "--quiet", "--no-quarantine")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Version 1: three episodes (one failed, another task); version 2 appends two more."""
    tmp = tmp_path_factory.mktemp("loader")
    rng = np.random.default_rng(7)
    root = tmp / "ds"
    a, b, c = tmp / "a.mcap", tmp / "b.mcap", tmp / "c.mcap"
    record(a, rng, [9, 5], "rec-a")
    record(b, rng, [7], "rec-b", task="push-v3", success=False)
    ingest(root, a, b)
    record(c, rng, [6, 8], "rec-c")
    ingest(root, c)
    return root


def lerobot(root: Path, delta_timestamps=None):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/loader", root=root, delta_timestamps=delta_timestamps)


def as_uint8_hwc(img) -> np.ndarray:
    """LeRobot's float32 [..., 3, H, W] in [0, 1] back to the stored uint8 [..., H, W, 3]."""
    x = (img.numpy() * 255.0).round().astype(np.uint8)
    return np.moveaxis(x, -3, -1)


def assert_same_as_lerobot(ours: FrameLoader, ds, indices, windows: bool) -> None:
    b = ours.batch(np.asarray(indices, dtype=np.int64))
    cams = ["observation.images.main", "observation.images.wrist"]
    for j, i in enumerate(indices):
        item = ds[int(i)]
        assert b["index"][j] == item["index"].item() == i
        assert b["episode_index"][j] == item["episode_index"].item()
        assert b["frame_index"][j] == item["frame_index"].item()
        assert b["task_index"][j] == item["task_index"].item()
        assert b["actor"][j] == item["actor"].item()
        assert b["timestamp"][j] == item["timestamp"].item()
        np.testing.assert_array_equal(b["observation.state"][j], item["observation.state"].numpy())
        np.testing.assert_array_equal(b["action"][j], item["action"].numpy().reshape(b["action"][j].shape))
        if windows:
            np.testing.assert_array_equal(b["action_is_pad"][j], item["action_is_pad"].numpy())
            np.testing.assert_array_equal(b["observation.state_is_pad"][j], item["observation.state_is_pad"].numpy())
        for cam in cams:
            np.testing.assert_array_equal(b[cam][j], as_uint8_hwc(item[cam]), err_msg=f"{cam} of index {i}")
            if windows:
                np.testing.assert_array_equal(b[f"{cam}_is_pad"][j], item[f"{cam}_is_pad"].numpy())


def test_frames_equal_lerobots_without_windows(dataset):
    ours = FrameLoader(f"{dataset}@HEAD")
    ds = lerobot(dataset)
    assert len(ours) == len(ds) == 35
    np.testing.assert_array_equal(ours.indices(), np.arange(35))
    assert ours.cameras == ["observation.images.main", "observation.images.wrist"]
    b = ours.batch(np.array([3]))
    assert b["observation.images.main"].shape == (1, SIZE, SIZE, 3)
    assert b["observation.images.main"].dtype == np.uint8
    assert b["observation.state"].shape == (1, 4) and b["observation.state"].dtype == np.float32
    assert b["action"].shape == (1, 1, 2) and b["action_is_pad"].shape == (1, 1)
    assert "observation.state_is_pad" not in b
    # Random order, repeats, every episode's first and last frame.
    order = np.random.default_rng(0).permutation(35)
    assert_same_as_lerobot(ours, ds, list(order[:20]) + [0, 8, 9, 13, 14, 20, 34, 34], windows=False)


def test_history_windows_and_action_chunks_pad_as_lerobot_does(dataset):
    obs = [-k / FPS for k in range(HISTORY, -1, -1)]
    delta = {
        "observation.state": obs, "observation.images.main": obs, "observation.images.wrist": obs,
        "action": [k / FPS for k in range(CHUNK)],
    }
    ds = lerobot(dataset, delta)
    ours = FrameLoader(str(dataset), history=HISTORY, chunk=CHUNK)
    assert ours.deltas == ([-2, -1, 0], [0, 1, 2, 3])
    b = ours.batch(np.arange(35))
    assert b["observation.images.wrist"].shape == (35, HISTORY + 1, SIZE, SIZE, 3)
    assert b["observation.state"].shape == (35, HISTORY + 1, 4)
    assert b["action"].shape == (35, CHUNK, 2) and b["action_is_pad"].shape == (35, CHUNK)
    assert b["action_is_pad"].any() and b["observation.state_is_pad"].any()
    assert_same_as_lerobot(ours, ds, range(35), windows=True)
    # Explicit offsets, past and future, as LeRobot's delta_timestamps take them.
    ds2 = lerobot(dataset, {"observation.state": [-0.3, 0.0], "observation.images.main": [-0.3, 0.0],
                            "observation.images.wrist": [-0.3, 0.0], "action": [-0.1, 0.0, 0.5]})
    ours2 = FrameLoader(str(dataset), observation_deltas=[-3, 0], action_deltas=[-1, 0, 5])
    assert_same_as_lerobot(ours2, ds2, [0, 1, 5, 8, 9, 12, 13, 20, 27, 34], windows=True)


def test_a_past_version_reads_what_its_checkout_loads_in_lerobot(dataset, tmp_path):
    out = tmp_path / "v1"
    collab_data("checkout", f"{dataset}@1", "--out", out)
    ds = lerobot(out, {"action": [k / FPS for k in range(CHUNK)]})
    ours = FrameLoader(f"{dataset}@1", chunk=CHUNK)
    assert ours.version == 1
    assert len(ours) == len(ds) == 21
    assert_same_as_lerobot(ours, ds, range(21), windows=False)
    np.testing.assert_array_equal(ours.batch(np.arange(21))["action_is_pad"],
                                  np.stack([ds[i]["action_is_pad"].numpy() for i in range(21)]))
    # The version's stats (for normalisation), not HEAD's.
    stats = ours.stats()
    for key in ("observation.state", "action"):
        for stat in ("mean", "std", "min", "max"):
            np.testing.assert_allclose(np.asarray(stats[key][stat]), np.asarray(ds.meta.stats[key][stat]), rtol=1e-6)
    assert stats["index"]["count"] == [21]
    # HEAD~1 is the same version; HEAD has more frames.
    assert len(FrameLoader(f"{dataset}@HEAD~1", cameras=[])) == 21
    assert len(FrameLoader(str(dataset), cameras=[])) == 35
    with pytest.raises(DatasetError, match="no frame with index 21"):
        ours.batch(np.array([21]))


def test_actor_selection_keeps_exactly_the_expert_frames(dataset):
    ds = lerobot(dataset)
    actor = np.asarray(ds.hf_dataset["actor"]).reshape(-1)
    index = np.asarray(ds.hf_dataset["index"]).reshape(-1)
    ours = FrameLoader(str(dataset), select={"actor": "expert"})
    np.testing.assert_array_equal(ours.indices(), np.sort(index[actor == 1]))
    assert (ours.actors() == 1).all()
    b = ours.batch(ours.indices())
    assert (b["actor"] == 1).all()
    assert_same_as_lerobot(ours, ds, list(ours.indices()), windows=False)
    policy = FrameLoader(str(dataset), select={"actor": 0}, cameras=["wrist"])
    assert len(policy) + len(ours) == 35 and (policy.actors() == 0).all()
    assert policy.cameras == ["observation.images.wrist"]
    # Episode-level filters: the failed push episode's expert frames (D_e-f), one episode.
    failed = FrameLoader(str(dataset), select={"actor": "expert", "success": False}, cameras=[])
    assert set(failed.batch(failed.indices())["episode_index"]) == {2}
    assert len(FrameLoader(str(dataset), select={"task": "push-v3"}, cameras=[])) == 7
    assert len(FrameLoader(str(dataset), select={"episodes": [0, 4]}, cameras=[])) == 17
    assert len(FrameLoader(str(dataset), select={"source": "test/loader"}, cameras=[])) == 35


def test_bad_input_is_named(dataset):
    with pytest.raises(NoSuchVersionError, match="no version 9") as e:
        FrameLoader(f"{dataset}@9")
    assert e.value.kind == "no_such_version"
    with pytest.raises(DatasetError, match="no frame matches the selection task=pick-place-v3") as e:
        FrameLoader(str(dataset), select={"task": "pick-place-v3"})
    assert (e.value.kind, e.value.field) == ("not_found", "select")
    with pytest.raises(DatasetError, match="success=false, actor=expert"):
        FrameLoader(f"{dataset}@1", select={"success": False, "actor": "expert", "task": "reach-v3"})
    with pytest.raises(DatasetError, match="no episode 17"):
        FrameLoader(str(dataset), select={"episodes": [17]})
    with pytest.raises(DatasetError, match="no camera `top`"):
        FrameLoader(str(dataset), cameras=["top"])
    with pytest.raises(ValueError, match="unknown key"):
        FrameLoader(str(dataset), select={"acter": "expert"})
    with pytest.raises(ValueError, match="expected \"expert\""):
        FrameLoader(str(dataset), select={"actor": "robot"})
    with pytest.raises(DatasetError, match="no dataset|not found|No such"):
        FrameLoader(str(dataset.parent / "missing"))


def test_jpeg_frames_decode_close_to_pils(tmp_path):
    """JPEG decodes in Rust (zune-jpeg), not bit-exact with PIL's libjpeg (its IDCT and chroma
    upsampling differ: here a quarter of the values by up to 5 levels, mean 0.4), so JPEG is
    compared within a tolerance; PNG above is exact."""
    rng = np.random.default_rng(5)
    path, root = tmp_path / "j.mcap", tmp_path / "ds"
    with Recorder(path, recording_uid="rec-jpeg") as rec:
        rec.start_episode(task="reach-v3", instruction="reach", fps=float(FPS), state_dim=4, action_dim=2,
                          cameras=[CameraSpec("main", 32, 24, "jpeg")])
        for img in synthetic_frames(rng, 6, size=32):
            rec.step(np.zeros(4, np.float32), np.zeros(2, np.float32), images={"main": img[:24]})
        rec.end_episode(success=False, reason="max_steps")
    ingest(root, path)
    ours = FrameLoader(str(root)).batch(np.arange(6))["observation.images.main"]
    assert ours.shape == (6, 24, 32, 3)
    ds = lerobot(root)
    theirs = np.stack([as_uint8_hwc(ds[i]["observation.images.main"]) for i in range(6)])
    diff = np.abs(ours.astype(np.int16) - theirs.astype(np.int16))
    assert diff.max() <= 10 and diff.mean() < 1.0, (diff.max(), diff.mean())
