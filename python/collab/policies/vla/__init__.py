"""Small VLA policies that train on a CPU: one family, three action heads named after the
paper's categories.

- ``vla-discrete``: 256 bins per action dimension over the min-max normalised range,
  cross-entropy, bin centres back (the paper's eq. 2); OpenVLA-like.
- ``vla-continuous``: action chunks regressed with L1 or MSE; Octo-like.
- ``vla-flow``: flow matching over action chunks, Euler steps at inference; π0-like.

Shared trunk: an image encoder trained from scratch (4 conv layers 32-64-128-128 stride 2,
or ResNet-18 random init), the instruction embedded by the frozen all-MiniLM-L6-v2 sentence
encoder, FiLM of the instruction into every conv block, optional proprio state, optional
history of k frames.

    from collab.policies.vla import make_config, build_model, train_step, make_optimizer
    from collab.policies.vla import save_checkpoint, load_policy
    cfg = make_config("flow", tasks=task_strings, state_dim=4, action_dim=4)
    model = build_model(cfg, stats)                 # stats: meta/stats.json (dict)
    opt = make_optimizer(model)
    loss = train_step(model, batch, opt)            # batch contract: collab.policies.vla.train
    save_checkpoint("ckpt/step-1000", model, lineage={...})
    policy = load_policy("ckpt/step-1000", state_dim=4, action_dim=4)   # a collab Policy

Importing this package imports torch only when a torch-backed name is first used (the
configs are plain dataclasses).
"""

from __future__ import annotations

import importlib
from typing import Any

from .config import HEADS, EncoderConfig, HeadConfig, VLAConfig, make_config

_LAZY = {
    "VLAModel": "model",
    "to_bins": "model",
    "from_bins": "model",
    "VLAPolicy": "policy",
    "build_model": "policy",
    "make_vla_policy": "policy",
    "vla_discrete": "policy",
    "vla_continuous": "policy",
    "vla_flow": "policy",
    "augment": "train",
    "train_step": "train",
    "make_optimizer": "train",
    "set_threads": "train",
    "CheckpointError": "checkpoint",
    "save_checkpoint": "checkpoint",
    "load_checkpoint": "checkpoint",
    "load_policy": "checkpoint",
    "verify_checkpoint": "checkpoint",
    "embed_instructions": "text",
}


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


__all__ = ["HEADS", "EncoderConfig", "HeadConfig", "VLAConfig", "make_config", *sorted(_LAZY)]
