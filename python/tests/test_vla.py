"""The VLA policies (collab.policies.vla): real torch, tiny models, 32x32 images.

The sentence encoder (all-MiniLM-L6-v2) is real too: loaded once per process (≈ 8 s) and
cached per instruction string.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from collab.policies import POLICIES  # noqa: E402
from collab.policies.vla import (  # noqa: E402
    CheckpointError,
    VLAConfig,
    VLAPolicy,
    augment,
    build_model,
    from_bins,
    load_checkpoint,
    load_policy,
    make_config,
    make_optimizer,
    save_checkpoint,
    to_bins,
    train_step,
)
from collab.policies.vla.checkpoint import FILES  # noqa: E402
from collab.policies.vla.model import Normalizer  # noqa: E402
from collab.types import Observation  # noqa: E402

HEADS = ["discrete", "continuous", "flow"]
TASKS = ["open the door", "push the puck to the goal"]
S, A, IMG = 4, 4, 32

STATS = {
    "action": {"mean": [0.1, -0.2, 0.0, 0.3], "std": [0.5, 0.4, 0.3, 0.6], "min": [-1.0] * 4, "max": [1.0] * 4},
    "observation.state": {
        "mean": [0.0, 0.6, 0.2, 0.5],
        "std": [0.1, 0.1, 0.05, 0.3],
        "min": [-0.5, 0.4, 0.05, 0.0],
        "max": [0.5, 0.9, 0.3, 1.0],
    },
    "observation.images.main": {"mean": [[[0.5]]] * 3},  # other features are ignored
}


def tiny(head: str, **kw) -> VLAConfig:
    base = dict(
        tasks=TASKS,
        state_dim=S,
        action_dim=A,
        image_size=IMG,
        d_model=32,
        encoder_widths=[8, 16],
        encoder_pool=2,
        encoder_out_dim=32,
        head_hidden=32,
        head_chunk=1 if head == "discrete" else 4,
        head_bins=256,
        head_flow_steps=4,
    )
    base.update(kw)
    return make_config(head, **base)


def batch_for(cfg: VLAConfig, b: int = 8, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    k = cfg.head.chunk
    shape = (b, IMG, IMG, 3) if cfg.history == 1 else (b, cfg.history, IMG, IMG, 3)
    pad = torch.zeros(b, k, dtype=torch.bool)
    pad[0, k - 1 :] = True  # one padded action at the end of an episode
    return {
        "observation.images.main": torch.randint(0, 256, shape, dtype=torch.uint8, generator=g),
        "observation.state": torch.rand(b, S, generator=g) * 0.5 + 0.3,
        "action": (torch.rand(b, k, A, generator=g) * 2 - 1) * 0.9,
        "action_is_pad": pad,
        "task_index": torch.randint(0, len(TASKS), (b,), generator=g),
    }


def fixed_loss(model, batch) -> float:
    model.eval()
    with torch.no_grad():
        return float(model.loss(batch, generator=torch.Generator().manual_seed(123)))


def obs(seed: int = 0, step: int = 0, state_dim: int = S) -> Observation:
    rng = np.random.default_rng(seed)
    return Observation(
        state=rng.uniform(0.3, 0.8, state_dim),
        images={"main": rng.integers(0, 256, (IMG, IMG, 3), dtype=np.uint8)},
        instruction=TASKS[seed % 2],
        task="door-open-v3",
        step=step,
    )


@pytest.fixture(scope="module")
def trained():
    """One briefly trained model per head (shared by the checkpoint tests)."""
    out = {}
    for head in HEADS:
        cfg = tiny(head)
        model = build_model(cfg, STATS)
        opt = make_optimizer(model, lr=3e-3)
        batch = batch_for(cfg)
        for _ in range(3):
            train_step(model, batch, opt, generator=torch.Generator().manual_seed(1))
        out[head] = model
    return out


@pytest.mark.parametrize("head", HEADS)
def test_a_few_steps_lower_the_loss(head):
    cfg = tiny(head)
    model = build_model(cfg, STATS)
    batch = batch_for(cfg)
    before = fixed_loss(model, batch)
    opt = make_optimizer(model, lr=3e-3)
    g = torch.Generator().manual_seed(0)
    losses = [train_step(model, batch, opt, augmentation=False, generator=g) for _ in range(25)]
    after = fixed_loss(model, batch)
    assert np.isfinite(losses).all()
    assert after < 0.8 * before, (head, before, after, losses)


def test_augmented_steps_and_history_train_too():
    cfg = tiny("continuous", history=2)
    model = build_model(cfg, STATS)
    batch = batch_for(cfg)
    assert batch["observation.images.main"].shape == (8, 2, IMG, IMG, 3)
    before = fixed_loss(model, batch)
    opt = make_optimizer(model, lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(25):
        train_step(model, batch, opt, augmentation=True, generator=g)
    assert fixed_loss(model, batch) < before


def test_instruction_strings_and_task_index_are_the_same_input():
    cfg = tiny("continuous")
    model = build_model(cfg, STATS)
    batch = batch_for(cfg)
    by_string = {k: v for k, v in batch.items() if k != "task_index"}
    by_string["task"] = [TASKS[i] for i in batch["task_index"].tolist()]
    assert fixed_loss(model, batch) == pytest.approx(fixed_loss(model, by_string), rel=1e-6)
    # The stored embeddings are the sentence encoder's: unit vectors, one per task.
    emb = model.task_embeddings
    assert emb.shape == (2, 384)
    assert torch.allclose(emb.norm(dim=1), torch.ones(2), atol=1e-4)


def test_padded_actions_do_not_count():
    cfg = tiny("continuous")
    model = build_model(cfg, STATS)
    batch = batch_for(cfg)
    changed = dict(batch, action=batch["action"].clone())
    changed["action"][0, -1] += 100.0  # the padded one
    assert fixed_loss(model, batch) == pytest.approx(fixed_loss(model, changed), rel=1e-6)


def test_discrete_bins_round_trip_within_half_a_bin():
    bins = 256
    x = torch.cat([torch.linspace(-1, 1, 10001), torch.tensor([-1.0, 1.0, 0.0, -0.99999, 0.99999])])
    idx = to_bins(x, bins)
    assert int(idx.min()) == 0 and int(idx.max()) == bins - 1
    assert float((from_bins(idx, bins) - x).abs().max()) <= 1.0 / bins + 1e-6
    # ... and in action units, through the min-max normaliser: half a bin is (max - min) / 512.
    stats = {"action": {"mean": [0.0] * 2, "std": [1.0] * 2, "min": [-2.0, 0.0], "max": [2.0, 10.0]}}
    norm = Normalizer(stats, "minmax", [("action", 2)])
    raw = torch.stack([torch.linspace(-2, 2, 999), torch.linspace(0, 10, 999)], dim=1)
    back = norm.unnorm("action", from_bins(to_bins(norm.norm("action", raw), bins), bins))
    half = torch.tensor([4.0, 10.0]) / (2 * bins)
    assert ((back - raw).abs() <= half + 1e-5).all()
    # Every bin centre maps to its own bin.
    centres = from_bins(torch.arange(bins), bins)
    assert torch.equal(to_bins(centres, bins), torch.arange(bins))


def test_augment_is_per_sample_bounded_and_seeded():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(6, 2, 3, IMG, IMG, generator=g)
    x[:, 1] = x[:, 0]  # two identical frames per sample
    y1 = augment(x, generator=torch.Generator().manual_seed(5))
    y2 = augment(x, generator=torch.Generator().manual_seed(5))
    assert y1.shape == x.shape and torch.equal(y1, y2)
    assert float(y1.min()) >= 0.0 and float(y1.max()) <= 1.0
    assert torch.allclose(y1[:, 0], y1[:, 1])  # a sample's frames share the parameters
    same = x[:1].expand(6, -1, -1, -1, -1)
    z = augment(same, generator=torch.Generator().manual_seed(5))
    assert not torch.allclose(z[0], z[1])  # samples get their own


@pytest.mark.parametrize("head", HEADS)
def test_checkpoint_round_trips(trained, tmp_path, head):
    model = trained[head]
    lineage = {"dataset": "/data/mt10", "version": 3, "steps": 3, "seed": 0}
    path = save_checkpoint(tmp_path / "ckpt", model, model.config, STATS, lineage)
    assert sorted(p.name for p in path.iterdir()) == sorted(FILES)
    sha = hashlib.sha256((path / "model.safetensors").read_bytes()).hexdigest()
    assert (path / "model.sha256").read_text() == f"{sha}  model.safetensors\n"
    assert json.loads((path / "lineage.json").read_text()) == lineage
    norm = json.loads((path / "normalization.json").read_text())
    assert norm["mode"] == ("minmax" if head == "discrete" else "zscore")
    assert norm["stats"]["action"]["std"] == STATS["action"]["std"]
    assert json.loads((path / "config.json").read_text())["policy"] == f"vla-{head}"

    original = VLAPolicy(model)
    loaded = load_policy(path, state_dim=S, action_dim=A)
    assert loaded.name == f"vla-{head}@{sha[:12]}"
    assert loaded.config == model.config
    for p in (original, loaded):
        p.reset(seed=7, instruction=TASKS[0])
    for i in range(3):
        a, b = original.act(obs(i, step=i)), loaded.act(obs(i, step=i))
        assert a.shape == (A,) and a.dtype == np.float32
        np.testing.assert_array_equal(a, b)
    # Same seed, same actions (the flow head's noise is seeded by reset).
    loaded.reset(seed=7)
    first = loaded.act(obs(0))
    loaded.reset(seed=7)
    np.testing.assert_array_equal(first, loaded.act(obs(0)))

    _, config, stats, lin, _ = load_checkpoint(path)
    assert config == model.config and lin == lineage and stats["action"]["min"] == STATS["action"]["min"]


def test_an_existing_checkpoint_is_not_overwritten_by_accident(trained, tmp_path):
    path = save_checkpoint(tmp_path / "c", trained["continuous"], lineage={"n": 1})
    with pytest.raises(FileExistsError, match="exists and is not empty"):
        save_checkpoint(path, trained["continuous"])
    save_checkpoint(path, trained["continuous"], lineage={"n": 2}, overwrite=True)
    assert json.loads((path / "lineage.json").read_text()) == {"n": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["c"]  # no temporary folder left


@pytest.mark.parametrize("missing", FILES)
def test_a_checkpoint_with_a_missing_file_names_it(trained, tmp_path, missing):
    path = save_checkpoint(tmp_path / "ckpt", trained["continuous"])
    (path / missing).unlink()
    with pytest.raises(CheckpointError, match=f"missing {missing}") as e:
        load_policy(path)
    assert e.value.file == missing


def test_a_checkpoint_with_a_wrong_sha256_names_the_weights(trained, tmp_path):
    path = save_checkpoint(tmp_path / "ckpt", trained["flow"])
    data = bytearray((path / "model.safetensors").read_bytes())
    data[-1] ^= 0xFF  # one flipped byte in the last tensor
    (path / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"model\.safetensors has sha256 [0-9a-f]{64}, model\.sha256 says") as e:
        load_policy(path)
    assert e.value.file == "model.safetensors"
    (path / "model.sha256").write_text("not a hash\n")
    with pytest.raises(CheckpointError, match=r"model\.sha256 holds no sha256"):
        load_policy(path)


def test_state_and_action_size_mismatches_raise(trained, tmp_path):
    path = save_checkpoint(tmp_path / "ckpt", trained["discrete"])
    with pytest.raises(CheckpointError, match="state size 4, expected 39"):
        load_policy(path, state_dim=39, action_dim=4)
    with pytest.raises(CheckpointError, match="action size 4, expected 3"):
        load_policy(path, state_dim=4, action_dim=3)
    policy = load_policy(path, state_dim=4, action_dim=4)
    policy.reset(seed=0)
    with pytest.raises(ValueError, match="trained on a 4-d state, the observation has 39"):
        policy.act(obs(0, state_dim=39))
    with pytest.raises(ValueError, match="needs camera 'main'"):
        policy.act(Observation(state=np.zeros(4), images={}, instruction=TASKS[0]))


def test_chunk_execution_and_temporal_ensembling(trained, tmp_path):
    path = save_checkpoint(tmp_path / "ckpt", trained["continuous"])  # chunk 4
    chunked = load_policy(path, action_steps=3)
    chunked.reset(seed=0)
    assert chunked.act(obs(0)).shape == (3, A)
    ens = load_policy(path, temporal_ensemble=0.5)
    ens.reset(seed=0)
    plain = load_policy(path)
    plain.reset(seed=0)
    first = obs(0, step=0)
    np.testing.assert_allclose(ens.act(first), plain.act(first), rtol=1e-6)  # one prediction so far
    second = obs(1, step=1)
    a = ens.act(second)
    chunk0, chunk1 = plain.predict_chunk(first), plain.predict_chunk(second)
    w = np.exp(-0.5 * np.arange(2))
    np.testing.assert_allclose(a, (w[0] * chunk0[1] + w[1] * chunk1[0]) / w.sum(), rtol=1e-5, atol=1e-6)


def test_the_registry_builds_vla_policies_and_checkpoints(trained, tmp_path):
    assert {"vla-discrete", "vla-continuous", "vla-flow", "ckpt"} <= set(POLICIES.names())
    p = POLICIES.make("vla-flow", stats=STATS, config=tiny("flow"))
    p.reset(seed=0)
    assert p.act(obs(0)).shape == (A,)
    path = save_checkpoint(tmp_path / "ckpt", trained["discrete"])
    q = POLICIES.make("ckpt", path=str(path), state_dim=4, action_dim=4)
    q.reset(seed=0)
    assert q.act(obs(0)).shape == (A,) and q.name.startswith("vla-discrete@")


PROBE = """
import json, sys
import collab.policies, collab.policies.vla
from collab.policies import POLICIES
from collab.policies.vla import VLAConfig, make_config
from collab.policies.vla.checkpoint import CheckpointError, FILES
make_config("flow", head_chunk=8).to_dict()
before = "torch" in sys.modules
POLICIES.factory("vla-flow")
print(json.dumps({"before": before, "after": "torch" in sys.modules, "names": POLICIES.names()}))
"""


def test_importing_collab_policies_does_not_import_torch(subprocess_env):
    out = subprocess.run([sys.executable, "-c", PROBE], env=subprocess_env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["before"] is False  # the policies, the VLA configs, the checkpoint errors: no torch
    assert d["after"] is True  # control: building a VLA policy's factory does import it
    assert "ckpt" in d["names"]


def test_configs_round_trip_and_reject_bad_values():
    cfg = tiny("flow", history=3, encoder_kind="resnet18", temporal_ensemble=0.01)
    d = json.loads(json.dumps(cfg.to_dict()))
    assert VLAConfig.from_dict(d) == cfg
    with pytest.raises(ValueError, match="unknown fields"):
        VLAConfig.from_dict({**d, "surprise": 1})
    with pytest.raises(ValueError, match="action_steps"):
        tiny("continuous", action_steps=9)
    with pytest.raises(ValueError, match="unknown head kind"):
        make_config("diffusion")


def test_resnet18_encoder_option_runs():
    cfg = tiny("continuous", encoder_kind="resnet18", encoder_pool=1)
    model = build_model(cfg, STATS)
    opt = make_optimizer(model, lr=1e-3)
    loss = train_step(model, batch_for(cfg, b=2), opt, augmentation=False)
    assert np.isfinite(loss)


def test_collab_evaluate_resolves_ckpt_dir_to_this_loader(trained, tmp_path):
    """``--policy ckpt:DIR`` (collab evaluate) goes through the ``ckpt`` policy registered here."""
    P = pytest.importorskip("collab.evaluate.policies")
    path = save_checkpoint(tmp_path / "ckpt", trained["continuous"])
    r = P.resolve_policy(f"ckpt:{path}")
    policy = r.build()
    assert isinstance(policy, VLAPolicy) and r.checkpoint["model_sha256"].startswith(policy.name.split("@")[1])
    assert P.env_overrides(policy, "checkpoint") == {"render": True, "image_size": IMG, "state": "proprio"}
    policy.reset(seed=0)
    assert policy.act(obs(0)).shape == (A,)
