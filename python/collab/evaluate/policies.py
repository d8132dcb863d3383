"""Which policy ``--policy`` names, resolved through the registries.

- a name registered in `collab.policies.POLICIES` ("noisy-scripted", "random", "scripted",
  "vla-*"), built with `make_policy`;
- ``scripted``: MetaWorld's scripted policy as a `Policy` (the expert's actions, noise-free;
  the ceiling a learned policy is compared to), registered as ``scripted`` in
  `collab.policies.POLICIES` (`collab.policies.ScriptedPolicy`);
- ``ckpt:DIR``: a trained checkpoint, loaded by the factory registered for the ``ckpt``
  scheme in `CHECKPOINT_LOADERS` (`load_vla_checkpoint`): the policy registered as ``ckpt``
  in `collab.policies.POLICIES` when there is one, else ``load_policy`` of
  ``collab.policies.vla`` (or its ``checkpoint`` module), called as ``loader(DIR) ->
  Policy``. Until one exists, ``ckpt:`` fails with a message saying so. Another loader (a
  LeRobot adapter) is one more ``register`` call.

The general part (names, ``ckpt:DIR``, the picklable factory) is
`collab.policies.resolve_policy_spec`, which ``collab run`` uses too; this module adds what
an evaluation records (the checkpoint's path and sha256) and its error type.

The environment a loaded policy needs: its ``env_overrides`` (a mapping of
`collab.runner.EnvConfig` fields: ``{"image_size": 64, "state": "proprio", "render":
True}``) when it has one, else read from its ``config`` (``image_size``, ``state_dim``: 4 is
the proprio state, 39 the full one), else the camera on at the default size with the full
state. Scripted policies need no camera (they read the privileged ``sim_state``).

Every factory here is a top-level function or a `functools.partial` of one, so worker
processes (spawned) build their own copy.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..envs.spec import STATE_MODES
from ..factory import Factories
from ..policies.base import Policy
from ..policies.specs import (
    PolicySpecError,
    ScriptedPolicy,
    build_policy,
    checkpoint_path,
    known_policy_specs,
    resolve_policy_spec,
)
from .config import EvaluationError

CKPT = "ckpt:"
STATE_SIZES = {n: mode for mode, n in STATE_MODES.items()}  # 4 -> "proprio", 39 -> "full"

#: Checkpoint scheme -> loader ``(path: str, **kwargs) -> Policy`` ("module:attr", imported on use).
CHECKPOINT_LOADERS: Factories[Policy] = Factories("checkpoint loader")
CHECKPOINT_LOADERS.register("ckpt", "collab.evaluate.policies:load_vla_checkpoint")
VLA_MODULES = ("collab.policies.vla", "collab.policies.vla.checkpoint")


def known_policies() -> list[str]:
    return known_policy_specs()


def make_named_policy(name: str, kwargs: Mapping[str, Any] | None = None) -> Policy:
    """A registered (or ``scripted``) policy by name."""
    from ..policies import POLICIES

    if name in POLICIES:
        return build_policy(name, kwargs)
    raise EvaluationError(f"unknown policy {name!r} (known: {', '.join(known_policies())})")


def _missing(scheme: str, what: str) -> EvaluationError:
    builtin = ", ".join(n for n in known_policies() if ":" not in n)
    return EvaluationError(f"--policy {scheme}:DIR needs {what}; evaluate a built-in policy instead ({builtin})")


def vla_checkpoint_loader() -> Callable[..., Policy]:
    """``POLICIES["ckpt"]`` if registered, else ``load_policy`` of the VLA package."""
    import importlib

    from ..policies import POLICIES

    if "ckpt" in POLICIES:
        return POLICIES.factory("ckpt")
    for module in VLA_MODULES:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                if module == VLA_MODULES[0]:
                    what = f"{module} (the trained VLA policies), which this installation does not have"
                    raise _missing("ckpt", what) from None
                continue
            raise _missing("ckpt", f"the module {e.name!r} (collab[train]), which is not installed") from e
        loader = getattr(mod, "load_policy", None)
        if callable(loader):
            return loader
    raise _missing(
        "ckpt",
        f"a checkpoint loader: neither a 'ckpt' policy in collab.policies.POLICIES nor load_policy in "
        f"{' / '.join(VLA_MODULES)} exists yet",
    )


def load_vla_checkpoint(path: str, **kwargs: Any) -> Policy:
    """The ``ckpt:`` loader: the VLA policy saved in the directory ``path``."""
    return vla_checkpoint_loader()(path, **kwargs)


def checkpoint_loader(scheme: str = "ckpt") -> Callable[..., Policy]:
    """The loader registered for ``scheme``, or an `EvaluationError` saying what is missing."""
    try:
        loader = CHECKPOINT_LOADERS.factory(scheme)
    except KeyError:
        raise EvaluationError(f"no checkpoint loader for {scheme}: (known: {CHECKPOINT_LOADERS.names()})") from None
    except (ModuleNotFoundError, AttributeError) as e:
        raise _missing(scheme, f"its checkpoint loader, which cannot be imported ({e})") from e
    if loader is load_vla_checkpoint:
        vla_checkpoint_loader()  # fails now, with the reason
    return loader


def load_checkpoint_policy(path: str, scheme: str = "ckpt", **kwargs: Any) -> Policy:
    """Builds the policy of the checkpoint at ``path`` (in this process)."""
    return checkpoint_loader(scheme)(path, **kwargs)


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class ResolvedPolicy:
    """What ``--policy`` resolved to: a picklable zero-argument factory, plus what the
    results record about it."""

    spec: str
    kind: str  # "builtin" | "checkpoint"
    factory: Callable[[], Policy]
    checkpoint: dict[str, Any] | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)

    def build(self) -> Policy:
        return self.factory()


def resolve_policy(spec: str, kwargs: Mapping[str, Any] | None = None) -> ResolvedPolicy:
    """``--policy`` -> a `ResolvedPolicy` (nothing is built yet, but a checkpoint directory
    that does not exist or a loader that is missing fails here)."""
    spec = str(spec).strip()
    kwargs = dict(kwargs or {})
    from ..policies import POLICIES

    if spec.startswith(CKPT) or spec == CKPT.rstrip(":"):
        try:
            path = checkpoint_path(spec)
        except PolicySpecError as e:
            raise EvaluationError(str(e)) from None
        if kwargs:
            raise EvaluationError(f"--noise-std / --dropout apply to noisy-scripted, not to a checkpoint ({spec})")
        checkpoint_loader("ckpt")  # fails now, with the reason, rather than in every worker
        info: dict[str, Any] = {"path": str(path)}
        weights = path / "model.safetensors"
        if weights.is_file():
            info["model_sha256"] = _file_sha256(weights)
        if "ckpt" in POLICIES:
            factory = resolve_policy_spec(f"{CKPT}{path}")
        else:  # a loader found outside the registry (vla_checkpoint_loader)
            factory = functools.partial(load_checkpoint_policy, str(path))
        return ResolvedPolicy(spec, "checkpoint", factory, info)
    if spec not in POLICIES:
        raise EvaluationError(f"unknown policy {spec!r} (known: {', '.join(known_policies())})")
    if kwargs and spec != "noisy-scripted":
        raise EvaluationError(f"--noise-std / --dropout apply to noisy-scripted, not to {spec!r}")
    try:
        factory = resolve_policy_spec(spec, kwargs)
    except PolicySpecError as e:
        raise EvaluationError(str(e)) from None
    return ResolvedPolicy(spec, "builtin", factory, kwargs=kwargs)


def env_overrides(policy: Policy, kind: str) -> dict[str, Any]:
    """`EnvConfig` fields the policy needs (see the module docstring)."""
    out: dict[str, Any] = {"render": kind == "checkpoint"}
    got = getattr(policy, "env_overrides", None)
    if callable(got):
        got = got()
    if got is None and kind == "checkpoint":
        cfg = getattr(policy, "config", None)
        got = {}
        if isinstance(getattr(cfg, "image_size", None), int):
            got["image_size"] = cfg.image_size
        state_dim = getattr(cfg, "state_dim", None)
        if state_dim in STATE_SIZES:
            got["state"] = STATE_SIZES[state_dim]
    if got:
        allowed = {"image_size", "state", "render", "fast_render"}
        bad = sorted(set(got) - allowed)
        if bad:
            raise EvaluationError(f"policy {getattr(policy, 'name', '?')!r}: unknown env_overrides {bad}")
        out.update(got)
    return out


__all__ = [
    "CHECKPOINT_LOADERS",
    "ResolvedPolicy",
    "ScriptedPolicy",
    "checkpoint_loader",
    "env_overrides",
    "known_policies",
    "vla_checkpoint_loader",
    "load_checkpoint_policy",
    "load_vla_checkpoint",
    "make_named_policy",
    "resolve_policy",
]
