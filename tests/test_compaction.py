"""Compaction end to end, checked with LeRobot's own loader: after many small commits with
`collab-data compact` in between, the compacted version holds exactly the frames of the one
before it, every earlier version still checks out and loads with the same frames, a kill at
any point of a compaction leaves every version loadable, and `verify` passes."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import COLLAB_DATA, collab_data, collab_data_json
from test_versions import POINTS, assert_holds, ingest, lerobot, record


def compact(root: Path, env=None, check=True) -> subprocess.CompletedProcess:
    full_env = {k: v for k, v in os.environ.items() if k != "COLLAB_FAULT"}
    full_env.update(env or {})
    proc = subprocess.run([str(COLLAB_DATA), "compact", str(root), "--json"], capture_output=True, text=True,
                          env=full_env)
    if check and proc.returncode != 0:
        raise AssertionError(f"compact failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def data_files(root: Path) -> list[Path]:
    return sorted((root / "data").glob("*/*.parquet"))


def test_many_commits_with_compactions_every_version_loads_with_lerobot(tmp_path, rng):
    import json

    root = tmp_path / "ds"
    held = []  # the episodes HEAD held after each append, by version
    by_version = {}
    version = 0
    for i in range(24):
        held = held + record(tmp_path / f"r{i}.mcap", rng, [2 + i % 3] * (1 + i % 2), f"rec-{i}")
        ingest(root, tmp_path / f"r{i}.mcap")
        version += 1
        by_version[version] = held
        if i % 8 == 7:
            r = json.loads(compact(root).stdout)
            version += 1
            assert r["version"] == version and r["data_files_added"] >= 1, r
            by_version[version] = held
            # The live root is the compaction: a few files, the same frames.
            assert len(data_files(root)) < 4
            assert_holds(root, held)
    log = collab_data_json("log", root)
    assert log[0]["version"] == version
    assert [e["operation"] for e in log].count("compact") == 3
    assert collab_data_json("verify", root)["problems"] == []
    # Every version checks out; a sample (before and after each compaction, and others)
    # loads with LeRobot and holds exactly its frames.
    for v in range(1, version + 1):
        out = tmp_path / f"at-{v}"
        report = collab_data_json("checkout", f"{root}@{v}", "--out", out)
        assert report["version"] == v
        if v in (1, 5, 8, 9, 14, 17, 18, 26, 27) or v == version:
            assert_holds(out, by_version[v])
        if v in (8, 9, 27):
            assert collab_data("validate", out).returncode == 0


@pytest.mark.parametrize("point", ["stage", "after-commit", "mid-publish", "after-meta"])
def test_a_kill_during_compaction_leaves_every_version_loadable(point, tmp_path, rng):
    root = tmp_path / "ds"
    held, by_version = [], {}
    for i in range(4):
        held = held + record(tmp_path / f"r{i}.mcap", rng, [3, 2], f"rec-{i}")
        ingest(root, tmp_path / f"r{i}.mcap")
        by_version[i + 1] = held
    proc = compact(root, env={"COLLAB_FAULT": point}, check=False)
    assert proc.returncode < 0, f"{point}: expected an abort, got {proc.returncode}: {proc.stderr}"
    committed = POINTS.index(point) >= POINTS.index("after-commit")
    # The live root shows one whole version, the same frames either way.
    assert_holds(root, held)
    report = collab_data_json("verify", root)
    assert report["problems"] == [], report
    assert report["head"] == (5 if committed else 4)
    # The next writer (here a compaction again) finishes or redoes it.
    compact(root)
    assert_holds(root, held)
    assert collab_data_json("verify", root)["problems"] == []
    assert len(data_files(root)) == 1
    for v in range(1, 5):
        out = tmp_path / f"at-{v}"
        collab_data("checkout", f"{root}@{v}", "--out", out)
        assert_holds(out, by_version[v])


MANY = int(os.environ.get("COLLAB_MANY_COMMITS", "2000"))
COMPACT_EVERY = 250


def assert_loads(root: Path, episodes, rng) -> None:
    """LeRobot loads `root` and sees exactly `episodes` (uids, counts, every row of every data
    file), with a dozen frames compared value by value: the first, the last, ten at random."""
    ds = lerobot(root)
    assert ds.meta.total_episodes == len(episodes)
    assert list(ds.meta.episodes["collab/episode_uid"]) == [uid for uid, _, _ in episodes]
    frames = [(e, k) for e, (_, states, _) in enumerate(episodes) for k in range(len(states))]
    assert len(ds) == ds.hf_dataset.num_rows == len(frames)
    picks = {0, len(frames) - 1} | set(rng.integers(0, len(frames), 10).tolist())
    for i in sorted(picks):
        e, k = frames[i]
        item = ds[i]
        assert (int(item["episode_index"]), int(item["frame_index"]), int(item["index"])) == (e, k, i)
        np.testing.assert_array_equal(item["observation.state"].numpy(), episodes[e][1][k])
        np.testing.assert_array_equal(item["action"].numpy(), episodes[e][2][k])


@pytest.mark.slow
def test_2000_commits_with_compactions_every_version_checks_out_and_loads_with_lerobot(tmp_path, rng):
    """The issue's must-show, sized for CI's two cores: 2,000 commits (one `collab-data ingest`
    each) with a `collab-data compact` after every 250, then `verify` passes (it replays and
    checks every version), every version checks out (`collab-data checkout DIR@v`, through
    the log) holding as many episodes as it held as HEAD and ending with its newest one, and
    LeRobot loads a sample: the first and the last version, both sides of every compaction
    and 20 more at random (uids, counts, every row, a dozen frames value by value; the last
    one frame by frame). Every version checks out before `gc --pack-log`, every 50th after it.
    LeRobot on all 2,008 versions (about 3 s a load here) would take
    well over an hour on two cores."""
    import json
    import random
    import shutil

    import pyarrow.parquet as pq

    root = tmp_path / "ds"
    episodes = []  # every episode ingested, in order: (uid, states, actions)
    count = {}  # version -> episodes it holds
    boundaries = []  # (the version before a compaction, the compaction)
    version = 0
    rec = tmp_path / "r.mcap"
    for i in range(MANY):
        episodes += record(rec, rng, [2 + i % 2], f"rec-{i}")
        ingest(root, rec)
        version += 1
        count[version] = len(episodes)
        if i % COMPACT_EVERY == COMPACT_EVERY - 1:
            r = json.loads(compact(root).stdout)
            version += 1
            assert r["version"] == version, r
            count[version] = len(episodes)
            boundaries.append((version - 1, version))
    assert len(boundaries) == MANY // COMPACT_EVERY
    log = collab_data_json("log", root, "--limit", "1")
    assert log[0]["version"] == version
    assert collab_data_json("verify", root)["problems"] == []
    # The live root holds few files, not one per commit.
    assert len(data_files(root)) < 10
    uids = [u for u, _, _ in episodes]
    out = tmp_path / "at"

    def check_out(v):
        shutil.rmtree(out, ignore_errors=True)
        report = collab_data_json("checkout", f"{root}@{v}", "--out", out)
        assert (report["version"], report["episodes"]) == (v, count[v]), report
        newest = max((out / "meta" / "episodes").glob("*/*.parquet"))
        last = pq.read_table(newest, columns=["collab/episode_uid"]).column(0).to_pylist()[-1]
        assert last == uids[count[v] - 1], f"version {v}"

    # Every version, while its checkpoints are there (each replays at most 9 commits).
    for v in range(1, version + 1):
        check_out(v)
    # What collabd's maintenance does: pack the log (the replaced files stay, younger than
    # the grace period). Every check below then reads the packed commits from the segment.
    gc = collab_data_json("gc", root, "--pack-log")
    packed = gc["log_packed"]
    assert packed["segment"] and packed["commits_packed"] >= version - 10, gc
    assert packed["segment_bytes"] < packed["commit_bytes"] / 3, packed
    # verify replays every version again, now from the segment; gc kept only the newest two
    # checkpoints, so checking out version v replays v commits: every 50th one here (all
    # 2,000 would replay two million commits, most of this test's time).
    assert collab_data_json("verify", root)["problems"] == []
    for v in range(1, version + 1, 50):
        check_out(v)

    sample = {1, version} | {v for b in boundaries for v in b}
    sample |= set(random.Random(7).sample(range(1, version + 1), 20))
    for v in sorted(sample):
        shutil.rmtree(out, ignore_errors=True)
        collab_data("checkout", f"{root}@{v}", "--out", out)
        assert_loads(out, episodes[: count[v]], rng)
    assert_holds(root, episodes)


def test_a_packed_log_keeps_every_commit_hash_lineage_records_name(tmp_path, rng):
    """`gc --pack-log` empties the commit files it packs; the hash `collab train` records
    for a version (collab.train.lineage.commit_record) stays that of the bytes committed."""
    from collab.train.lineage import commit_record

    root = tmp_path / "ds"
    for i in range(12):
        record(tmp_path / f"r{i}.mcap", rng, [2], f"rec-{i}")
        ingest(root, tmp_path / f"r{i}.mcap")
    before = {v: commit_record(root, v) for v in range(1, 13)}
    gc = collab_data_json("gc", root, "--pack-log")
    assert gc["log_packed"]["commits_packed"] == 10, gc  # 1..=10, the newest checkpoint
    entry = Path(before[3]["log_entry"])
    assert entry.is_file() and entry.stat().st_size == 0
    after = {v: commit_record(root, v) for v in range(1, 13)}
    assert after == before
    assert all(r["txn"] and r["operation"] == "append" for r in after.values())
    assert collab_data_json("verify", root)["problems"] == []
