"""Compaction end to end, checked with LeRobot's own loader: after many small commits with
`collab-data compact` in between, the compacted version holds exactly the frames of the one
before it, every earlier version still checks out and loads with the same frames, a kill at
any point of a compaction leaves every version loadable, and `verify` passes."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from conftest import COLLAB_DATA, collab_data, collab_data_json
from test_versions import POINTS, assert_holds, ingest, record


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
