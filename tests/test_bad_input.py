"""Bad recordings: a clear error naming file, channel, episode and step; the dataset untouched."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from collab.record import CameraSpec, Recorder
from conftest import collab_data, collab_data_json, synthetic_frames, tree_digest

STEPS = 8


def start(rec: Recorder) -> str:
    return rec.start_episode(task="reach-v3", instruction="reach the goal position", fps=80.0,
                             robot_type="sawyer", source="test/bad-input", expert_kind="scripted",
                             schedule="fixed-interval:4", state_dim=39, action_dim=4,
                             cameras=[CameraSpec("main", 64, 64, "png")])


def good_step(rec: Recorder, rng, k: int, img, **overrides) -> None:
    kw = dict(state=rng.standard_normal(39).astype(np.float32), action=rng.uniform(-1, 1, 4).astype(np.float32),
              actor="policy", images={"main": img}, timestamp_s=k / 80.0)
    kw.update(overrides)
    rec.step(kw.pop("state"), kw.pop("action"), **kw)


def write_episodes(path: Path, rng, n: int, bad_step=None, **rec_kw) -> list[str]:
    """n episodes of STEPS steps; bad_step(rec, k, img) may write step k of the last episode itself."""
    uids = []
    with Recorder(path, **rec_kw) as rec:
        for e in range(n):
            uids.append(start(rec))
            for k, img in enumerate(synthetic_frames(rng, STEPS)):
                if bad_step is not None and e == n - 1 and bad_step(rec, k, img):
                    continue
                good_step(rec, rng, k, img)
            rec.end_episode(success=True, reason="success")
    return uids


@pytest.fixture
def dataset(tmp_path, rng):
    """A dataset that already holds accepted episodes, and its byte snapshot."""
    write_episodes(tmp_path / "good.mcap", rng, 2)
    root = tmp_path / "ds"
    collab_data("ingest", tmp_path / "good.mcap", "--dataset", root)
    return root


def at_step(n, fn):
    """A bad_step hook that replaces step n with fn(rec, k, img)."""
    def hook(rec, k, img):
        if k != n:
            return False
        fn(rec, k, img)
        return True
    return hook


def rng_vec(n, fill=None):
    v = np.random.default_rng(7).standard_normal(n).astype(np.float32)
    if fill is not None:
        v[fill[0]] = fill[1]
    return v


CASES = {
    # name: (hook for step 3 of the last episode, Recorder kwargs, expected reason fragment, channel)
    "wrong state length": (lambda rec, k, img: rec.step(rng_vec(38), rng_vec(4), actor="policy", images={"main": img},
                                                        timestamp_s=k / 80), "observation_state", "/collab/step"),
    "wrong action length": (lambda rec, k, img: rec.step(rng_vec(39), rng_vec(7), actor="policy", images={"main": img},
                                                         timestamp_s=k / 80), "action", "/collab/step"),
    "NaN in state": (lambda rec, k, img: rec.step(rng_vec(39, (5, np.nan)), rng_vec(4), actor="policy",
                                                  images={"main": img}, timestamp_s=k / 80), "NaN", "/collab/step"),
    "inf in action": (lambda rec, k, img: rec.step(rng_vec(39), rng_vec(4, (2, np.inf)), actor="policy",
                                                   images={"main": img}, timestamp_s=k / 80), "inf", "/collab/step"),
    "timestamp regression": (lambda rec, k, img: rec.step(rng_vec(39), rng_vec(4), actor="policy", images={"main": img},
                                                          timestamp_s=0.001), "timestamp", "/collab/step"),
    "image does not decode": (lambda rec, k, img: rec.step(rng_vec(39), rng_vec(4), actor="policy",
                                                           images={"main": b"\x89PNG\r\n\x1a\nnot really"},
                                                           timestamp_s=k / 80), "decode", "/camera/main"),
    "unknown schema": (lambda rec, k, img: rec.write_raw("/collab/step", "collab.v0.Step", b"\x08\x01"),
                       "schema", "/collab/step"),
    "unknown encoding": (lambda rec, k, img: rec.write_raw("/collab/step", "collab.v1.Step", b"{}",
                                                           message_encoding="cbor"), "encoding", "/collab/step"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_step_is_rejected_and_dataset_is_untouched(case, tmp_path, rng, dataset):
    hook, reason, channel = CASES[case]
    bad = tmp_path / "bad.mcap"
    uids = write_episodes(bad, rng, 2, bad_step=at_step(3, hook), validate=False)
    before = tree_digest(dataset)

    proc = collab_data("ingest", bad, "--dataset", dataset, check=False)

    assert proc.returncode != 0
    err = proc.stderr
    assert str(bad) in err and channel in err and uids[-1] in err and "step 3" in err, err
    assert reason.lower() in err.lower(), err
    assert tree_digest(dataset) == before


def test_missing_episode_end(tmp_path, rng, dataset):
    bad = tmp_path / "no-end.mcap"
    with Recorder(bad, validate=False, end_open_episode_on_close=False) as rec:
        uid = start(rec)
        for k, img in enumerate(synthetic_frames(rng, STEPS)):
            good_step(rec, rng, k, img)
    before = tree_digest(dataset)
    proc = collab_data("ingest", bad, "--dataset", dataset, check=False)
    assert proc.returncode != 0
    assert str(bad) in proc.stderr and uid in proc.stderr and "end" in proc.stderr.lower(), proc.stderr
    assert tree_digest(dataset) == before


def test_truncated_file_keeps_complete_episodes_and_reports_the_cut_one(tmp_path, rng, dataset):
    path = tmp_path / "cut.mcap"
    sizes, uids = [], []
    with Recorder(path) as rec:
        for _ in range(3):
            uids.append(start(rec))
            for k, img in enumerate(synthetic_frames(rng, STEPS)):
                good_step(rec, rng, k, img)
            rec.end_episode(success=True, reason="success")
            sizes.append(os.path.getsize(path))
    data = path.read_bytes()
    path.write_bytes(data[: (sizes[1] + sizes[2]) // 2])  # cut inside the third episode's chunk
    total_before = collab_data_json("info", dataset)["total_episodes"]

    proc = collab_data("ingest", path, "--dataset", dataset, "--json", check=False)

    assert proc.returncode == 0, proc.stderr
    assert str(path) in proc.stderr and "truncated" in proc.stderr.lower()
    episodes = collab_data_json("episodes", dataset)
    assert len(episodes) == total_before + 2
    assert [e["episode_uid"] for e in episodes[-2:]] == uids[:2]


def test_empty_file(tmp_path, dataset):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    before = tree_digest(dataset)
    proc = collab_data("ingest", empty, "--dataset", dataset, check=False)
    assert proc.returncode != 0 and str(empty) in proc.stderr and "empty" in proc.stderr.lower()
    assert tree_digest(dataset) == before


def test_directory_instead_of_a_file(tmp_path, dataset):
    folder = tmp_path / "recordings"
    (folder / "session.mcap").mkdir(parents=True)
    before = tree_digest(dataset)
    proc = collab_data("ingest", folder / "session.mcap", "--dataset", dataset, check=False)
    assert proc.returncode != 0 and "session.mcap" in proc.stderr and "not a regular file" in proc.stderr.lower()
    assert tree_digest(dataset) == before


def test_not_mcap(tmp_path, dataset):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"PK\x03\x04 this is a zip file, not MCAP" * 10)
    before = tree_digest(dataset)
    proc = collab_data("ingest", junk, "--dataset", dataset, check=False)
    assert proc.returncode != 0 and str(junk) in proc.stderr and "mcap" in proc.stderr.lower()
    assert tree_digest(dataset) == before
