"""The LeRobot adapter (collab.policies.lerobot_adapter): a real LeRobot ACT policy (tiny,
random init) built from a dataset recorded with collab's Recorder and ingested by the real
collab-data binary, acting on a real MetaWorld observation (camera on)."""

from __future__ import annotations

import importlib
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

# The project installs torch and lerobot (python/requirements-dev.txt): missing is a failure.
import torch

from collab.factory import Factories
from collab.policies.base import Policy
from collab.policies.lerobot_adapter import (
    LeRobotAdapterError,
    LeRobotPolicy,
    build,
    load_policy,
    make_act,
    pretrained_folder,
)
from collab.types import Observation
from collab_fixtures import REPO_ROOT

os.environ.setdefault("HF_HUB_OFFLINE", "1")
COLLAB_DATA = Path(os.environ.get("COLLAB_DATA_BIN", REPO_ROOT / "target" / "release" / "collab-data"))
IMG = 64
INSTRUCTION = "reach the goal position"


def make_dataset(root: Path, *, state_dim: int = 4, lengths=(12, 10, 9), seed: int = 0) -> Path:
    """A small dataset: episodes with synthetic 64x64 frames, recorded and ingested for real."""
    from collab.record import CameraSpec, Recorder

    if not COLLAB_DATA.exists():
        pytest.fail(f"{COLLAB_DATA} is missing: run scripts/setup.sh (it builds the workspace)")
    rng = np.random.default_rng(seed)
    rec_path = root.parent / f"{root.name}.mcap"
    y, x = np.mgrid[0:IMG, 0:IMG]
    base = np.stack([x * 255 // IMG, y * 255 // IMG, np.full_like(x, 96)], axis=-1).astype(np.uint8)
    with Recorder(rec_path) as rec:
        for n in lengths:
            rec.start_episode(
                task="reach-v3", instruction=INSTRUCTION, fps=80, state_dim=state_dim, action_dim=4,
                cameras=[CameraSpec("main", IMG, IMG, "png")], policy="noisy-scripted@0",
            )
            for k in range(n):
                img = base.copy()
                img[(3 * k) % 56 : (3 * k) % 56 + 8, 10:18] = rng.integers(0, 256, 3, dtype=np.uint8)
                rec.step(rng.standard_normal(state_dim).astype(np.float32), rng.uniform(-1, 1, 4).astype(np.float32),
                         actor="policy", images={"main": img}, reward=0.0, success=False)
            rec.end_episode(success=False, reason="max_steps")
    proc = subprocess.run(
        [str(COLLAB_DATA), "ingest", str(rec_path), "--dataset", str(root), "--quiet", "--no-quarantine"],
        capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stderr
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("lerobot") / "ds")


@pytest.fixture(scope="module")
def act(dataset) -> LeRobotPolicy:
    """Built the way `collab.policies.POLICIES` builds it: a lazy "module:attr" factory."""
    reg: Factories[Policy] = Factories("policy")
    reg.register("lerobot-act", "collab.policies.lerobot_adapter:make_act")
    return reg.make("lerobot-act", dataset=str(dataset), seed=0)


@pytest.fixture(scope="module")
def metaworld():
    """Three consecutive real observations of reach-v3 (proprio state, the paper's camera)."""
    from collab.envs import MetaWorldEnv, suite_for

    with MetaWorldEnv("reach-v3", image_size=IMG, state="proprio") as env:
        obs = [env.reset(suite_for("eval-v1", "MT10").variant("reach-v3", 0))]
        for _ in range(2):
            obs.append(env.step(np.zeros(4)).observation)
        yield env, obs


def run(policy: LeRobotPolicy, observations, seed: int = 7) -> np.ndarray:
    policy.reset(seed=seed, task="reach-v3", instruction=INSTRUCTION)
    return np.stack([policy.act(o) for o in observations])


def test_act_on_a_metaworld_observation(act, metaworld):
    env, obs = metaworld
    assert isinstance(act, Policy) and act.config.type == "act"
    assert act.name == "lerobot-act@ds"
    assert act.env_overrides() == {"render": True, "image_size": IMG, "state": "proprio"}
    assert obs[0].images["main"].shape == (IMG, IMG, 3) and obs[0].state.shape == (4,)

    actions = run(act, obs)
    assert actions.shape == (3, env.action_dim) and actions.dtype == np.float32
    assert np.all(np.isfinite(actions)) and np.all(np.abs(actions) <= 1.0)  # the adapter clips
    # The batch LeRobot sees: float images [1, 3, H, W] in [0, 1], the state, the instruction.
    b = act.batch(obs[0])
    img = b["observation.images.main"]
    assert img.shape == (1, 3, IMG, IMG) and img.dtype == torch.float32
    np.testing.assert_array_equal((img[0].permute(1, 2, 0) * 255).round().byte().numpy(), obs[0].images["main"])
    np.testing.assert_allclose(b["observation.state"][0].numpy(), obs[0].state.astype(np.float32))
    assert b["task"] == [INSTRUCTION]
    # Unclipped, the action is the postprocessor's (unnormalised) output of the same queue.
    act.clip = False
    try:
        raw = run(act, obs)
    finally:
        act.clip = True
    np.testing.assert_array_equal(np.clip(raw, -1, 1), actions)


def test_normalisation_uses_the_dataset_stats(act, dataset, metaworld):
    import json

    stats = json.loads((dataset / "meta" / "stats.json").read_text())
    _, obs = metaworld
    normed = act.preprocessor(act.batch(obs[0]))["observation.state"][0].numpy()
    mean, std = (np.asarray(stats["observation.state"][k], dtype=np.float32) for k in ("mean", "std"))
    np.testing.assert_allclose(normed, (obs[0].state.astype(np.float32) - mean) / (std + 1e-8), rtol=1e-4, atol=1e-4)


def test_the_action_queue_is_played_out_and_reset_or_a_gap_clears_it(act, metaworld):
    _, obs = metaworld
    calls = []
    inner = act.policy.predict_action_chunk

    def counting(batch, **kw):
        calls.append(1)
        return inner(batch, **kw)

    act.policy.predict_action_chunk = counting
    try:
        run(act, obs)
        assert len(calls) == 1  # one chunk of n_action_steps=10 serves the three steps
        run(act, obs[:1])
        assert len(calls) == 2  # reset emptied the queue
        later = Observation(**{**obs[1].__dict__, "step": obs[1].step + 5})  # the expert acted in between
        act.act(later)
        assert len(calls) == 3
    finally:
        del act.policy.predict_action_chunk


def test_save_pretrained_then_load_gives_the_same_actions(act, dataset, metaworld, tmp_path):
    _, obs = metaworld
    before = run(act, obs)
    folder = act.save_pretrained(tmp_path / "saved")
    assert {"config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"} <= {
        p.name for p in folder.iterdir()
    }
    loaded = load_policy(folder)
    assert loaded.config.type == "act" and loaded.config.chunk_size == act.config.chunk_size
    np.testing.assert_array_equal(run(loaded, obs), before)
    np.testing.assert_array_equal(run(act, obs), before)  # deterministic: eval mode, seeded reset
    # Renormalised with a dataset's stats (here the same dataset's): the same actions again.
    np.testing.assert_array_equal(run(load_policy(folder, dataset=dataset), obs), before)
    assert pretrained_folder(tmp_path / "saved") == folder


def test_clear_errors(act, dataset, metaworld, tmp_path):
    _, obs = metaworld
    o = obs[0]
    with pytest.raises(LeRobotAdapterError, match=r"needs camera 'main'; the observation has \['wrist'\]"):
        act.act(Observation(**{**o.__dict__, "images": {"wrist": o.images["main"]}}))
    with pytest.raises(LeRobotAdapterError, match=r"is the camera on"):
        act.act(Observation(**{**o.__dict__, "images": {}}))
    with pytest.raises(LeRobotAdapterError, match=r"gives 32x32 images, the policy's '.*main' is 64x64"):
        act.act(Observation(**{**o.__dict__, "images": {"main": o.images["main"][:32, :32]}}))
    with pytest.raises(LeRobotAdapterError, match=r"'observation.state' has size 4, Observation.state has 39"):
        act.act(Observation(**{**o.__dict__, "state": o.sim_state}))
    with pytest.raises(LeRobotAdapterError, match=r"outputs 4-d actions, the environment takes 7-d"):
        LeRobotPolicy(act.policy, act.preprocessor, act.postprocessor, action_dim=7)
    with pytest.raises(LeRobotAdapterError, match=r"does not exist"):
        load_policy(tmp_path / "nowhere")
    with pytest.raises(LeRobotAdapterError, match=r"holds no LeRobot policy"):
        load_policy(tmp_path)
    with pytest.raises(LeRobotAdapterError, match=r"not a LeRobot dataset folder"):
        build("act", dataset=tmp_path)
    with pytest.raises(LeRobotAdapterError, match=r"give dataset=DIR \(a new policy\) or path=DIR"):
        make_act()


def test_a_full_state_dataset_gives_a_full_state_policy(tmp_path, metaworld):
    ds = make_dataset(tmp_path / "full", state_dim=39, lengths=(6, 5))
    p = build("act", dataset=ds, dim_model=32, dim_feedforward=64)
    assert p.env_overrides()["state"] == "full"
    _, obs = metaworld
    with pytest.raises(LeRobotAdapterError, match=r"has size 39, Observation.state has 4 \(the environment's "
                       r"state='full' gives 39\)"):
        p.act(obs[0])
    full = Observation(**{**obs[0].__dict__, "state": obs[0].sim_state})
    p.reset(seed=0)
    assert p.act(full).shape == (4,)


def test_diffusion_acts_and_round_trips(dataset, metaworld, tmp_path):
    """A stochastic policy (DDPM sampling), an observation history of 2: seeded per episode."""
    importlib.import_module("diffusers")  # installed by the project: LeRobot's diffusion policy needs it
    from collab.policies.lerobot_adapter import make_diffusion

    p = make_diffusion(dataset=str(dataset), seed=0)
    assert p.config.type == "diffusion" and p.config.n_obs_steps == 2
    _, obs = metaworld
    first = run(p, obs, seed=11)
    assert first.shape == (3, 4) and np.all(np.isfinite(first)) and np.all(np.abs(first) <= 1.0)
    np.testing.assert_array_equal(run(p, obs, seed=11), first)
    assert not np.array_equal(run(p, obs, seed=12), first)  # the seed drives the sampling noise
    loaded = make_diffusion(path=p.save_pretrained(tmp_path / "diffusion"))
    np.testing.assert_array_equal(run(loaded, obs, seed=11), first)
    with pytest.raises(LeRobotAdapterError, match=r"holds a 'diffusion' policy, not 'act'"):
        make_act(path=tmp_path / "diffusion")


def test_runs_in_the_runner_with_the_expert_taking_turns(act, tmp_path):
    """`collab`'s runner (fixed-interval:4 with the scripted expert, recorded) plays a saved
    ACT policy built in the worker from a picklable factory; the same seed gives the same run."""
    import functools

    from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner

    folder = act.save_pretrained(tmp_path / "act")
    cfg = lambda out: RunConfig(
        env=EnvConfig(image_size=IMG, state="proprio"), record=RecordConfig(out=str(out)), seed_set="eval-v1",
        tasks=["reach-v3"], episodes_per_task=1, schedule="fixed-interval:4",
        policy=functools.partial(load_policy, str(folder)), expert="scripted", max_steps=12, stop_on_success=False,
    )
    one, two = Runner(cfg(tmp_path / "r1")).run(), Runner(cfg(tmp_path / "r2")).run()
    (r,) = one.results
    assert r.steps == 12 and r.expert_steps > 0 and r.policy_steps == 12 - r.expert_steps
    assert one.recordings and r.trajectory_sha256 == two.results[0].trajectory_sha256
