"""collab evaluate: Wilson intervals, modes, bad input, determinism, the JSON, the chart (real MetaWorld).

Small on purpose (2 tasks x 2 episodes, no camera: the scripted policies read the sim state).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from collab import cli
from collab.evaluate import EvalConfig, EvaluationError, parse_mode, wilson_interval, z_value
from collab.schedules import FixedInterval, PolicyOnly

TASKS = ["reach-v3", "pick-place-v3"]


def _cfg(**kw) -> EvalConfig:
    base = dict(policy="noisy-scripted", suite="MT10", tasks=TASKS, seed_set="eval-v1", episodes_per_task=2)
    base.update(kw)
    return EvalConfig(**base)


def _deterministic(d: dict) -> dict:
    return {k: v for k, v in d.items() if k != "timing"}


# ------------------------------------------------------------------------------------ statistics
def test_wilson_interval_worked_examples():
    # 8/10: p = 0.8, z = 1.959964, z^2/n = 0.384146; centre = (0.8 + 0.192073) / 1.384146 = 0.716740,
    # half-width = 1.959964 / 1.384146 * sqrt(0.016 + 0.0096037) = 0.226572 -> [0.490, 0.943]
    lo, hi = wilson_interval(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    assert lo == pytest.approx(0.490163, abs=1e-6) and hi == pytest.approx(0.943318, abs=1e-6)
    # 0/10 and 10/10: not empty, exact at the end they touch: [0, 0.278] and [0.722, 1]
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.277533, abs=1e-6)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.277533, abs=1e-6)
    # symmetric at p = 1/2; narrower with more trials; nothing known without trials
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(1 - hi) and lo == pytest.approx(0.236593, abs=1e-6)
    assert wilson_interval(50, 100)[0] > lo
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert z_value(0.95) == pytest.approx(1.959964, abs=1e-6)
    assert wilson_interval(8, 10, confidence=0.99)[0] < 0.490
    with pytest.raises(ValueError, match="successes <= trials"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(1, 2, confidence=1.0)


# ------------------------------------------------------------------------------------ bad input
def test_modes_parse_and_bad_configs_fail_clearly():
    assert isinstance(parse_mode("policy"), PolicyOnly)
    m = parse_mode("collab:4")
    assert isinstance(m, FixedInterval) and m.n == 4 and m.name == "fixed-interval:4"
    for bad in ("collab", "collab:", "collab:0", "collab:-1", "collab:x", "collab:2.5", "fixed-interval:4", ""):
        with pytest.raises(EvaluationError, match="does not parse"):
            parse_mode(bad)
    with pytest.raises(EvaluationError, match="episodes-per-task must be >= 1"):
        _cfg(episodes_per_task=0)
    with pytest.raises(EvaluationError, match="unknown suite 'MT20'"):
        _cfg(suite="MT20")
    with pytest.raises(EvaluationError, match="does not parse"):
        _cfg(mode="collab:four")
    with pytest.raises(EvaluationError, match="max-steps"):
        _cfg(max_steps=501)
    with pytest.raises(EvaluationError, match="workers"):
        _cfg(workers=0)
    with pytest.raises(EvaluationError, match="more than once"):
        _cfg(tasks=["reach-v3", "reach-v3"])


def test_bad_input_through_the_cli(capsys, tmp_path):
    def fails(*argv: str) -> str:
        try:
            rc = cli.main(["evaluate", "--no-progress", *argv])
        except SystemExit as e:  # argparse: usage + error, exit 2
            rc = e.code
        assert rc == 2, argv
        return capsys.readouterr().err

    assert "--mode 'collab:x' does not parse" in fails("--mode", "collab:x")
    assert "--episodes-per-task must be >= 1, got 0" in fails("--episodes-per-task", "0")
    assert "invalid choice: 'MT20'" in fails("--suite", "MT20")
    err = fails("--tasks", "reach-v3", "no-such-task-v3", "--episodes-per-task", "1")
    assert "unknown task(s) ['no-such-task-v3'] for MT10" in err and "pick-place-v3" in err
    assert "unknown policy 'gpt'" in fails("--policy", "gpt", "--episodes-per-task", "1")
    assert "does not exist" in fails("--policy", f"ckpt:{tmp_path / 'nope'}", "--episodes-per-task", "1")
    assert "--policy ckpt:DIR" in fails("--policy", "ckpt", "--episodes-per-task", "1")
    assert "seed set eval-v1 has 50 variants" in fails("--episodes-per-task", "51")
    assert "apply to noisy-scripted" in fails("--policy", "scripted", "--noise-std", "0.5")
    assert "unknown seed set" in fails("--seed-set", "eval-v9", "--episodes-per-task", "1")
    assert "unknown expert 'oracle'" in fails("--mode", "collab:4", "--expert", "oracle", "--episodes-per-task", "1")


def test_a_checkpoint_without_a_loader_fails_clearly(tmp_path, monkeypatch):
    from collab.evaluate import policies as P
    from collab.policies import POLICIES

    monkeypatch.delitem(POLICIES._factories, "ckpt", raising=False)
    monkeypatch.setattr(P, "VLA_MODULES", ("collab.policies.no_such_vla", "collab.policies.no_such_vla.checkpoint"))
    with pytest.raises(EvaluationError, match=r"ckpt:DIR needs collab\.policies\.no_such_vla .*does not have"):
        P.resolve_policy(f"ckpt:{tmp_path}")
    # the factory is a lookup: registering a loader is all a checkpoint needs
    seen = []

    def loader(path):
        seen.append(path)
        return P.ScriptedPolicy()

    monkeypatch.setitem(POLICIES._factories, "ckpt", loader)
    r = P.resolve_policy(f"ckpt:{tmp_path}")
    assert r.kind == "checkpoint" and r.checkpoint == {"path": str(tmp_path.resolve())}
    assert isinstance(r.build(), P.ScriptedPolicy) and seen == [str(tmp_path.resolve())]
    assert P.env_overrides(r.build(), r.kind) == {"render": True}


# ------------------------------------------------------------------------------------ real runs
def test_two_runs_give_identical_episodes_and_the_schema(tmp_path):
    from PIL import Image

    from collab.evaluate import SCHEMA, EvalReport, evaluate

    cfg = _cfg(mode="policy", out=str(tmp_path / "results.json"))
    a, b = evaluate(cfg), evaluate(cfg)
    da, db = a.to_dict(), b.to_dict()
    assert json.dumps(da["episodes"]) == json.dumps(db["episodes"])
    assert json.dumps(_deterministic(da)) == json.dumps(_deterministic(db))

    assert list(da) == ["schema", "config", "summary", "per_task", "episodes", "timing"] and da["schema"] == SCHEMA
    c = da["config"]
    for k in ("policy", "policy_name", "suite", "tasks", "seed_set", "benchmark_seed", "episodes_per_task", "mode",
              "schedule", "expert", "max_steps", "env", "confidence", "interval", "suite_fingerprint", "versions"):
        assert k in c, k
    assert (c["policy"], c["suite"], c["seed_set"], c["mode"], c["schedule"]) == (
        "noisy-scripted", "MT10", "eval-v1", "policy", "policy-only")
    assert c["policy_name"] == "noisy-scripted@std1-drop0" and c["expert"] is None and c["max_steps"] == 500
    assert c["tasks"] == TASKS and c["env"]["images"] is False
    assert {"collab", "metaworld", "mujoco", "numpy", "python"} <= set(c["versions"])
    eps = da["episodes"]
    assert [(e["task"], e["variant"]) for e in eps] == [(t, v) for t in TASKS for v in (0, 1)]
    for e in eps:
        assert set(e) >= {"task", "variant", "seed", "success", "steps", "expert_steps"}
        assert e["expert_steps"] == 0 and 1 <= e["steps"] <= 500 and (e["success"] or e["steps"] == 500)
    s = da["summary"]
    assert s["episodes"] == 4 and s["successes"] == sum(e["success"] for e in eps) and s["expert_share"] == 0.0
    assert s["ci95"] == list(wilson_interval(s["successes"], 4)) and s["tasks"] == 2
    for t in TASKS:
        pt = da["per_task"][t]
        k = sum(e["success"] for e in eps if e["task"] == t)
        assert (pt["episodes"], pt["successes"], pt["ci95"]) == (2, k, list(wilson_interval(k, 2)))
        assert pt["ci95"][0] <= pt["success_rate"] <= pt["ci95"][1]
    assert len(da["timing"]["episode_wall_time_s"]) == 4 and da["timing"]["wall_time_s"] > 0

    # the files: the JSON (reloads to the same report) and the chart next to it
    out, png = a.write(cfg.out)
    assert json.loads(out.read_text()) == json.loads(a.to_json())
    assert EvalReport.load(out).to_dict() == json.loads(a.to_json())
    assert png == tmp_path / "results.png"
    with Image.open(png) as im:
        assert im.format == "PNG"
        im.load()  # decodes every pixel
        w, h = im.size
        assert 500 <= w <= 4000 and 300 <= h <= 2000
        colors = im.convert("RGB").getcolors(maxcolors=1 << 20)
        assert colors is not None and len(colors) > 10  # not blank
    assert "95% CI (Wilson)" in a.table() and "reach-v3" in a.table()


def test_collab_mode_expert_share_workers_and_pairing(tmp_path, subprocess_env):
    from collab.evaluate import EvalReport, evaluate, pair_episodes

    # collab:4 through the CLI, in two worker processes
    out = tmp_path / "collab4.json"
    cmd = [sys.executable, "-m", "collab", "evaluate", "--policy", "noisy-scripted", "--suite", "MT10", "--tasks",
           *TASKS, "--seed-set", "eval-v1", "--episodes-per-task", "2", "--mode", "collab:4", "--expert", "scripted",
           "--workers", "2", "--out", str(out), "--no-progress"]
    p = subprocess.run(cmd, env=subprocess_env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "95% CI (Wilson)" in p.stdout and "expert share" in p.stdout and str(out) in p.stdout
    assert out.with_suffix(".png").stat().st_size > 5000
    r4 = EvalReport.load(out)
    assert r4.config["schedule"] == "fixed-interval:4" and r4.config["expert"] == "scripted"
    assert r4.timing["workers"] == 2
    for e in r4.episodes:
        assert e["expert_steps"] == e["steps"] // 5 and e["policy_steps"] == e["steps"] - e["expert_steps"]
    assert r4.summary["expert_share"] == pytest.approx(1 / 5, abs=0.02)
    # the same episodes, in this process with one worker: identical outcomes
    one = evaluate(_cfg(mode="collab:4"))
    assert json.dumps(one.to_dict()["episodes"]) == json.dumps(r4.episodes)
    assert one.config == r4.config

    # the scripted policy with collab:2: the expert takes one step in three
    r2 = evaluate(_cfg(policy="scripted", mode="collab:2"))
    assert r2.config["policy_name"] == "scripted@metaworld"
    for e in r2.episodes:
        assert e["expert_steps"] == e["steps"] // 3
    assert r2.summary["expert_share"] == pytest.approx(1 / 3, abs=0.04)
    assert r2.per_task["reach-v3"]["successes"] == 2  # the scripted policy solves reach

    # a gate pairs two evaluations episode by episode
    pairs = pair_episodes(r4, r2)
    assert len(pairs) == 4 and all((x["task"], x["variant"], x["seed"]) == (y["task"], y["variant"], y["seed"])
                                   for x, y in pairs)
