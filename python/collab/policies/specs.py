"""Policy specs: what ``--policy`` names, resolved once for ``collab run`` and ``collab evaluate``.

- a name registered in `collab.policies.POLICIES` (``noisy-scripted``, ``random``,
  ``scripted``, ``vla-*``), built as ``POLICIES.make(name, **kwargs)``;
- ``ckpt:DIR``: a trained checkpoint, ``POLICIES.make("ckpt", path=DIR)`` (the VLA loader,
  `collab.policies.vla.checkpoint.load_policy`). The directory must exist; the loader checks
  the rest (files, sha256, sizes) when the policy is built.

`resolve_policy_spec` returns a zero-argument factory that pickles (a `functools.partial` of
the top-level `build_policy`), so spawned worker processes build their own copy.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..types import Observation
from .base import Policy

CKPT = "ckpt:"


class PolicySpecError(ValueError):
    """A ``--policy`` that names no policy (unknown name, ``ckpt:`` without an existing
    directory, arguments the policy does not take); the message says which."""


class ScriptedPolicy(Policy):
    """MetaWorld's scripted policy for the observation's task, as a policy (no noise): the
    expert's actions, the ceiling a learned policy is compared to. Registered as ``scripted``."""

    name = "scripted@metaworld"

    def act(self, observation: Observation) -> np.ndarray:
        from ..experts.scripted import scripted_action

        if observation.sim_state is None:
            raise ValueError("the scripted policy needs observation.sim_state (the full MetaWorld observation)")
        return scripted_action(observation.task, observation.sim_state)


def known_policy_specs() -> list[str]:
    """What ``--policy`` accepts: the registered names (but the bare ``ckpt``) and ``ckpt:DIR``."""
    from . import POLICIES

    return sorted({*POLICIES.names(), f"{CKPT}DIR"} - {CKPT.rstrip(":")})


def build_policy(name: str, kwargs: Mapping[str, Any] | None = None) -> Policy:
    """``POLICIES.make(name, **kwargs)`` (top-level, so a partial of it pickles)."""
    from . import POLICIES

    return POLICIES.make(name, **dict(kwargs or {}))


def is_checkpoint_spec(spec: object) -> bool:
    return isinstance(spec, str) and (spec.strip().startswith(CKPT) or spec.strip() == CKPT.rstrip(":"))


def checkpoint_path(spec: str) -> Path:
    """The resolved directory of ``ckpt:DIR``, or a `PolicySpecError` naming what is wrong."""
    spec = str(spec).strip()
    raw = spec[len(CKPT) :] if spec.startswith(CKPT) else ""
    if not raw:
        raise PolicySpecError(f"--policy {spec} names no checkpoint directory: --policy ckpt:DIR")
    path = Path(raw).expanduser()
    if not path.is_dir():
        what = "is not a directory" if path.exists() else "does not exist"
        raise PolicySpecError(f"--policy {spec}: checkpoint directory {str(path)!r} {what}")
    return path.resolve()


def resolve_policy_spec(spec: str, kwargs: Mapping[str, Any] | None = None) -> Callable[[], Policy]:
    """``--policy`` -> a picklable zero-argument factory (nothing is built yet). Fails here,
    with a `PolicySpecError`, for an unknown name or a checkpoint directory that does not
    exist; ``kwargs`` go to a named policy's factory (a checkpoint takes none)."""
    from . import POLICIES

    spec = str(spec).strip()
    kwargs = dict(kwargs or {})
    if is_checkpoint_spec(spec):
        path = checkpoint_path(spec)
        if kwargs:
            raise PolicySpecError(f"--policy {spec}: a checkpoint takes no policy arguments (got {sorted(kwargs)})")
        return functools.partial(build_policy, "ckpt", {"path": str(path)})
    if not spec:
        raise PolicySpecError("--policy is empty")
    if spec not in POLICIES:
        raise PolicySpecError(f"unknown policy {spec!r} (known: {', '.join(known_policy_specs())})")
    return functools.partial(build_policy, spec, kwargs)


__all__ = [
    "CKPT",
    "PolicySpecError",
    "ScriptedPolicy",
    "build_policy",
    "checkpoint_path",
    "is_checkpoint_spec",
    "known_policy_specs",
    "resolve_policy_spec",
]
