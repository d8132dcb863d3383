"""`TrainConfig`: what ``collab train`` runs (its flags are generated from these fields by
`collab.dataclass_cli`). Importing it imports neither torch nor the native core."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

from ..dataclass_cli import option

ModelName = Literal["vla-discrete", "vla-continuous", "vla-flow"]
MODELS: tuple[str, ...] = ("vla-discrete", "vla-continuous", "vla-flow")

#: ``--select`` keys -> the `collab._core.FrameLoader` select key and the value's parser.
SELECT_KEYS: dict[str, str] = {
    "actor": "actor",
    "task": "task",
    "source": "source",
    "success": "success",
    "episode": "episodes",
    "operator": "operator",
    "min_expert_share": "min_expert_share",
    "max_expert_share": "max_expert_share",
}

#: Fields that do not change what the run computes: a state written under other values of
#: these is resumed (the others must be equal, see `TrainConfig.fingerprint`).
NOT_FINGERPRINTED = frozenset(
    {
        "steps", "out", "progress_json", "progress", "log_every", "checkpoint_every", "threads", "loader_threads",
        "register", "registry",
    }
)


class TrainError(ValueError):
    """Bad training input (a dataset version that does not exist, a selection that matches
    no frame, an unusable ``--init`` checkpoint, an ``--out`` holding another run's state):
    the message names what is wrong."""


def _bool(key: str, v: str) -> bool:
    s = v.strip().lower()
    if s in ("true", "1", "yes"):
        return True
    if s in ("false", "0", "no"):
        return False
    raise TrainError(f"--select {key}={v!r}: expected true or false")


def parse_select(items: list[str] | None) -> dict[str, Any]:
    """``["actor=expert", "episode=0,3", "episode=5", "success=true"]`` -> the FrameLoader's
    select dict ``{"actor": "expert", "episodes": [0, 3, 5], "success": True}``. ``episode``
    may repeat (the union); any other key once. Raises `TrainError` naming the bad item."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = str(item).partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key or not value.strip():
            raise TrainError(f"--select {item!r}: expected KEY=VALUE (keys: {', '.join(SELECT_KEYS)})")
        if key not in SELECT_KEYS:
            raise TrainError(f"--select {item!r}: unknown key {key!r} (keys: {', '.join(SELECT_KEYS)})")
        target = SELECT_KEYS[key]
        value = value.strip()
        if target == "episodes":
            try:
                eps = [int(x) for x in value.split(",") if x.strip()]
            except ValueError:
                raise TrainError(f"--select {item!r}: episode takes episode_index numbers (episode=0,3)") from None
            out.setdefault("episodes", [])
            out["episodes"] = sorted(set(out["episodes"]) | set(eps))
            continue
        if target in out:
            raise TrainError(f"--select {key}= is given twice ({out[target]!r} and {value!r})")
        if target == "actor":
            if value not in ("expert", "policy", "0", "1"):
                raise TrainError(f"--select {item!r}: actor is expert or policy")
            out[target] = {"0": "policy", "1": "expert"}.get(value, value)
        elif target == "success":
            out[target] = _bool(key, value)
        elif target in ("min_expert_share", "max_expert_share"):
            try:
                out[target] = float(value)
            except ValueError:
                raise TrainError(f"--select {item!r}: expected a number in [0, 1]") from None
        else:
            out[target] = value
    return out


def parse_model_args(items: list[str] | None) -> dict[str, Any]:
    """``["encoder_widths=[8,16]", "d_model=32", "head_loss=mse"]`` -> `make_config`
    overrides (values are JSON, else plain strings)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = str(item).partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise TrainError(f"--model-arg {item!r}: expected KEY=VALUE (a make_config override, e.g. d_model=128)")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


@dataclass
class TrainConfig:
    """One training run: a VLA policy on the frames of one dataset version.

    What the run computes is fixed by `fingerprint` (every field but those in
    `NOT_FINGERPRINTED`) and the dataset version: the same config and seed give the same
    weights, whether or not the run was killed and resumed in between."""

    dataset: str | None = option(
        None, "the dataset: DIR, DIR@N, DIR@HEAD~k (HEAD is resolved and recorded)", metavar="DIR@VERSION"
    )
    model: ModelName | None = option(None, "the policy to train (default with --init: the checkpoint's)")
    init: str | None = option(None, "start from this checkpoint folder's weights (fine-tuning)", metavar="CKPT")
    steps: int = option(1000, "optimizer steps in all (a resumed run continues to this many)")
    batch: int = option(64, "samples per step")
    select: list[str] | None = option(
        None,
        "frames to train on, KEY=VALUE (repeatable): actor=expert|policy, task=T, source=S, success=true|false, "
        "episode=N[,M..], operator=O, min_expert_share=X, max_expert_share=X",
        metavar="KEY=VALUE",
    )
    actor_weights: list[str] | None = option(
        None,
        "Sirius-style sampling weight per actor, ACTOR=W (repeatable): expert=2 policy=1 draws each expert "
        "frame twice as often (default: every frame once per epoch)",
        metavar="ACTOR=W",
    )
    out: str | None = option(
        None, "run folder: train_state.pt (resume) and checkpoint/ (the trained policy)", metavar="DIR"
    )
    seed: int = option(0, "seed of the initial weights, the sampling order, the augmentations and the flow noise")
    lr: float = option(3e-4, "AdamW peak learning rate")
    lr_schedule: Literal["constant", "cosine"] = option(
        "constant", "learning rate over the run: constant, or cosine decay to lr/10 at --steps (after the warm-up)"
    )
    warmup_steps: int = option(0, "steps of linear warm-up from 0 to --lr")
    weight_decay: float = option(1e-4, "AdamW weight decay")
    log_every: int = option(10, "steps per log interval (loss curve point, --progress-json line)")
    checkpoint_every: int = option(100, "steps between training-state saves (train_state.pt, for resume)")
    progress_json: bool = option(False, "one JSON line per log interval on stdout (for the service)")
    progress: bool = option(True, "show a progress bar (stderr)")
    threads: int = option(1, "torch threads (1 was measured fastest for these small models)")
    loader_threads: int = option(0, "image decode threads of the data loader (0 = all cores)")
    augment: bool = option(
        True,
        "the paper's augmentations (random resized crop of 0.9 of the area, brightness, contrast, saturation, hue)",
    )
    history: int | None = option(None, "frames per observation (default: the model's, 1; not with --init)")
    chunk: int | None = option(None, "actions predicted per step (default: discrete 1, others 8; not with --init)")
    image_size: int | None = option(None, "model input size (default: the dataset camera's; not with --init)")
    camera: str | None = option(None, "camera short name (default: main, or the dataset's only camera)")
    state: bool = option(True, "feed observation.state to the model (--no-state: images + instruction only)")
    model_arg: list[str] | None = option(
        None,
        "make_config overrides KEY=VALUE, JSON values (d_model=128 encoder_widths=[16,32] head_loss=mse)",
        metavar="KEY=VALUE",
    )

    register: str | None = option(
        None, "after the run, register the checkpoint as the next version of this model", metavar="NAME"
    )
    registry: str | None = option(
        None, "the model registry of --register (default: $COLLAB_REGISTRY, else ./registry)", metavar="DIR"
    )

    def __post_init__(self) -> None:
        if not self.dataset or not str(self.dataset).strip():
            raise TrainError("--dataset is required (DIR, DIR@N or DIR@HEAD~k)")
        if not self.out or not str(self.out).strip():
            raise TrainError("--out is required (the run folder)")
        if self.model is None and self.init is None:
            raise TrainError(f"--model is required without --init ({' | '.join(MODELS)})")
        if self.model is not None and self.model not in MODELS:
            raise TrainError(f"--model {self.model!r}: expected one of {', '.join(MODELS)}")
        for name in ("steps", "batch", "log_every", "checkpoint_every", "threads"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {v!r}")
        if self.loader_threads < 0:
            raise TrainError(f"--loader-threads must be >= 0, got {self.loader_threads!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise TrainError(f"--lr-schedule {self.lr_schedule!r}: expected constant or cosine")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise TrainError(f"--warmup-steps must be >= 0, got {self.warmup_steps!r}")
        if not (self.lr > 0) or self.weight_decay < 0:
            raise TrainError(f"--lr must be > 0 and --weight-decay >= 0 (got {self.lr}, {self.weight_decay})")
        for name in ("history", "chunk", "image_size"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {v!r}")
        if self.init is not None:
            fixed = [n for n in ("history", "chunk", "image_size", "model_arg") if getattr(self, n) is not None]
            if fixed:
                flags = ", ".join("--" + n.replace("_", "-") for n in fixed)
                raise TrainError(
                    f"{flags}: --init fixes the architecture (the checkpoint's config.json); leave them out"
                )
        if self.register is not None and not str(self.register).strip():
            raise TrainError("--register is empty (a model name)")
        if self.registry is not None and self.register is None:
            raise TrainError("--registry is the registry of --register NAME; give --register too")
        self.actor_weight_map  # noqa: B018 - validates --actor-weights
        self.selection  # noqa: B018 - validates --select
        self.model_overrides  # noqa: B018

    @property
    def selection(self) -> dict[str, Any]:
        """The FrameLoader select dict of ``--select``."""
        return parse_select(self.select)

    @property
    def actor_weight_map(self) -> dict[str, float] | None:
        """``--actor-weights`` as ``{"expert": 2.0, "policy": 1.0}`` (None: uniform epochs)."""
        if not self.actor_weights:
            return None
        out: dict[str, float] = {}
        for item in self.actor_weights:
            actor, sep, value = str(item).partition("=")
            actor = actor.strip()
            if not sep or actor not in ("expert", "policy"):
                raise TrainError(f"--actor-weights {item!r}: expected expert=W or policy=W")
            try:
                w = float(value)
            except ValueError:
                raise TrainError(f"--actor-weights {item!r}: {value!r} is not a number") from None
            if not (w >= 0 and math.isfinite(w)):
                raise TrainError(f"--actor-weights {item!r}: a weight must be finite and >= 0")
            if actor in out:
                raise TrainError(f"--actor-weights: {actor} is given twice")
            out[actor] = w
        if all(w == 0 for w in out.values()) and len(out) == 2:
            raise TrainError("--actor-weights: every weight is 0")
        return out

    @property
    def model_overrides(self) -> dict[str, Any]:
        return parse_model_args(self.model_arg)

    def lr_at(self, step: int) -> float:
        """The learning rate of optimizer step ``step`` (0-based): a pure function of the step
        and ``--steps``, so a resumed run follows the same schedule. (Resuming to a larger
        ``--steps`` stretches a cosine schedule from that point on.)"""
        if self.warmup_steps and step < self.warmup_steps:
            return self.lr * (step + 1) / self.warmup_steps
        if self.lr_schedule == "constant":
            return self.lr
        span = max(1, self.steps - self.warmup_steps)
        progress = min(1.0, (step - self.warmup_steps) / span)
        return self.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * progress)))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def fingerprint(self) -> dict[str, Any]:
        """The fields that decide what the run computes (a resumed state must match them)."""
        d = {k: v for k, v in self.to_dict().items() if k not in NOT_FINGERPRINTED}
        d["select"] = self.selection
        d["model_arg"] = self.model_overrides
        d["actor_weights"] = self.actor_weight_map
        return d


__all__ = [
    "MODELS",
    "NOT_FINGERPRINTED",
    "SELECT_KEYS",
    "TrainConfig",
    "TrainError",
    "parse_model_args",
    "parse_select",
]
