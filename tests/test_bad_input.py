"""Bad recordings written with the Python recorder: each is rejected (exit 1) with its own error
kind and a message naming file, channel, episode and step; it lands in the quarantine with the
same reason; the dataset is byte-identical. Recordings that are well formed but do not fit the
dataset are rejected and quarantined the same way, and the good ones beside them still ingest."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from collab.record import CameraSpec, Recorder
from conftest import collab_data, collab_data_json, synthetic_frames

STEPS = 8


def start(rec: Recorder, state_dim: int = 39, cameras=None, fps: float = 80.0) -> str:
    return rec.start_episode(task="reach-v3", instruction="reach the goal position", fps=fps,
                             robot_type="sawyer", source="test/bad-input", expert_kind="scripted",
                             schedule="fixed-interval:4", state_dim=state_dim, action_dim=4,
                             cameras=cameras or [CameraSpec("main", 64, 64, "png")])


def good_step(rec: Recorder, rng, k: int, img, state_dim: int = 39, images=None) -> None:
    rec.step(rng.standard_normal(state_dim).astype(np.float32), rng.uniform(-1, 1, 4).astype(np.float32),
             actor="policy", images=images or {"main": img}, timestamp_s=k / 80.0)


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
            rec.end_episode(reason="timeout")
    return uids


def dataset_digest(root: Path) -> dict[str, str]:
    """sha256 of every file of the dataset, the live path LeRobot opens and the store beside it
    (`<root>.collab`, where a versioned dataset keeps its log), by path; links by target. The
    quarantine folder (`_collab/quarantine`) is left out: a rejected recording is meant to land
    there."""
    out = {}
    for top in (root, Path(f"{root}.collab")):
        if not top.exists():
            continue
        base = top.resolve()
        for p in sorted(base.rglob("*")):
            if "_collab/quarantine" in p.relative_to(base).as_posix():
                continue
            key = f"{top.name}/{p.relative_to(base)}"
            if p.is_symlink():
                out[key] = "-> " + os.readlink(p)
            elif p.is_file():
                out[key] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture
def dataset(tmp_path, rng):
    """A dataset that already holds accepted episodes."""
    write_episodes(tmp_path / "good.mcap", rng, 2)
    root = tmp_path / "ds"
    collab_data("ingest", tmp_path / "good.mcap", "--dataset", root)
    return root


def ingest_rejected(path: Path, dataset: Path) -> tuple[dict, str]:
    """Ingests one bad recording: exit 1, one rejected row, the dataset byte-identical, the
    recording in the quarantine with the same kind and message. Returns (row, stderr)."""
    before = dataset_digest(dataset)
    proc = collab_data("ingest", path, "--dataset", dataset, "--json", check=False)
    assert proc.returncode == 1, proc.stderr
    report = json.loads(proc.stdout)
    q = Path(report["quarantine"])
    (row,) = report["recordings"]
    assert row["status"] == "rejected", row
    assert row["error"].startswith(f"{path}: "), row["error"]
    assert f"error: {row['error']}" in proc.stderr, proc.stderr
    assert report["version"] is None and report["episodes_added"] == 0 and report["commits"] == []
    assert dataset_digest(dataset) == before
    assert row["quarantined"] == str(q / path.name) and not path.exists()
    reason = json.loads((q / f"{path.name}.reason.json").read_text())
    assert reason["kind"] == row["error_kind"] and reason["message"] == row["error"], reason
    assert reason["original_path"] == str(path)
    return row, proc.stderr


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


def raw_step(state_n=39, action_n=4, image=None, ts=None, **kw):
    def write(rec, k, img):
        rec.step(rng_vec(state_n, kw.get("state_fill")), rng_vec(action_n, kw.get("action_fill")), actor="policy",
                 images={"main": img if image is None else image}, timestamp_s=k / 80 if ts is None else ts)
    return write


CASES = {
    # name: (hook writing step 3 of the last episode, kind, message text, channel)
    "wrong state length": (raw_step(state_n=38), "wrong_length", "observation_state has length 38, expected 39",
                           "/collab/step"),
    "wrong action length": (raw_step(action_n=7), "wrong_length", "action has length 7, expected 4", "/collab/step"),
    "NaN in state": (raw_step(state_fill=(5, np.nan)), "non_finite", "observation_state[5] is NaN", "/collab/step"),
    "inf in action": (raw_step(action_fill=(2, np.inf)), "non_finite", "action[2] is inf", "/collab/step"),
    "timestamp regression": (raw_step(ts=0.001), "timestamp_not_increasing",
                             "timestamp_s 0.001 is not after the previous step's 0.025", "/collab/step"),
    "image does not decode": (raw_step(image=b"\x89PNG\r\n\x1a\nnot really"), "image_decode", "image does not decode",
                              "/camera/main"),
    "unknown schema": (lambda rec, k, img: rec.write_raw("/collab/step", "collab.v0.Step", b"\x08\x01"),
                       "unknown_schema", 'unknown schema "collab.v0.Step" (expected "collab.v1.Step")', "/collab/step"),
    "unknown encoding": (lambda rec, k, img: rec.write_raw("/collab/step", "collab.v1.Step", b"{}",
                                                           message_encoding="cbor"),
                         "unsupported_encoding", 'unsupported message encoding "cbor" (expected "protobuf")',
                         "/collab/step"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_step_is_rejected_and_dataset_is_untouched(case, tmp_path, rng, dataset):
    hook, kind, text, channel = CASES[case]
    bad = tmp_path / "bad.mcap"
    uids = write_episodes(bad, rng, 2, bad_step=at_step(3, hook), validate=False)

    row, _ = ingest_rejected(bad, dataset)

    assert row["error_kind"] == kind and row["stage"] == "read", row
    assert row["error"].startswith(f"{bad}: channel {channel}, episode {uids[-1]}, step 3: "), row["error"]
    assert text in row["error"], row["error"]
    assert row["location"] == {"channel": channel, "episode": uids[-1], "step": 3, "field": None}


def test_missing_episode_end(tmp_path, rng, dataset):
    bad = tmp_path / "no-end.mcap"
    with Recorder(bad, validate=False, end_open_episode_on_close=False) as rec:
        uid = start(rec)
        for k, img in enumerate(synthetic_frames(rng, STEPS)):
            good_step(rec, rng, k, img)
    row, _ = ingest_rejected(bad, dataset)
    assert row["error_kind"] == "missing_episode_end", row
    assert row["error"].startswith(f"{bad}: channel /collab/episode, episode {uid}: episode has no end"), row["error"]


def test_truncated_file_keeps_complete_episodes_and_reports_the_cut_one(tmp_path, rng, dataset):
    path = tmp_path / "cut.mcap"
    sizes, uids = [], []
    with Recorder(path) as rec:
        for _ in range(3):
            uids.append(start(rec))
            for k, img in enumerate(synthetic_frames(rng, STEPS)):
                good_step(rec, rng, k, img)
            rec.end_episode(reason="timeout")
            sizes.append(os.path.getsize(path))
    data = path.read_bytes()
    path.write_bytes(data[: (sizes[1] + sizes[2]) // 2])  # cut inside the third episode's chunk
    total_before = collab_data_json("info", dataset)["total_episodes"]

    proc = collab_data("ingest", path, "--dataset", dataset, "--json", check=False)

    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    (row,) = report["recordings"]
    assert (row["status"], row["error_kind"]) == ("truncated", "truncated")
    assert (row["episodes"], row["episodes_added"]) == (2, 2)
    assert row["error"].startswith(f"{path}: ") and "truncated: file ends at byte" in row["error"], row["error"]
    assert row.get("quarantined") is None and path.exists(), "a truncated recording is never quarantined"
    assert f"warning: {row['error']}" in proc.stderr, proc.stderr
    assert report["episodes_added"] == 2 and report["frames_added"] == 2 * STEPS
    episodes = collab_data_json("episodes", dataset)
    assert len(episodes) == total_before + 2
    assert [e["episode_uid"] for e in episodes[-2:]] == uids[:2]


def test_empty_file(tmp_path, dataset):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    row, _ = ingest_rejected(empty, dataset)
    assert row["error_kind"] == "empty_file" and row["error"] == f"{empty}: empty file", row


def test_directory_instead_of_a_file(tmp_path, dataset):
    folder = tmp_path / "recordings"
    (folder / "session.mcap").mkdir(parents=True)
    row, _ = ingest_rejected(folder / "session.mcap", dataset)
    assert row["error_kind"] == "not_a_file", row
    assert row["error"] == f"{folder / 'session.mcap'}: not a regular file (a directory)", row["error"]


def test_not_mcap(tmp_path, dataset):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"PK\x03\x04 this is a zip file, not MCAP" * 10)
    row, _ = ingest_rejected(junk, dataset)
    assert row["error_kind"] == "not_mcap", row
    assert row["error"].startswith(f"{junk}: not an MCAP file: bad magic"), row["error"]


def write_one(path: Path, rng, *, state_dim=39, cameras=None, fps=80.0, steps=STEPS, validate=True) -> str:
    """One episode; `cameras` maps name -> (w, h); an episode of 0 steps is written raw."""
    cams = cameras or {"main": (64, 64)}
    specs = [CameraSpec(n, w, h, "png") for n, (w, h) in cams.items()]
    with Recorder(path, validate=validate) as rec:
        uid = start(rec, state_dim=state_dim, cameras=specs, fps=fps)
        for k, img in enumerate(synthetic_frames(rng, steps)):
            good_step(rec, rng, k, img, state_dim=state_dim,
                      images={n: img[:h, :w] for n, (w, h) in cams.items()})
        rec.end_episode(reason="timeout")
    return uid


def test_recordings_the_dataset_refuses_are_quarantined_and_the_good_one_ingests(tmp_path, rng, dataset):
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    good = write_one(inbox / "a-good.mcap", rng)
    refused = {
        # file: (episode uid, kind, stage, dataset error kind, message text)
        "b-state.mcap": (write_one(inbox / "b-state.mcap", rng, state_dim=12), "incompatible_episode", "dataset",
                         "feature_mismatch", "`observation.state` shape [39] (dataset) vs [12] (episode)"),
        "c-cameras.mcap": (write_one(inbox / "c-cameras.mcap", rng, cameras={"main": (64, 64), "wrist": (64, 64)}),
                           "incompatible_episode", "dataset", "feature_mismatch",
                           "`observation.images.wrist` not in the dataset"),
        "d-shape.mcap": (write_one(inbox / "d-shape.mcap", rng, cameras={"main": (32, 32)}), "incompatible_episode",
                         "dataset", "feature_mismatch",
                         "`observation.images.main` shape [64, 64, 3] (dataset) vs [32, 32, 3] (episode)"),
        "e-fps.mcap": (write_one(inbox / "e-fps.mcap", rng, fps=40.0), "incompatible_episode", "dataset",
                       "feature_mismatch", "fps 80 (dataset) vs 40 (episode)"),
        "f-zero-steps.mcap": (write_one(inbox / "f-zero-steps.mcap", rng, steps=0, validate=False), "empty_episode",
                              "read", None, "episode has no steps"),
        "g-fractional-fps.mcap": (write_one(inbox / "g-fractional-fps.mcap", rng, fps=29.97, validate=False),
                                  "bad_fps", "read", None, "fps is 29.97, must be a whole number"),
    }
    episodes_before = [e["episode_uid"] for e in collab_data_json("episodes", dataset)]

    proc = collab_data("ingest", inbox, "--dataset", dataset, "--json", check=False)

    assert proc.returncode == 1, proc.stderr
    report = json.loads(proc.stdout)
    rows = {Path(r["path"]).name: r for r in report["recordings"]}
    assert rows["a-good.mcap"]["status"] == "ingested" and rows["a-good.mcap"]["episodes_added"] == 1
    assert report["episodes_added"] == 1 and len(report["commits"]) == 1 and report["failure"] is None
    q = Path(report["quarantine"])
    for name, (uid, kind, stage, ds_kind, text) in refused.items():
        row = rows[name]
        assert (row["status"], row["error_kind"], row["stage"]) == ("rejected", kind, stage), (name, row)
        assert row.get("dataset_error_kind") == ds_kind, (name, row)
        assert row["error"].startswith(f"{inbox / name}: channel /collab/episode, episode {uid}: "), row["error"]
        assert text in row["error"], (name, row["error"])
        assert row["location"]["episode"] == uid
        assert f"error: {row['error']}" in proc.stderr
        reason = json.loads((q / f"{name}.reason.json").read_text())
        assert (reason["kind"], reason["message"], reason["episode"]) == (kind, row["error"], uid), reason
        assert (q / name).is_file() and not (inbox / name).exists()
    # The good one is in, nothing else is, and the dataset is valid.
    episodes = [e["episode_uid"] for e in collab_data_json("episodes", dataset)]
    assert episodes == episodes_before + [good]
    assert collab_data("validate", dataset).returncode == 0
    assert sorted(p.name for p in inbox.iterdir()) == ["a-good.mcap"]
