"""`collab reproduce`: the paper's experiments end to end on tiny configurations (real MetaWorld
episodes, the real CLI, collabd's real scheduler for `learning`), and their arithmetic checked
against the evaluation files they were computed from."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
TASKS = ["reach-v3", "drawer-close-v3"]


def collab(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "collab", *map(str, args)], capture_output=True, text=True, env=ENV,
                       cwd=ROOT)
    if check and p.returncode != 0:
        raise AssertionError(f"collab {' '.join(map(str, args))} exited {p.returncode}:\n{p.stderr[-3000:]}")
    return p


def table2(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return collab("reproduce", "table2", "--models", "noisy-scripted", "--tasks", *TASKS, "--episodes-per-task", "2",
                  "--n", "8,4,1", "--max-steps", "80", "--workers", "1", "--no-progress", "--out", out, *extra)


@pytest.fixture(scope="module")
def t2(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("table2")
    table2(out)
    return out


def _eval(out: Path, mode: str) -> dict:
    return json.loads((out / "evals" / "noisy-scripted" / f"{mode.replace(':', '')}.json").read_text())


def test_table2_writes_its_table_plot_and_every_evaluation(t2):
    assert sorted(p.name for p in (t2 / "evals" / "noisy-scripted").iterdir()) == [
        "collab1.json", "collab4.json", "collab8.json", "policy.json"]
    png = (t2 / "success_vs_n.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    r = json.loads((t2 / "results.json").read_text())
    assert r["schema"] == "collab.reproduce.table2.v1"
    assert r["config"]["ns"] == [8, 4, 1] and r["config"]["command"].startswith("collab reproduce table2")
    md = (t2 / "table.md").read_text()
    # The success-vs-N table has the policy-alone row and one row per N; Table II one row per
    # task, then the mean and the improvement rows.
    for row in ("| policy alone |", "| N=8 |", "| N=4 |", "| N=1 |", "| reach-v3 |", "| drawer-close-v3 |",
                "| **mean** |", "| **improvement** |"):
        assert md.count(row) == 1, row
    # every evaluation ran on the same episodes (pairable by task, variant and seed)
    keys = {m: [(e["task"], e["variant"], e["seed"]) for e in _eval(t2, m)["episodes"]]
            for m in ("policy", "collab:8", "collab:4", "collab:1")}
    assert len({tuple(v) for v in keys.values()}) == 1 and len(keys["policy"]) == 4


def test_table2_arithmetic_follows_from_the_episodes(t2):
    r = json.loads((t2 / "results.json").read_text())["models"]["noisy-scripted"]

    def mean_over_tasks(mode):
        eps = _eval(t2, mode)["episodes"]
        rates = [sum(e["success"] for e in eps if e["task"] == t) / sum(e["task"] == t for e in eps) for t in TASKS]
        return sum(rates) / len(rates)

    alone = mean_over_tasks("policy")
    assert r["alone"]["success"] == pytest.approx(alone)
    for n in (8, 4, 1):
        eps = _eval(t2, f"collab:{n}")["episodes"]
        row = r["n"][str(n)]
        assert row["success"] == pytest.approx(mean_over_tasks(f"collab:{n}"))
        assert row["improvement"] == pytest.approx(mean_over_tasks(f"collab:{n}") - alone)
        share = sum(e["expert_steps"] for e in eps) / sum(e["steps"] for e in eps)
        assert row["expert_share"] == pytest.approx(share)
        # the fixed schedule: step k is the expert's iff k % (N+1) == N
        assert sum(e["expert_steps"] for e in eps) == sum(e["steps"] // (n + 1) for e in eps)
        assert row["schedule_share"] == pytest.approx(1 / (n + 1))
    per_task = r["per_task"]
    assert r["table"]["improvement"] == pytest.approx(
        sum(v["collab"] for v in per_task.values()) / 2 - sum(v["alone"] for v in per_task.values()) / 2)
    md = (t2 / "table.md").read_text()
    assert f"| **improvement** |  | {r['table']['improvement']:+.3f} |" in md
    assert f"| N=4 | {r['n']['4']['success']:.1%}" in md


def test_table2_reuses_its_evaluations_and_reruns_a_changed_one(t2, tmp_path):
    before = {p.name: p.stat().st_mtime_ns for p in (t2 / "evals" / "noisy-scripted").iterdir()}
    table2(t2)
    assert {p.name: p.stat().st_mtime_ns for p in (t2 / "evals" / "noisy-scripted").iterdir()} == before
    # an evaluation made by an older environment wrapper is made again
    stale = t2 / "evals" / "noisy-scripted" / "collab4.json"
    d = json.loads(stale.read_text())
    assert d["config"]["env"]["revision"] >= 2
    d["config"]["env"]["revision"] = 1
    stale.write_text(json.dumps(d))
    table2(t2)
    assert json.loads(stale.read_text())["config"]["env"]["revision"] >= 2
    before = {p.name: p.stat().st_mtime_ns for p in (t2 / "evals" / "noisy-scripted").iterdir()}
    # another noise level is another policy: every evaluation runs again
    table2(t2, "--noise-std", "0.5")
    after = {p.name: p.stat().st_mtime_ns for p in (t2 / "evals" / "noisy-scripted").iterdir()}
    assert all(after[k] != before[k] for k in before)
    assert _eval(t2, "policy")["config"]["policy_kwargs"] == {"noise_std": 0.5}


def test_bad_reproduce_input_names_the_flag():
    p = collab("reproduce", "table2", "--n", "4,0", "--out", "/tmp/x", check=False)
    assert p.returncode == 2 and "--n '0'" in p.stderr
    p = collab("reproduce", "table2", "--n", "8,4", "--table-n", "2", "--out", "/tmp/x", check=False)
    assert p.returncode == 2 and "--table-n 2 is not one of --n [8, 4]" in p.stderr
    p = collab("reproduce", "table2", "--models", "a=noisy-scripted,a=scripted", "--out", "/tmp/x", check=False)
    assert p.returncode == 2 and "two models are labelled ['a']" in p.stderr
    p = collab("reproduce", "table2", "--models", "noisy-scripted", check=False)
    assert p.returncode == 2 and "--out DIR is required" in p.stderr
    p = collab("reproduce", "learning", "--models", "noisy-scripted", "--out", "/tmp/x", check=False)
    assert p.returncode == 2 and "re-tunes trained checkpoints" in p.stderr


def test_adaptive_refuses_a_policy_that_cannot_say_how_unsure_it_is(tmp_path):
    p = collab("reproduce", "adaptive", "--models", "noisy-scripted", "--tasks", "reach-v3", "--episodes-per-task", "1",
               "--max-steps", "20", "--workers", "1", "--no-progress", "--out", tmp_path, check=False)
    assert p.returncode == 2, p.stderr
    assert "--mode adaptive:0.2" in p.stderr and "has no uncertainty(observation)" in p.stderr
    assert not (tmp_path / "results.json").exists()


def test_the_paired_interval_and_mcnemar_against_scipy():
    from scipy.stats import binomtest

    from collab.reproduce.stats import mcnemar_exact_p, paired_difference

    def eps(successes):
        return [{"task": "t", "variant": i, "seed": i, "success": s} for i, s in enumerate(successes)]

    a = [1] * 30 + [1] * 9 + [0] * 3 + [0] * 8  # both 30, a only 9, b only 3, neither 8
    b = [1] * 30 + [0] * 9 + [1] * 3 + [0] * 8
    d = paired_difference(eps(a), eps(b))
    assert (d["pairs"], d["both"], d["first_only"], d["second_only"], d["neither"]) == (50, 30, 9, 3, 8)
    assert d["difference"] == pytest.approx((9 - 3) / 50)
    lo, hi = d["ci95"]
    assert -1 <= lo < d["difference"] < hi <= 1
    assert d["p_mcnemar"] == pytest.approx(binomtest(3, 12, 0.5).pvalue)
    # swapping the arms negates the difference and mirrors the interval
    r = paired_difference(eps(b), eps(a))
    assert r["difference"] == pytest.approx(-d["difference"])
    assert r["ci95"] == pytest.approx([-hi, -lo])
    # no discordant pair: no evidence either way
    same = paired_difference(eps(a), eps(a))
    assert same["difference"] == 0 and same["p_mcnemar"] == 1.0 and same["ci95"][0] < 0 < same["ci95"][1]
    assert mcnemar_exact_p(0, 6) == pytest.approx(binomtest(0, 6, 0.5).pvalue)
    # only the episodes both ran are paired
    assert paired_difference(eps(a)[:10], eps(b))["pairs"] == 10


def test_the_trend_check_flags_a_fall_outside_the_intervals():
    from collab.reproduce.stats import monotone_within_intervals

    ok = monotone_within_intervals([(8, 0.5, 0.3, 0.7), (4, 0.45, 0.25, 0.65), (1, 0.9, 0.7, 0.97)])
    assert ok["monotone_within_intervals"] and ok["point_drops"] == [[8, 4]]
    bad = monotone_within_intervals([(8, 0.9, 0.8, 0.95), (1, 0.2, 0.1, 0.35)])
    assert not bad["monotone_within_intervals"] and bad["violations"] == [[8, 1]]


def test_results_page_embeds_what_was_measured_and_names_what_was_not(t2, tmp_path):
    bench = tmp_path / "bench_run.json"
    (tmp_path / "bench_run.md").write_text("# Benchmarks\n\n| benchmark | ratio |\n| --- | --- |\n| ingest | 5.0x |\n")
    page = tmp_path / "docs" / "results.md"
    collab("reproduce", "results", "--out", page, "--table2", t2, "--learning", tmp_path / "none",
           "--adaptive", tmp_path / "none", "--bench", bench, "--earlier", t2)
    text = page.read_text()
    # an earlier run is shown after its own experiment's main one, under its folder's name
    assert text.index(f"### Also: `{t2}`") > text.index("## The paper's Table II")
    assert text.index(f"### Also: `{t2}`") < text.index("## Bi-directional learning")
    assert (t2 / "table.md").read_text().strip() in text
    assert "Made by `collab reproduce table2 --models noisy-scripted" in text
    assert f"]({os.path.relpath(t2 / 'success_vs_n.png', page.parent)})" in text
    assert text.count("Not measured yet") == 2 and "| ingest | 5.0x |" in text
    assert "environment revision" not in text  # made by the current wrapper
    span = json.loads((t2 / "results.json").read_text())["measured"]
    assert f"Evaluations run {span[0]} to {span[1]}, assembled" in text and span[0] <= span[1]
    r = json.loads((t2 / "results.json").read_text())
    assert r["env_revisions"] == [2]
    r["env_revisions"] = [1]
    old = tmp_path / "old-table2"
    old.mkdir()
    (old / "results.json").write_text(json.dumps(r))
    (old / "table.md").write_text("old table\n")
    collab("reproduce", "results", "--out", page, "--table2", old, "--learning", tmp_path / "none",
           "--adaptive", tmp_path / "none", "--bench", bench)
    assert "made with environment revision 1; the current one is 2" in page.read_text()
    assert not math.isnan(json.loads((t2 / "results.json").read_text())["models"]["noisy-scripted"]["alone"]["success"])


def tiny_checkpoint(path: Path, head: str = "continuous") -> Path:
    """An untrained 32 px proprio VLA (what collabd fine-tunes in the learning test)."""
    pytest.importorskip("torch")
    from collab.policies.vla import build_model, make_config, save_checkpoint

    stats = {
        "action": {"mean": [0.0] * 4, "std": [0.5] * 4, "min": [-1.0] * 4, "max": [1.0] * 4},
        "observation.state": {"mean": [0.0, 0.6, 0.2, 0.5], "std": [0.1, 0.1, 0.05, 0.3],
                              "min": [-0.5, 0.4, 0.05, 0.0], "max": [0.5, 0.9, 0.3, 1.0]},
    }
    vla = make_config(head, tasks=["reach the goal position"], state_dim=4, action_dim=4, image_size=32,
                      d_model=32, encoder_widths=[8, 16], encoder_pool=2, encoder_out_dim=32, head_hidden=32)
    return save_checkpoint(path, build_model(vla, stats, seed=0), vla, stats, {"test": True})


def test_learning_runs_through_collabds_scheduler_and_pairs_before_with_after(tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "ckpt")
    demos = tmp_path / "demos"
    got = collab("collect", "--tasks", "reach-v3", "--episodes-per-task", "3", "--image-size", "32", "--state",
                 "proprio", "--max-steps", "30", "--workers", "1", "--no-progress", "--json", "--out", demos)
    demo_steps = json.loads(got.stdout)["total"]["steps"]
    out = tmp_path / "learning"
    collab("reproduce", "learning", "--models", f"tiny=ckpt:{ckpt}", "--tasks", "reach-v3", "--episodes-per-task", "2",
           "--collab-per-task", "2", "--finetune-steps", "3", "--batch", "8", "--max-steps", "30", "--workers", "1",
           "--demos", demos, "--no-progress", "--out", out)
    r = json.loads((out / "results.json").read_text())
    m = r["models"]["tiny"]
    # collabd registered the fine-tuned candidate as version 2 and gated it against version 1
    assert m["round"]["candidate"] == 2
    assert m["round"]["decision"]["candidate"] == 2 and m["round"]["decision"]["incumbent"] == 1
    assert m["round"]["production"] in (1, 2)
    # the dataset holds the demonstrations, then exactly the collaboration episodes the run
    # recorded: the round waited for them (the buffer counted the demonstrations too)
    assert m["collaboration"]["episodes"] == 2
    assert m["round"]["dataset"]["episodes"] == 3 + 2
    assert m["round"]["dataset"]["frames"] == demo_steps + m["collaboration"]["steps"]
    before = json.loads((out / "evals" / "tiny" / "policy.json").read_text())
    (retuned,) = [p for p in (out / "evals").iterdir() if p.name.startswith("tiny-retuned-")]
    assert retuned.name == f"tiny-retuned-{m['round']['candidate_sha256'][:8]}"
    after = json.loads((retuned / "policy.json").read_text())
    assert before["config"]["checkpoint"]["model_sha256"] != after["config"]["checkpoint"]["model_sha256"]
    assert [(e["task"], e["seed"]) for e in before["episodes"]] == [(e["task"], e["seed"]) for e in after["episodes"]]
    for arm, mode in (("alone", "policy"), ("collab", "collab4")):
        b = json.loads((out / "evals" / "tiny" / f"{mode}.json").read_text())["summary"]["success_rate"]
        a = json.loads((retuned / f"{mode}.json").read_text())["summary"]["success_rate"]
        assert m[arm]["change"]["difference"] == pytest.approx(a - b)
        assert m[arm]["change"]["pairs"] == 2
    assert "| tiny |" in (out / "table.md").read_text()
    assert (out / "learning.png").read_bytes()[:4] == b"\x89PNG"


def test_adaptive_against_fixed_on_the_same_episodes(tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "ckpt", "flow")
    out = tmp_path / "adaptive"
    collab("reproduce", "adaptive", "--models", f"tiny=ckpt:{ckpt}", "--tasks", "reach-v3", "--episodes-per-task", "3",
           "--n", "4", "--max-steps", "40", "--workers", "1", "--no-progress", "--out", out)
    r = json.loads((out / "results.json").read_text())
    assert r["config"]["share"] == pytest.approx(0.2)
    m = r["models"]["tiny"]
    runs = {arm: json.loads((out / "evals" / "tiny" / f"{f}.json").read_text())
            for arm, f in (("alone", "policy"), ("fixed", "collab4"), ("adaptive", "adaptive0.2"))}
    assert runs["adaptive"]["config"]["mode"] == "adaptive:0.2"
    for arm, ev in runs.items():
        eps = ev["episodes"]
        steps, expert, wins = (sum(e[k] for e in eps) for k in ("steps", "expert_steps", "success"))
        assert m[arm]["expert_share"] == pytest.approx(expert / steps)
        assert m[arm]["successes_per_expert_step"] == (pytest.approx(wins / expert) if expert else None)
    # the adaptive schedule keeps every episode within its credit band (slack 3 steps) of 20%
    for e in runs["adaptive"]["episodes"]:
        assert abs(e["expert_steps"] - 0.2 * e["steps"]) <= 3 + 1e-9, e
    # the hand-offs' uncertainty, step-weighted over the adaptive arm's episodes
    eps = runs["adaptive"]["episodes"]
    want = sum(e["uncertainty_expert_mean"] * e["expert_steps"] for e in eps) / sum(e["expert_steps"] for e in eps)
    assert m["adaptive"]["uncertainty"]["expert"] == pytest.approx(want)
    assert "uncertainty_expert_mean" not in runs["fixed"]["episodes"][0]
    d = m["adaptive_minus_fixed"]
    assert d["pairs"] == 3 and d["difference"] == pytest.approx(m["adaptive"]["success"] - m["fixed"]["success"])
    assert "| tiny |" in (out / "table.md").read_text()
    assert (out / "adaptive_vs_fixed.png").read_bytes()[:4] == b"\x89PNG"
