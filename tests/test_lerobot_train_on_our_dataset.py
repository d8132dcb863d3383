"""LeRobot's own trainer (`lerobot-train`) on a dataset written by collab-data, offline, then
the checkpoint it writes acting in MetaWorld through collab's LeRobot adapter."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from collab.record import CameraSpec, Recorder
from conftest import collab_data, synthetic_frames

# The project installs these (python/requirements-dev.txt): a missing one is a failure, not a skip.
for _needed in ("torch", "lerobot", "accelerate"):  # lerobot-train refuses to start without accelerate
    importlib.import_module(_needed)

INSTRUCTION = "reach the goal position"
TINY_ACT = [
    "--policy.dim_model=64", "--policy.dim_feedforward=128", "--policy.n_heads=2",
    "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.n_vae_encoder_layers=1",
    "--policy.latent_dim=8", "--policy.chunk_size=10", "--policy.n_action_steps=10",
    "--policy.pretrained_backbone_weights=null",
]


def lerobot_train() -> list[str]:
    """The installed console script, else the module it runs."""
    script = Path(sys.executable).with_name("lerobot-train")
    return [str(script)] if script.exists() else [sys.executable, "-m", "lerobot.scripts.lerobot_train"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("lrtrain")
    rng = np.random.default_rng(7)
    with Recorder(tmp / "s.mcap") as rec:
        for n in (12, 10, 9):
            rec.start_episode(task="reach-v3", instruction=INSTRUCTION, fps=80, state_dim=4, action_dim=4,
                              cameras=[CameraSpec("main", 64, 64, "png")], policy="noisy-scripted@0")
            for img in synthetic_frames(rng, n):
                rec.step(rng.standard_normal(4).astype(np.float32), rng.uniform(-1, 1, 4).astype(np.float32),
                         actor="policy", images={"main": img}, reward=0.0, success=False)
            rec.end_episode(success=False, reason="max_steps")
    root = tmp / "ds"
    collab_data("ingest", tmp / "s.mcap", "--dataset", root, "--quiet", "--no-quarantine")
    return root


def test_lerobot_train_on_our_dataset_then_act_through_the_adapter(dataset, tmp_path):
    out = tmp_path / "train"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "WANDB_MODE": "disabled"}
    cmd = [
        *lerobot_train(),
        "--dataset.repo_id=local/x", f"--dataset.root={dataset}",
        "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false", *TINY_ACT,
        "--steps=3", "--batch_size=2", "--num_workers=0", "--save_freq=3", "--log_freq=1",
        "--wandb.enable=false", f"--output_dir={out}",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    assert "End of training" in proc.stdout + proc.stderr

    ckpt = out / "checkpoints" / "000003" / "pretrained_model"
    names = {p.name for p in ckpt.iterdir()}
    assert {"config.json", "model.safetensors", "train_config.json",
            "policy_preprocessor.json", "policy_postprocessor.json"} <= names
    assert (out / "checkpoints" / "last").resolve() == ckpt.parent.resolve()

    # The output directory, the checkpoint and its pretrained_model/ all name the same policy.
    from collab.envs import MetaWorldEnv, suite_for
    from collab.policies.lerobot_adapter import load_policy, make_act

    policy = make_act(path=out)
    assert policy.name == "lerobot-act@000003" and policy.config.chunk_size == 10
    assert policy.env_overrides() == {"render": True, "image_size": 64, "state": "proprio"}
    with MetaWorldEnv("reach-v3", image_size=64, state="proprio") as mw:
        obs = mw.reset(suite_for("eval-v1", "MT10").variant("reach-v3", 0))
        policy.reset(seed=0, instruction=mw.instruction)
        actions = [policy.act(obs)]
        for _ in range(3):
            obs = mw.step(actions[-1]).observation
            actions.append(policy.act(obs))
    actions = np.stack(actions)
    assert actions.shape == (4, mw.action_dim) and np.all(np.isfinite(actions)) and np.all(np.abs(actions) <= 1)

    # The checkpoint folder itself loads too, and the same observation gives the same action.
    again = load_policy(ckpt.parent)
    for p in (policy, again):
        p.reset(seed=0)
    np.testing.assert_array_equal(again.act(obs), policy.act(obs))
