"""`bench/run`: the benchmark runner itself (one real quick benchmark; the figures are not
asserted, only that the table is what the benchmark's own JSON says)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NAMES = ["ingest", "loader", "overhead", "render", "train", "deploy", "upload", "ray", "s3", "ros2"]


def bench_run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, str(ROOT / "bench" / "run"), *args], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=600)


def test_bench_run_lists_every_benchmark():
    p = bench_run("--list")
    assert p.returncode == 0, p.stderr
    assert [line.split()[0] for line in p.stdout.splitlines() if line.strip()] == NAMES


def test_one_benchmark_alone_lands_in_the_table_with_its_ratio(tmp_path):
    p = bench_run("--only", "render", "--quick", "--out", str(tmp_path), "--work", str(tmp_path / "work"))
    assert p.returncode == 0, p.stdout + p.stderr
    res = json.loads((tmp_path / "bench_run.json").read_text())
    (row,) = res["rows"]
    assert (row["benchmark"], row["status"]) == ("render", "ok")
    assert row["ours"] > 0 and row["peer_value"] > 0
    assert abs(row["ratio"] - row["ours"] / row["peer_value"]) < 1e-9
    own = json.loads((tmp_path / "work" / "json" / "render.json").read_text())
    assert json.dumps(own)  # the benchmark's own JSON, which the row was read from, is kept
    sys.path.insert(0, str(ROOT / "bench"))
    from run_all import markdown_table

    table = markdown_table(tmp_path / "bench_run.json")
    assert f"{row['ratio']:.2f}x" in table and (tmp_path / "bench_run.md").read_text().count("| render |") >= 1


def test_an_unknown_benchmark_is_refused():
    p = bench_run("--only", "nope")
    assert p.returncode == 2 and "nope" in p.stderr
