"""The model registry from Python (`collab.registry`, `collab._core.Registry`) and the
``--register`` flags of ``collab train`` and ``collab evaluate``: a tiny checkpoint really
trained on a tiny real dataset (test_train's recorder + collab-data ingest), registered,
resolved, evaluated on real MetaWorld (one task, two 10-step episodes, 32x32 frames) and
recorded; every registry error class raised by a real failure."""

from __future__ import annotations

import io
import json
import shutil
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("safetensors")

from collab import _core, errors, registry
from collab.cli import main
from test_train import TINY, ingest, record

MODEL = "tiny"
OUTCOME_KEYS = ("task", "variant", "seed", "success", "steps", "expert_steps")


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """`collab.cli.main` in process, with its stdout and stderr."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def train_args(dataset: Path, out: Path, *extra: str, steps: int = 20, seed: int = 0) -> list[str]:
    return ["train", "--dataset", str(dataset), "--model", "vla-continuous", "--steps", str(steps), "--batch", "8",
            "--out", str(out), "--seed", str(seed), "--log-every", "5", "--checkpoint-every", "10", "--no-progress",
            "--chunk", "4", *TINY, *extra]


def eval_args(ckpt: str | Path, out: Path, *extra: str) -> list[str]:
    return ["evaluate", "--policy", f"ckpt:{ckpt}", "--suite", "MT10", "--tasks", "reach-v3", "--seed-set",
            "eval-v1", "--episodes-per-task", "2", "--max-steps", "10", "--out", str(out), "--no-progress", *extra]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("regds")
    rng = np.random.default_rng(7)
    record(tmp / "a.mcap", rng, [("reach-v3", 16, True), ("push-v3", 12, False), ("reach-v3", 14, True)], "a")
    ingest(tmp / "ds", tmp / "a.mcap")
    return tmp / "ds"


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory) -> dict:
    """``collab train --register tiny --registry DIR --progress-json``: version 1."""
    tmp = tmp_path_factory.mktemp("regrun")
    reg_dir, run = tmp / "registry", tmp / "run"
    rc, out, err = run_cli(train_args(dataset, run, "--register", MODEL, "--registry", str(reg_dir),
                                      "--progress-json"))
    assert rc == 0, err
    events = [json.loads(line) for line in out.splitlines()]
    return {"registry": reg_dir, "run": run, "ckpt": run / "checkpoint", "events": events, "stderr": err,
            "tmp": tmp}


@pytest.fixture(scope="module")
def evaluated(trained) -> dict:
    """``collab evaluate --policy ckpt:<resolved path> --register tiny@1``."""
    reg = registry.open(trained["registry"])
    resolved = reg.resolve(f"{MODEL}@1")
    results = trained["tmp"] / "eval" / "results.json"
    rc, out, err = run_cli(eval_args(resolved["path"], results, "--register", f"{MODEL}@1", "--registry",
                                     str(trained["registry"])))
    assert rc == 0, err
    return {"results": results, "stdout": out, "stderr": err, "resolved": resolved}


def test_train_register_records_version_1_and_prints_it(trained):
    reg = registry.open(trained["registry"])
    (v,) = reg.versions(MODEL)
    sha = (trained["ckpt"] / "model.sha256").read_text().split()[0]
    assert v["version"] == 1 and v["model"] == MODEL and v["weights_sha256"] == sha
    assert v["policy"] == "vla-continuous" and v["parent"] is None and v["aliases"] == []
    assert v["dataset"]["version"] == 1 and v["metrics"]["steps"] == 20
    assert f"registered {MODEL}@1 (sha256 {sha})" in trained["stderr"]
    events = trained["events"]
    assert [e["event"] for e in events][-2:] == ["done", "registered"]
    ev = events[-1]
    assert (ev["model"], ev["version"], ev["uri"], ev["sha256"]) == (MODEL, 1, v["uri"], sha)
    assert ev["uri"].startswith("file://") and ev["new"] is True
    assert reg.models() == [reg.model(MODEL)] and reg.model(MODEL)["versions"] == 1


def test_rerunning_a_finished_run_registers_nothing_new(trained, dataset):
    rc, _, err = run_cli(train_args(dataset, trained["run"], "--register", MODEL, "--registry",
                                    str(trained["registry"])))
    assert rc == 0, err
    assert f"already registered {MODEL}@1" in err
    assert [v["version"] for v in registry.open(trained["registry"]).versions(MODEL)] == [1]


def test_resolve_and_fetch_give_the_registered_checkpoint(trained, tmp_path):
    reg = registry.open(trained["registry"])
    r = reg.resolve(MODEL)  # NAME = the newest version
    for ref in (f"{MODEL}@1", f"{MODEL}@latest"):
        assert r == {**reg.version(ref), "path": r["path"]}
    path = Path(r["path"])
    assert path.is_dir() and path.is_relative_to(Path(reg.dir))
    src = trained["ckpt"]
    for name in ("model.safetensors", "config.json"):  # (the rerun above rewrote lineage.json's sessions)
        assert (path / name).read_bytes() == (src / name).read_bytes(), name
    assert json.loads((path / "lineage.json").read_text())["dataset"] == json.loads(
        (src / "lineage.json").read_text())["dataset"]
    f = reg.fetch(f"{MODEL}@1", tmp_path / "copy")
    assert f["path"] == str(tmp_path / "copy") and f["version"] == 1
    assert (tmp_path / "copy" / "model.safetensors").read_bytes() == (src / "model.safetensors").read_bytes()
    lin = reg.lineage(f"{MODEL}@1")
    assert lin["version"]["version"] == 1 and lin["ancestors"] == []
    assert lin["dataset"]["pin"]["version"] == 1 and len(lin["dataset"]["episodes"]) == 3


def test_evaluate_register_records_the_per_episode_outcomes(trained, evaluated):
    reg = registry.open(trained["registry"])
    results = json.loads(evaluated["results"].read_text())
    (ev,) = reg.evaluations(f"{MODEL}@1")
    assert f"recorded evaluation {ev['id']} of {MODEL}@1 (complete)" in evaluated["stderr"]
    assert (ev["model"], ev["version"], ev["suite"], ev["seed_set"], ev["mode"], ev["status"]) == (
        MODEL, 1, "MT10", "eval-v1", "policy", "complete")
    assert ev["suite_fingerprint"] == results["config"]["suite_fingerprint"]
    assert ev["source"] == str(evaluated["results"]) and ev["summary"] == results["summary"]
    # the outcomes are results.json's episodes (seeds as decimal strings: they are u64)
    want = [{k: (str(e[k]) if k == "seed" else e[k]) for k in OUTCOME_KEYS} for e in results["episodes"]]
    assert ev["episodes"] == want and len(want) == 2
    assert results["config"]["checkpoint"]["model_sha256"] == evaluated["resolved"]["weights_sha256"]


def test_gate_promote_force_history_and_rollback(trained, evaluated, tmp_path):
    reg = registry.open(trained["registry"])
    d = reg.gate(f"{MODEL}@1", "production", user="alice")
    # two episodes are fewer than the default rules' ten: the gate does not let it through
    assert d["outcome"] in ("fail", "refused") and d["reasons"] and d["created_by"] == "alice"
    assert reg.decision(d["id"]) == d
    p = reg.promote(f"{MODEL}@1", "production")
    assert p["event"] is None and p["decision"]["outcome"] == d["outcome"]
    with pytest.raises(errors.GateRefusedError, match="reason") as e:
        reg.promote(f"{MODEL}@1", "production", force=True)
    assert e.value.kind == "gate_refused"
    p = reg.promote(f"{MODEL}@1", "production", force=True, reason="smoke test", user="bob")
    assert p["decision"]["outcome"] == "forced" and p["event"]["to"] == 1 and p["event"]["from"] is None
    assert p["event"]["kind"] == "force" and p["event"]["who"] == "bob" and p["event"]["why"] == "smoke test"
    assert reg.resolve(f"{MODEL}@production")["version"] == 1 and reg.model(MODEL)["aliases"] == {"production": 1}
    assert reg.history(MODEL) == reg.history(MODEL, "production") == [p["event"]]
    with pytest.raises(errors.RollbackError, match="no holder before") as e:
        reg.rollback(MODEL, "production")
    assert e.value.model == MODEL
    # rules from a file
    rules = tmp_path / "gate.toml"
    rules.write_text("min_episodes = 1\nalpha = 0.5\n")
    with pytest.raises(errors.GateRefusedError, match="already holds production"):
        reg.promote(f"{MODEL}@1", "production", rules_path=rules)
    assert reg.gate(f"{MODEL}@1", "staging", rules_path=rules)["alias"] == "staging"


def test_evaluating_other_weights_is_refused_and_results_are_kept(trained, evaluated, dataset, tmp_path):
    """Version 2 has other weights; results of version 1's checkpoint cannot be recorded
    against it: exit 2, the message on stderr, results.json written."""
    run2 = tmp_path / "run2"
    rc, _, err = run_cli(train_args(dataset, run2, "--register", MODEL, "--registry", str(trained["registry"]),
                                    steps=5, seed=1))
    assert rc == 0 and f"registered {MODEL}@2" in err, err
    results = tmp_path / "results.json"
    rc, out, err = run_cli(eval_args(evaluated["resolved"]["path"], results, "--register", f"{MODEL}@2",
                                     "--registry", str(trained["registry"])))
    assert rc == 2
    assert f"collab evaluate: error: --register {MODEL}@2" in err and "but tiny@2 has weights" in err, err
    assert results.is_file() and json.loads(results.read_text())["episodes"]
    assert "wrote" in out
    reg = registry.open(trained["registry"])
    assert reg.evaluations(f"{MODEL}@2") == []
    # an unknown version fails before the evaluation runs
    nothing = tmp_path / "nothing.json"
    rc, _, err = run_cli(eval_args(evaluated["resolved"]["path"], nothing, "--register", f"{MODEL}@9",
                                   "--registry", str(trained["registry"])))
    assert rc == 2 and "has no version 9" in err and not nothing.exists()
    # the registry raises the same refusal from Python
    with pytest.raises(errors.BadEvaluationError, match="it evaluated weights") as e:
        reg.add_evaluation(f"{MODEL}@2", results)
    assert e.value.path == str(results) and e.value.kind == "bad_evaluation"


def test_errors_map_to_their_classes(trained, tmp_path, monkeypatch):
    reg = registry.open(trained["registry"])
    with pytest.raises(errors.UnknownModelError, match="unknown model") as e:
        reg.version("nope@1")
    assert (e.value.kind, e.value.model, e.value.version) == ("unknown_model", "nope", None)
    assert isinstance(e.value, errors.NotFoundError | errors.RegistryError | errors.CollabError)
    with pytest.raises(errors.UnknownAliasError, match="no alias") as e:
        reg.resolve(f"{MODEL}@canary")
    assert (e.value.kind, e.value.model, e.value.alias) == ("unknown_alias", MODEL, "canary")
    with pytest.raises(errors.UnknownVersionError, match="has no version 99") as e:
        reg.resolve(f"{MODEL}@99")
    assert (e.value.model, e.value.version) == (MODEL, 99)
    for bad in (f"{MODEL}@", "@3", "a b"):
        with pytest.raises(errors.BadRefError, match="expected NAME"):
            reg.version(bad)
    with pytest.raises(errors.BadRefError, match="model name") as e:
        _core.check_model_name("-x")
    assert e.value.kind == "bad_name"
    assert _core.parse_model_ref("m@production") == {"name": "m", "version": None, "alias": "production"}

    # rules files: a bad value and a TOML error, each located by line
    rules = tmp_path / "rules.toml"
    rules.write_text("min_episodes = 4\nmin_success = 2.0\n")
    with pytest.raises(errors.BadRulesError, match="min_success") as e:
        reg.gate(f"{MODEL}@1", "production", rules_path=rules)
    assert (e.value.path, e.value.line, e.value.file, e.value.kind) == (str(rules), 2, str(rules), "bad_rules")
    rules.write_text("mode = \"policy\"\n\nalpha = = 1\n")
    with pytest.raises(errors.BadRulesError, match=":3:") as e:
        reg.promote(f"{MODEL}@1", "production", rules_path=rules)
    assert e.value.line == 3
    rules.write_text("no_such_rule = 1\n")
    with pytest.raises(errors.BadRulesError, match="no_such_rule") as e:
        reg.gate(f"{MODEL}@1", "production", rules_path=rules)
    assert e.value.line == 1

    # a checkpoint folder without its weights
    broken = tmp_path / "broken"
    shutil.copytree(trained["ckpt"], broken)
    (broken / "model.safetensors").unlink()
    with pytest.raises(errors.BadCheckpointError, match="no model.safetensors") as e:
        reg.register(MODEL, broken)
    assert e.value.path == str(broken) and e.value.kind == "bad_checkpoint"
    with pytest.raises(errors.BadRefError, match="model name"):
        reg.register("bad name", trained["ckpt"])

    # no registry here; create=True makes one; $COLLAB_REGISTRY is the default folder
    with pytest.raises(errors.NoRegistryError, match="no registry") as e:
        registry.open(tmp_path / "empty")
    assert isinstance(e.value, errors.NotFoundError) and e.value.path == str(tmp_path / "empty")
    fresh = registry.open(tmp_path / "new", create=True)
    assert fresh.models() == []

    # a damaged artifact (in a registry of its own)
    fresh.register("other", trained["ckpt"])
    weights = Path(fresh.resolve("other")["path"]) / "model.safetensors"
    weights.chmod(0o644)
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(errors.ArtifactCorruptError, match="damaged") as e:
        fresh.resolve("other@1")
    assert e.value.sha256 == fresh.version("other")["artifact_sha256"] and e.value.kind == "artifact_corrupt"
    monkeypatch.setenv("COLLAB_REGISTRY", str(trained["registry"]))
    assert registry.default_dir() == str(trained["registry"])
    assert registry.open().dir == str(Path(trained["registry"]).resolve())
    monkeypatch.delenv("COLLAB_REGISTRY")
    monkeypatch.chdir(tmp_path)
    assert registry.default_dir() == "registry"
    with pytest.raises(errors.NoRegistryError, match="no registry at registry"):
        registry.open()

    # a bad --register name fails before training
    rc, _, err = run_cli(train_args(Path("unused"), tmp_path / "r", "--register", "bad name"))
    assert rc == 2 and "collab train: error: --register" in err and not (tmp_path / "r").exists()
    # --register without --out is refused by evaluate's config
    with pytest.raises(SystemExit, match="2"):
        run_cli(["evaluate", "--policy", "scripted", "--register", f"{MODEL}@1"])


def test_the_error_classes_are_one_hierarchy():
    assert issubclass(errors.RegistryError, errors.CollabError)
    for name in ("NotFoundError", "BadRefError", "BadCheckpointError", "ArtifactCorruptError", "BadEvaluationError",
                 "BadRulesError", "GateRefusedError", "RollbackError"):
        cls = getattr(errors, name)
        assert issubclass(cls, errors.RegistryError) and cls.__module__ == "collab._core", name
    for name in ("NoRegistryError", "UnknownModelError", "UnknownVersionError", "UnknownAliasError"):
        assert issubclass(getattr(errors, name), errors.NotFoundError), name
    for attr in ("kind", "path", "line", "model", "version", "alias", "sha256", "file"):
        assert getattr(errors.RegistryError, attr) is None, attr
    import collab

    assert collab.RegistryError is errors.RegistryError
