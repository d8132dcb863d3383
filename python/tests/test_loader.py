"""collab.data: the torch Dataset over collab._core.FrameLoader and the per-actor weighted
sampler, on a tiny real dataset (recorded, then ingested by the real collab-data binary)."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from collab.data import actor_sample_weights, expected_actor_share

REPO_ROOT = Path(__file__).resolve().parents[2]
COLLAB_DATA = Path(os.environ.get("COLLAB_DATA_BIN", REPO_ROOT / "target" / "release" / "collab-data"))
SIZE = 8


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Two episodes (10 and 6 frames); every fourth step the expert's."""
    from collab.record import CameraSpec, Recorder

    if not COLLAB_DATA.exists():
        pytest.fail(f"{COLLAB_DATA} is missing: run scripts/setup.sh (it builds the workspace)")
    tmp = tmp_path_factory.mktemp("data")
    rng = np.random.default_rng(3)
    rec_path, root = tmp / "r.mcap", tmp / "ds"
    with Recorder(rec_path, recording_uid="loader-unit") as rec:
        for n in (10, 6):
            rec.start_episode(task="reach-v3", instruction="reach", fps=10.0, state_dim=3, action_dim=2,
                              cameras=[CameraSpec("main", SIZE, SIZE, "png")])
            for k in range(n):
                actor = "expert" if k % 4 == 3 else "policy"
                img = rng.integers(0, 256, size=(SIZE, SIZE, 3), dtype=np.uint8)
                rec.step(np.full(3, k, np.float32), np.array([k, -k], np.float32), actor=actor,
                         images={"main": img}, expert_kind="scripted" if actor == "expert" else "")
            rec.end_episode(success=False, reason="max_steps")
    proc = subprocess.run([str(COLLAB_DATA), "ingest", str(rec_path), "--dataset", str(root), "--quiet"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return root


def test_importing_collab_data_imports_neither_torch_nor_mujoco(subprocess_env):
    code = (
        "import sys, collab.data\n"
        "assert 'torch' not in sys.modules and 'mujoco' not in sys.modules, 'heavy import'\n"
        "assert collab.data.actor_sample_weights is not None\n"
        "collab.data.FrameLoader\n"
        "assert 'torch' not in sys.modules\n"
        "collab.data.FrameDataset\n"
        "assert 'torch' in sys.modules\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=subprocess_env)
    assert proc.returncode == 0, proc.stderr


def test_frame_dataset_batches_through_one_rust_call(dataset):
    import torch

    from collab.data import FrameDataset

    ds = FrameDataset(dataset, history=1, chunk=3)
    assert len(ds) == 16
    one = ds[9]
    assert one["observation.images.main"].shape == (2, SIZE, SIZE, 3)
    assert one["observation.images.main"].dtype == torch.uint8
    assert one["observation.state"].dtype == torch.float32 and one["observation.state"].shape == (2, 3)
    # Episode 0's last frame: the chunk runs past the end, padded with the last action.
    assert one["action_is_pad"].tolist() == [False, True, True]
    assert one["action"][:, 0].tolist() == [9.0, 9.0, 9.0]
    # Episode 1's first frame: the history is padded with the frame itself.
    first = ds[10]
    assert first["observation.state_is_pad"].tolist() == [True, False]
    assert first["observation.state"][:, 0].tolist() == [0.0, 0.0]
    batch = ds.__getitems__([3, 10, 15])
    raw = ds.loader.batch(np.array([3, 10, 15]))
    assert set(batch) == set(raw)
    for k, v in raw.items():
        assert isinstance(batch[k], torch.Tensor)
        np.testing.assert_array_equal(batch[k].numpy(), v)
    seen = [b["index"] for b in ds.dataloader(batch_size=5)]
    assert [len(s) for s in seen] == [5, 5, 5, 1]
    assert torch.cat(seen).tolist() == list(range(16))
    with pytest.raises(IndexError, match="position 16 out of range"):
        ds[16]
    again = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(again.__getitems__([4])["observation.images.main"].numpy(),
                                  ds.__getitems__([4])["observation.images.main"].numpy())


def test_selection_positions_map_to_the_selected_frames(dataset):
    from collab.data import FrameDataset

    ds = FrameDataset(f"{dataset}@HEAD", select={"actor": "expert"}, cameras=[])
    assert ds.indices.tolist() == [3, 7, 13]
    assert ds.actors().tolist() == [1, 1, 1]
    assert ds.__getitems__([0, 1, 2])["actor"].tolist() == [1, 1, 1]
    assert "observation.images.main" not in ds[0]


def test_actor_sample_weights():
    actors = np.array([0, 1, 0, 1, 1])
    np.testing.assert_array_equal(actor_sample_weights(actors, {"expert": 3.0}), [1, 3, 1, 3, 3])
    np.testing.assert_array_equal(actor_sample_weights(actors, {0: 0.5, "expert": 2}), [0.5, 2, 0.5, 2, 2])
    assert expected_actor_share(actors, {"expert": 2.0, "policy": 1.0}, "expert") == pytest.approx(6 / 8)
    with pytest.raises(ValueError, match="unknown actor 'robot'"):
        actor_sample_weights(actors, {"robot": 1.0})
    with pytest.raises(ValueError, match="finite and >= 0"):
        actor_sample_weights(actors, {"expert": -1.0})
    with pytest.raises(ValueError, match="weight 0"):
        actor_sample_weights(actors, {"expert": 0.0, "policy": 0.0})


def test_weighted_sampler_honours_the_weights_with_a_fixed_seed(dataset):
    from collab.data import ActorWeightedSampler, FrameDataset

    ds = FrameDataset(dataset, cameras=[])
    actors = ds.actors()
    assert int((actors == 1).sum()) == 3
    weights = {"expert": 5.0, "policy": 1.0}
    n = 20000
    sampler = ActorWeightedSampler(ds, weights, num_samples=n, seed=11)
    draws = np.array(list(sampler))
    assert len(draws) == len(sampler) == n
    expect = expected_actor_share(actors, weights, "expert")  # 15 / 28
    share = float((actors[draws] == 1).mean())
    assert abs(share - expect) < 0.02, (share, expect)
    # Within a class every frame is equally likely.
    counts = np.bincount(draws, minlength=len(ds))
    policy = counts[actors == 0] / n
    assert np.abs(policy - 1 / 28).max() < 0.01
    # Same seed, same draws; the next epoch continues the generator.
    assert list(ActorWeightedSampler(ds, weights, num_samples=50, seed=11)) == draws[:50].tolist()
    s2 = ActorWeightedSampler(ds, weights, num_samples=50, seed=11)
    assert list(s2) != list(s2)
    # Weight 0 drops an actor; without replacement each expert frame once.
    only = ActorWeightedSampler(actors, {"policy": 0.0}, num_samples=3, replacement=False, seed=0)
    assert sorted(only) == [3, 7, 13]
    with pytest.raises(ValueError, match="only 3 frames have non-zero weight"):
        ActorWeightedSampler(actors, {"policy": 0.0}, num_samples=4, replacement=False)
    # Through a DataLoader: batches drawn by the sampler, one Rust call each.
    loader = ds.dataloader(batch_size=64, sampler=ActorWeightedSampler(ds, weights, num_samples=2048, seed=1))
    got = np.concatenate([b["actor"].numpy() for b in loader])
    assert len(got) == 2048 and abs(float(got.mean()) - expect) < 0.04
