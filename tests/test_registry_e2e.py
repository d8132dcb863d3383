"""The registry on real parts: checkpoints from `collab train`, evaluations from `collab
evaluate` on MetaWorld (reach-v3 from the full 39-d state at 32x32, 6 episodes of eval-v1),
stored, gated and promoted with `collab-data registry`.

A policy trained 600 steps on 10 scripted demonstrations reaches the goal in some of the
6 episodes; 30 steps and re-initialised weights (1 step) in none. The rules fit 6 paired
episodes: mean gain >= 0.1 and McNemar p <= 0.25 (two more successes than the incumbent and
none fewer are enough; at 6 episodes nothing stricter can pass)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from collab.record import CameraSpec, Recorder
from conftest import collab_data, collab_data_json, synthetic_frames

pytest.importorskip("torch")
pytest.importorskip("metaworld")

TASK = "reach-v3"
EPISODES = 6
TINY = ["--model-arg", "d_model=32", "encoder_widths=[8,16]", "encoder_pool=2", "encoder_out_dim=32",
        "head_hidden=64"]
RULES = "mode = \"policy\"\nmin_episodes = 6\nmin_mean_gain = 0.1\nalpha = 0.25\n"


def collab(*args: str | os.PathLike) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "collab", *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, f"collab {' '.join(map(str, args))}:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    return p


def registry(reg: Path, *args: str | os.PathLike, check: bool = True) -> subprocess.CompletedProcess:
    return collab_data("registry", "--registry", reg, *args, check=check)


def registry_json(reg: Path, *args: str | os.PathLike):
    return collab_data_json("registry", "--registry", reg, *args)


def train(ds: Path, out: Path, steps: int, seed: int = 0) -> Path:
    collab("train", "--dataset", ds, "--model", "vla-continuous", "--steps", steps, "--batch", "32", "--chunk", "1",
           "--seed", seed, "--out", out, "--no-progress", *TINY)
    return out / "checkpoint"


def evaluate(ckpt: Path, out: Path, seed_set: str = "eval-v1", episodes: int = EPISODES) -> dict:
    collab("evaluate", "--policy", f"ckpt:{ckpt}", "--suite", "MT10", "--tasks", TASK, "--seed-set", seed_set,
           "--episodes-per-task", episodes, "--mode", "policy", "--workers", "1", "--out", out, "--no-progress")
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    """Three real checkpoints registered as m@1 (30 steps), m@2 (600), m@3 (re-initialised),
    each evaluated on the same 6 episodes."""
    tmp = tmp_path_factory.mktemp("registry-e2e")
    collab("collect", "--suite", "MT10", "--tasks", TASK, "--seed-set", "train-v1", "--episodes-per-task", "10",
           "--state", "full", "--image-size", "32", "--workers", "1", "--out", tmp / "rec", "--no-progress")
    ds = tmp / "ds"
    collab_data("ingest", tmp / "rec", "--dataset", ds, "--quiet")
    reg = tmp / "reg"
    ckpts = {"short": train(ds, tmp / "short", 30), "long": train(ds, tmp / "long", 600),
             "reinit": train(ds, tmp / "reinit", 1, seed=99)}
    results = {}
    for k, (name, ck) in enumerate(ckpts.items(), start=1):
        v = registry_json(reg, "register", "m", "--checkpoint", ck)
        assert v["version"] == k and v["dataset"]["version"] == 1
        results[name] = evaluate(ck, tmp / f"{name}.json")
        registry(reg, "add-evaluation", f"m@{k}", "--results", tmp / f"{name}.json")
    rules = tmp / "rules.toml"
    rules.write_text(RULES)
    wins = {n: sum(e["success"] for e in r["episodes"]) for n, r in results.items()}
    assert wins["long"] >= 2 and wins["short"] == 0 and wins["reinit"] == 0, wins
    return {"tmp": tmp, "reg": reg, "rules": rules, "ckpts": ckpts, "results": results, "wins": wins}


def decision_checks_out(reg: Path, decision_id: int) -> dict:
    d = registry_json(reg, "decision", str(decision_id))
    assert d["recheck_agrees"] is True
    assert d["recheck"]["outcome"] == d["decision"]["outcome"]
    assert d["recheck"]["p_value"] == d["decision"]["evidence"]["judgement"]["p_value"]
    return d["decision"]


def test_longer_training_is_promoted_and_reinitialised_weights_rejected(world):
    reg, rules = world["reg"], world["rules"]
    first = registry(reg, "promote", "m@1", "--to", "production", "--rules", rules, "--json")
    assert json.loads(first.stdout)["decision"]["outcome"] == "pass"  # no holder yet: floors only

    p = registry(reg, "promote", "m@2", "--to", "production", "--rules", rules, "--json")
    moved = json.loads(p.stdout)
    d = decision_checks_out(reg, moved["decision"]["id"])
    assert d["outcome"] == "pass" and moved["event"]["from"] == 1 and moved["event"]["to"] == 2
    j = d["evidence"]["judgement"]
    assert (j["b"], j["c"]) == (world["wins"]["long"], 0)
    assert len(d["evidence"]["pairs"]) == EPISODES

    p = registry(reg, "promote", "m@3", "--to", "production", "--rules", rules, "--json", check=False)
    assert p.returncode == 1, p.stderr
    rejected = json.loads(p.stdout)
    d = decision_checks_out(reg, rejected["decision"]["id"])
    assert d["outcome"] == "fail" and rejected["event"] is None
    assert any("mean gain" in r for r in d["reasons"]), d["reasons"]
    prod = registry_json(reg, "resolve", "m@production")
    assert prod["version"] == 2
    assert prod["sha256"] == world["results"]["long"]["config"]["checkpoint"]["model_sha256"]
    stored = registry_json(reg, "evaluations", "m@2")[0]["episodes"]
    ours = sorted((e["task"], e["variant"], str(e["seed"]), e["success"]) for e in world["results"]["long"]["episodes"])
    assert sorted((e["task"], e["variant"], e["seed"], e["success"]) for e in stored) == ours


def test_gate_refuses_other_seeds_partial_and_missing_evaluations(world):
    reg, rules, tmp = world["reg"], world["rules"], world["tmp"]
    # m@3 evaluated again, on the train seeds: its newest evaluation no longer pairs with m@2's.
    evaluate(world["ckpts"]["reinit"], tmp / "reinit-train.json", seed_set="train-v1", episodes=2)
    registry(reg, "add-evaluation", "m@3", "--results", tmp / "reinit-train.json")
    g = registry(reg, "gate", "m@3", "--against", "m@production", "--rules", rules, "--json", check=False)
    assert g.returncode == 1
    assert json.loads(g.stdout)["outcome"] == "refused"
    assert "no evaluation on MT10/train-v1/policy" in json.loads(g.stdout)["reasons"][0]

    # An evaluation cut short (the last episode missing) is partial, and never promotes.
    cut = json.loads((tmp / "long.json").read_text())
    cut["episodes"] = cut["episodes"][:-1]
    (tmp / "cut.json").write_text(json.dumps(cut))
    registry(reg, "register", "m", "--checkpoint", world["ckpts"]["long"])  # m@4, the same weights
    registry(reg, "add-evaluation", "m@4", "--results", tmp / "cut.json")
    assert registry_json(reg, "evaluations", "m@4")[0]["status"] == "partial"
    p = registry(reg, "promote", "m@4", "--to", "production", "--rules", rules, "--json", check=False)
    assert p.returncode == 1 and json.loads(p.stdout)["decision"]["outcome"] == "refused"
    assert "partial" in json.loads(p.stdout)["decision"]["reasons"][0]

    # An incumbent without an evaluation: forced in (audited as forced), then nothing pairs.
    registry(reg, "register", "m", "--checkpoint", world["ckpts"]["short"])  # m@5, never evaluated
    registry(reg, "promote", "m@5", "--to", "candidate", "--force", "--reason", "smoke test")
    g = registry(reg, "gate", "m@2", "--against", "m@candidate", "--rules", rules, "--json", check=False)
    assert json.loads(g.stdout)["outcome"] == "refused"
    assert "the incumbent (version 5) has no evaluation" in json.loads(g.stdout)["reasons"][0]
    hist = registry_json(reg, "history", "m", "--alias", "candidate")
    assert [(e["kind"], e["why"], e["to"]) for e in hist] == [("force", "smoke test", 5)]
    assert registry_json(reg, "resolve", "m@production")["version"] == 2, "nothing moved production"


def test_a_tampered_artifact_is_refused_and_rollback_restores(world):
    reg = world["reg"]
    path = Path(registry_json(reg, "resolve", "m@production")["path"]) / "model.safetensors"
    registry(reg, "rollback", "m", "--alias", "production")
    assert registry_json(reg, "resolve", "m@production")["version"] == 1
    hist = registry_json(reg, "history", "m", "--alias", "production")
    assert [e["kind"] for e in hist] == ["promote", "promote", "rollback"]
    assert [e["seq"] for e in registry_json(reg, "history", "m")] == list(range(1, 5))

    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.chmod(0o644)
    path.write_bytes(bytes(data))
    bad = registry(reg, "resolve", "m@2", check=False)
    assert bad.returncode == 2
    assert "is damaged" in bad.stderr and "model.safetensors has sha256" in bad.stderr, bad.stderr
    assert registry(reg, "fetch", "m@2", "--to", world["tmp"] / "out", check=False).returncode == 2
    assert not (world["tmp"] / "out").exists()


def test_lineage_names_the_collaboration_episodes_and_operators(tmp_path):
    """A dataset where two operators helped a policy (synthetic frames, real recorder,
    ingest, training and registry): lineage lists exactly the episodes with expert frames."""
    rng = np.random.default_rng(3)
    rec_path, ds = tmp_path / "r.mcap", tmp_path / "collab-ds"
    with Recorder(rec_path, recording_uid="lineage") as rec:
        for i, (op, expert) in enumerate([("ana", True), ("ben", True), ("", False), ("ana", True)]):
            rec.start_episode(task="reach-v3", instruction="reach the goal", fps=10.0, state_dim=4, action_dim=4,
                              source="web/teleop" if op == "ben" else "sim/metaworld", operator_id=op,
                              expert_kind="keyboard" if op else "", cameras=[CameraSpec("main", 16, 16, "png")])
            for k, img in enumerate(synthetic_frames(rng, 12, size=16)):
                actor = "expert" if expert and k % 3 == 2 else "policy"
                s = rng.uniform(-1, 1, 4).astype(np.float32)
                rec.step(s, np.tanh(s).astype(np.float32), actor=actor, images={"main": img},
                         expert_kind="keyboard" if actor == "expert" else "", success=bool(i % 2) and k == 11)
            rec.end_episode(reason="max_steps")
    collab_data("ingest", rec_path, "--dataset", ds, "--quiet")
    collab("train", "--dataset", f"{ds}@1", "--model", "vla-continuous", "--steps", "3", "--batch", "4",
           "--select", "actor=expert", "--out", tmp_path / "run", "--no-progress", *TINY)
    reg = tmp_path / "reg"
    registry(reg, "register", "teleop", "--checkpoint", tmp_path / "run" / "checkpoint")
    lin = registry_json(reg, "lineage", "teleop@1")["dataset"]
    assert lin["commit_matches"] is True and lin["pin"]["version"] == 1
    eps = collab_data_json("episodes", f"{ds}@1")
    want = [(e["episode_index"], e["source"], e["operator_id"], e["expert_steps"]) for e in eps if e["expert_steps"]]
    got = [(e["episode_index"], e["source"], e["operator_id"], e["frames_used"]) for e in lin["episodes"]]
    assert got == want and len(got) == 3
    assert lin["operators"] == {"ana": 2, "ben": 1}
    assert lin["sources"] == {"sim/metaworld": 2, "web/teleop": 1}
    text = registry(reg, "lineage", "teleop@1").stdout
    assert "ana (2)" in text and "web/teleop" in text
