"""One policy spec for ``collab run`` and ``collab evaluate``: registered names, ``scripted``,
``ckpt:DIR`` (a tiny untrained VLA checkpoint, real torch, real MetaWorld), bad specs."""

from __future__ import annotations

import json
import pickle

import pytest

from collab import _core, cli
from collab.policies import POLICIES, PolicySpecError, ScriptedPolicy, known_policy_specs, resolve_policy_spec
from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner, apply_policy_env

STATS = {
    "action": {"mean": [0.0] * 4, "std": [0.5] * 4, "min": [-1.0] * 4, "max": [1.0] * 4},
    "observation.state": {"mean": [0.0, 0.6, 0.2, 0.5], "std": [0.1, 0.1, 0.05, 0.3],
                          "min": [-0.5, 0.4, 0.05, 0.0], "max": [0.5, 0.9, 0.3, 1.0]},
}


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    """An untrained vla-continuous checkpoint: 4-d proprio state, 32x32 frames, chunk 4."""
    pytest.importorskip("torch")
    from collab.policies.vla import build_model, make_config, save_checkpoint

    cfg = make_config("continuous", tasks=["reach the goal"], state_dim=4, action_dim=4, image_size=32, d_model=32,
                      encoder_widths=[8, 16], encoder_pool=2, encoder_out_dim=32, head_hidden=32, head_chunk=4)
    model = build_model(cfg, STATS, seed=0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny", model, cfg, STATS, {"test": True})


def _read(path) -> dict:
    return _core.read_recording(str(path))


def test_specs_resolve_to_picklable_factories(tiny_ckpt):
    assert "scripted" in POLICIES and isinstance(POLICIES.make("scripted"), ScriptedPolicy)
    assert "ckpt:DIR" in known_policy_specs() and "ckpt" not in known_policy_specs()
    for spec, kwargs in (("scripted", None), ("noisy-scripted", {"noise_std": 0.3}), (f"ckpt:{tiny_ckpt}", None)):
        f = resolve_policy_spec(spec, kwargs)
        g = pickle.loads(pickle.dumps(f))  # what a spawned worker receives
        assert g.args == f.args
    p = pickle.loads(pickle.dumps(resolve_policy_spec("noisy-scripted", {"noise_std": 0.3})))()
    assert p.name == "noisy-scripted@std0.3-drop0"
    vla = resolve_policy_spec(f" ckpt:{tiny_ckpt} ")()
    assert vla.name.startswith("vla-continuous@") and vla.env_overrides() == {
        "render": True, "image_size": 32, "state": "proprio"}


def test_bad_specs_fail_clearly(tmp_path, capsys):
    known = r"ckpt:DIR, lerobot-act, lerobot-diffusion, noisy-scripted, .*scripted"
    with pytest.raises(PolicySpecError, match=rf"unknown policy 'gpt' \(known: {known}"):
        resolve_policy_spec("gpt")
    missing = tmp_path / "no-such-ckpt"
    with pytest.raises(PolicySpecError, match=rf"checkpoint directory '{missing}' does not exist"):
        resolve_policy_spec(f"ckpt:{missing}")
    (tmp_path / "file").write_text("x")
    with pytest.raises(PolicySpecError, match="is not a directory"):
        resolve_policy_spec(f"ckpt:{tmp_path / 'file'}")
    for bare in ("ckpt", "ckpt:"):
        with pytest.raises(PolicySpecError, match="names no checkpoint directory: --policy ckpt:DIR"):
            resolve_policy_spec(bare)
    with pytest.raises(PolicySpecError, match="takes no policy arguments"):
        resolve_policy_spec(f"ckpt:{tmp_path}", {"noise_std": 1.0})
    # the runner refuses them before any episode; the CLI says so and exits 2
    with pytest.raises(PolicySpecError, match="does not exist"):
        Runner(RunConfig(policy=f"ckpt:{missing}", tasks=["reach-v3"], episodes_per_task=1))
    base = ["run", "--no-progress", "--tasks", "reach-v3", "--episodes-per-task", "1", "--max-steps", "2"]
    assert cli.main([*base, "--policy", "gpt"]) == 2
    assert "collab run: error: unknown policy 'gpt'" in capsys.readouterr().err
    assert cli.main([*base, "--policy", f"ckpt:{missing}"]) == 2
    assert f"collab run: error: --policy ckpt:{missing}: checkpoint directory" in capsys.readouterr().err
    # a directory that is not a checkpoint: the loader's reason
    assert cli.main([*base, "--policy", f"ckpt:{tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert f"--policy ckpt:{tmp_path}: cannot build it: CheckpointError" in err and "config.json" in err


def test_collab_run_with_a_checkpoint_records_what_the_reader_accepts(tiny_ckpt, tmp_path, capsys):
    out = tmp_path / "rec"
    argv = ["run", "--policy", f"ckpt:{tiny_ckpt}", "--n", "4", "--tasks", "reach-v3", "--episodes-per-task", "1",
            "--max-steps", "10", "--no-stop-on-success", "--out", str(out), "--session", "ck", "--no-progress",
            "--json"]
    assert cli.main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["config"]["policy"] == f"ckpt:{tiny_ckpt}"
    assert report["config"]["env"] == {**report["config"]["env"], "image_size": 32, "state": "proprio", "render": True}
    (ep,) = report["episodes"]
    assert (ep["steps"], ep["expert_steps"], ep["policy_steps"]) == (10, 2, 8)
    summary = _read(out / "ck.mcap")
    assert summary["truncated"] is None or not summary["truncated"]
    (e,) = summary["episodes"]
    assert e["task"] == "reach-v3" and e["steps"] == 10 and e["expert_steps"] == 2
    from collab.record import read_recording

    (rec,) = read_recording(out / "ck.mcap").episodes
    assert rec.start.policy.startswith("vla-continuous@") and rec.start.state_dim == 4
    assert [(c.width, c.height) for c in rec.start.cameras] == [(32, 32)]

    # a flag the user gave that contradicts the checkpoint is refused, naming the right one
    assert cli.main([*argv[:-1], "--state", "full"]) == 2
    assert "needs --state proprio (it was trained so), not --state full" in capsys.readouterr().err


def test_checkpoint_and_scripted_policies_in_worker_processes(tiny_ckpt, tmp_path):
    cfg = RunConfig(env=EnvConfig(render=False), record=RecordConfig(out=str(tmp_path), session="w"),
                    policy=f"ckpt:{tiny_ckpt}", tasks=["reach-v3", "push-v3"], episodes_per_task=1, max_steps=5,
                    schedule="policy-only", expert=None, workers=2)
    cfg = apply_policy_env(cfg)
    assert (cfg.env.render, cfg.env.image_size, cfg.env.state) == (True, 32, "proprio")
    report = Runner(cfg).run()
    assert [r.steps for r in report.results] == [5, 5] and len(report.recordings) == 2
    assert sum(len(_read(p)["episodes"]) for p in report.recordings) == 2

    # --policy scripted: the noise-free expert as the policy (no camera needed)
    rs = tmp_path / "scripted"
    assert cli.main(["run", "--policy", "scripted", "--schedule", "policy-only", "--no-images", "--tasks",
                     "reach-v3", "--episodes-per-task", "1", "--out", str(rs), "--session", "s", "--no-progress"]) == 0
    (e,) = _read(rs / "s.mcap")["episodes"]
    assert e["success"] and e["expert_steps"] == 0
