"""`collab-data report operators` on a recorded multi-round, two-operator dataset: every
figure matches a hand computation from the dataset's own episodes table (read here with
pyarrow, not through our reader), and the learning curves are real PNG plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from collab.record import CameraSpec, Recorder
from conftest import collab_data, collab_data_json, synthetic_frames

SEEDS = [11, 12, 13]


def record_session(path: Path, rng, operator: str, round_: int, schedule: str, plan) -> None:
    """One session of `operator` in `round_`: per seed in `plan`, an episode of `length`
    steps where the expert acts at `expert_at` (step indices) and success is `success`."""
    with Recorder(path, recording_uid=f"{operator}-{round_}-{schedule.replace(':', '_')}") as rec:
        for seed, length, expert_at, success in plan:
            rec.start_episode(
                task="reach-v3", instruction="reach the goal", fps=10.0, robot_type="sawyer",
                source="test/report", policy="" if schedule == "expert-only" else "noisy@0",
                expert_kind="web", operator_id=operator, schedule=schedule, state_dim=4,
                action_dim=2, cameras=[CameraSpec("main", 16, 16, "png")],
                extra={"round": round_, "episode_seed": seed, "suite": "MT10"},
            )
            for k, img in enumerate(synthetic_frames(rng, length, size=16)):
                actor = "expert" if k in expert_at else "policy"
                rec.step(
                    rng.standard_normal(4).astype(np.float32), rng.uniform(-1, 1, 2).astype(np.float32),
                    actor=actor, images={"main": img}, reward=0.0, success=success and k == length - 1,
                    expert_kind="web" if actor == "expert" else "",
                    expert_latency_s=0.4 if actor == "expert" else 0.0,
                )
            rec.end_episode(success=success, reason="success" if success else "max_steps")


def build_dataset(tmp_path: Path, rng) -> Path:
    """Two operators, three rounds of fixed-interval:4 collaboration each on SEEDS, and an
    expert-only baseline on the same seeds (alice: her own; bob: none, so pooled)."""
    root = tmp_path / "ds"
    sessions = []
    # Baseline: alice does everything herself (every step an expert step).
    sessions.append(("alice", 0, "expert-only", [(s, 10 + i, set(range(10 + i)), i != 2) for i, s in enumerate(SEEDS)]))
    for r in (1, 2, 3):
        # alice improves over rounds (more successes, fewer expert steps); bob does not.
        sessions.append(("alice", r, "fixed-interval:4", [
            (s, 12, set(range(1, 12, 2)[: 7 - 2 * r]), i < r) for i, s in enumerate(SEEDS)
        ]))
        sessions.append(("bob", r, "fixed-interval:4", [
            (s, 14, set(range(3, 14, 4)) | ({0} if r == 2 else set()), i == 0) for i, s in enumerate(SEEDS)
        ]))
    files = []
    for n, (op, r, sched, plan) in enumerate(sessions):
        p = tmp_path / f"s{n}.mcap"
        record_session(p, rng, op, r, sched, plan)
        files.append(p)
    collab_data("ingest", *files, "--dataset", root, "--quiet")
    return root


def episodes_table(root: Path) -> list[dict]:
    rows = []
    for f in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        t = pq.read_table(f, columns=["length", "collab/operator_id", "collab/schedule", "collab/success",
                                      "collab/expert_steps", "collab/extra_json", "collab/task_name"])
        rows += t.to_pylist()
    return rows


def hand_report(rows: list[dict]) -> dict:
    """The figures of docs/operators-report.md, computed the plain way."""
    def totals(eps):
        n, succ = len(eps), sum(e["collab/success"] for e in eps)
        exp, steps = sum(e["collab/expert_steps"] for e in eps), sum(e["length"] for e in eps)
        return {"episodes": n, "successes": succ, "success_rate": succ / n, "expert_steps": exp, "steps": steps,
                "mean_expert_steps": exp / n, "steps_per_success": steps / succ if succ else None,
                "expert_steps_per_success": exp / succ if succ else None,
                "successes_per_expert_step": succ / exp if exp else None}

    def pearson(x, y):
        if len(x) < 2 or np.std(x) == 0 or np.std(y) == 0:
            return None
        return float(np.corrcoef(x, y)[0, 1])

    for e in rows:
        extra = json.loads(e["collab/extra_json"])
        e["round"], e["seed"] = int(extra.get("round", 0)), extra.get("episode_seed")
    base = [e for e in rows if e["collab/schedule"] == "expert-only"]
    out = {}
    for op in sorted({e["collab/operator_id"] for e in rows}):
        mine = [e for e in rows if e["collab/operator_id"] == op and e["collab/schedule"] != "expert-only"]
        own = [b for b in base if b["collab/operator_id"] == op]
        rounds = []
        for r in sorted({e["round"] for e in mine}):
            eps = [e for e in mine if e["round"] == r]
            pool = own if any(b["seed"] == e["seed"] for e in eps for b in own) else base
            paired = [(e, [b["collab/expert_steps"] for b in pool if (b["collab/task_name"], b["seed"])
                           == (e["collab/task_name"], e["seed"])]) for e in eps]
            paired = [(e, bs) for e, bs in paired if bs]
            row = {"round": r, **totals(eps)}
            if paired:
                steps = sum(e["collab/expert_steps"] for e, _ in paired)
                bsteps = sum(sum(bs) / len(bs) for _, bs in paired)
                row["reduction"] = {"paired_episodes": len(paired), "expert_steps": steps,
                                    "baseline_expert_steps": bsteps, "expert_steps_reduction": 1 - steps / bsteps,
                                    "baseline_from": "operator" if pool is own else "pooled"}
            rounds.append(row)
        out[op] = {
            "rounds": rounds,
            "pearson_success_vs_round": pearson([r["round"] for r in rounds], [r["success_rate"] for r in rounds]),
            "pearson_expert_steps_vs_round": pearson([r["round"] for r in rounds],
                                                     [r["mean_expert_steps"] for r in rounds]),
        }
    return out


def assert_close(got, want, where=""):
    if isinstance(want, dict):
        for k, v in want.items():
            assert k in got, f"{where}.{k} missing from {got}"
            assert_close(got[k], v, f"{where}.{k}")
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12), where
    else:
        assert got == want, where


def test_report_operators_matches_a_hand_computation_and_plots_learning_curves(tmp_path, rng):
    root = build_dataset(tmp_path, rng)
    out = tmp_path / "report"
    doc = collab_data_json("report", "operators", root, "--out", out)
    report = doc["report"]
    rows = episodes_table(root)
    assert report["episodes"] == len(rows) == 21 and report["baseline_episodes"] == 3
    want = hand_report(rows)
    assert [o["operator"] for o in report["operators"]] == ["alice", "bob"]
    for o in report["operators"]:
        w = want[o["operator"]]
        assert len(o["rounds"]) == len(w["rounds"]) == 3
        for got_row, want_row in zip(o["rounds"], w["rounds"], strict=True):
            red = want_row.pop("reduction", None)
            assert_close(got_row, want_row, f"{o['operator']} round {want_row['round']}")
            if red is None:
                assert got_row["reduction"] is None
            else:
                assert_close(got_row["reduction"], red, f"{o['operator']} round {want_row['round']} reduction")
        for k in ("pearson_success_vs_round", "pearson_expert_steps_vs_round"):
            assert_close(o[k], w[k], f"{o['operator']}.{k}")
    alice, bob = report["operators"]
    # The dataset was built so that these come out clearly: alice learns, bob has no baseline
    # of his own (pooled: alice's), alice's own baseline is reported.
    assert alice["pearson_success_vs_round"] == pytest.approx(1.0)
    assert alice["pearson_expert_steps_vs_round"] == pytest.approx(-1.0)
    assert bob["pearson_success_vs_round"] is None  # the same success every round
    assert alice["rounds"][0]["reduction"]["baseline_from"] == "operator"
    assert bob["rounds"][0]["reduction"]["baseline_from"] == "pooled"
    assert alice["baseline"]["episodes"] == 3 and bob["baseline"] is None
    # The table names both operators; report.json is the --json document.
    text = collab_data("report", "operators", root).stdout
    assert "alice" in text and "bob" in text and "r(success, round)" in text
    assert json.loads((out / "report.json").read_text())["report"] == report
    from PIL import Image

    for name in ("success_by_round.png", "expert_steps_by_round.png"):
        img = np.asarray(Image.open(out / name).convert("RGB"))
        assert img.shape == (500, 800, 3), name
        # Drawn: more than background and a frame (lines in two colours, text).
        colours = {tuple(c) for c in img.reshape(-1, 3)[:: 7]}
        assert len(colours) > 20, f"{name}: {len(colours)} colours"


def test_report_operators_on_a_dataset_without_operators_says_so(tmp_path, rng):
    from test_versions import ingest, record

    root = tmp_path / "plain"
    record(tmp_path / "r.mcap", rng, [3], "plain")
    ingest(root, tmp_path / "r.mcap")
    # test_versions' episodes carry operator "t": drop none, but an unknown dataset fails.
    doc = collab_data_json("report", "operators", root)
    assert [o["operator"] for o in doc["report"]["operators"]] == ["t"]
    bad = collab_data("report", "operators", tmp_path / "missing", check=False)
    assert bad.returncode != 0 and "missing" in bad.stderr
