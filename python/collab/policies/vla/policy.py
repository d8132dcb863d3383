"""`VLAPolicy`: a `VLAModel` behind the runner's `Policy` interface, and the factories the
policy registry builds (``vla-discrete``, ``vla-continuous``, ``vla-flow``: untrained, for a
trainer to start from; ``ckpt``: a saved checkpoint, `collab.policies.vla.checkpoint`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from ...types import Observation
from ..base import Policy
from .config import VLAConfig, make_config
from .model import ACTION_KEY, STATE_KEY, VLAModel
from .train import set_threads


class VLAPolicy(Policy):
    """``act(observation) -> action`` from the current camera frame (``config.camera``), the
    last ``config.history`` frames this policy saw, the proprio state and the instruction
    (``observation.instruction``, else the one given to `reset`).

    Execution: the model predicts a chunk of ``chunk`` actions; ``action_steps`` of them are
    returned (a 1-d action when 1: re-plan every step; a ``(k, A)`` chunk otherwise, which the
    runner plays out, dropping the rest after an expert step). With ``temporal_ensemble = m``
    it re-plans every step and returns the exp(-m*i)-weighted mean (i = 0 the oldest) of all
    predictions made for this control step (by ``observation.step``), as ACT does.
    History frames are the ones passed to `act`: with history > 1 use ``action_steps=1`` (a
    played-out chunk or an expert step leaves gaps). The flow head's noise comes from a
    generator seeded by `reset` (``seed``, else ``config.seed``): deterministic per episode.
    """

    def __init__(self, model: VLAModel, *, name: str | None = None, threads: int | None = None) -> None:
        set_threads(threads)
        self.model = model.eval()
        self.config: VLAConfig = model.config
        self.name = name or f"{self.config.policy_name}@untrained"
        self._frames: deque[np.ndarray] = deque(maxlen=self.config.history)
        self._instruction = ""
        self._text: tuple[str, torch.Tensor] | None = None
        self._gen = torch.Generator().manual_seed(self.config.seed)
        self._plans: deque[tuple[int, np.ndarray]] = deque(maxlen=self.config.head.chunk)

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        self._frames.clear()
        self._plans.clear()
        self._instruction = instruction
        self._gen = torch.Generator().manual_seed(int(self.config.seed if seed is None else seed) & (2**63 - 1))

    def env_overrides(self) -> dict[str, Any]:
        """The `collab.runner.EnvConfig` fields this policy needs: camera frames at its image
        size, and the state it was trained on (4 = ``proprio``, 39 = ``full``)."""
        out: dict[str, Any] = {"render": True, "image_size": self.config.image_size}
        state = {4: "proprio", 39: "full"}.get(self.config.state_dim)
        if state is not None:
            out["state"] = state
        return out

    def _embedding(self, instruction: str) -> torch.Tensor:
        if self._text is None or self._text[0] != instruction:
            self._text = (instruction, self.model.embed_strings([instruction]))
        return self._text[1]

    def predict_chunk(self, observation: Observation) -> np.ndarray:
        """The model's whole chunk ``(chunk, A)`` for this observation (updates the history)."""
        c = self.config
        img = observation.images.get(c.camera)
        if img is None:
            raise ValueError(
                f"{self.name} needs camera {c.camera!r}; the observation has {sorted(observation.images)} "
                "(run with images on)"
            )
        img = np.asarray(img)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[-1] != 3:
            raise ValueError(f"camera {c.camera!r}: expected an HxWx3 uint8 frame, got {img.dtype} {img.shape}")
        if not self._frames:
            self._frames.extend([img] * c.history)
        else:
            self._frames.append(img)
        state = None
        if c.state_dim:
            s = np.asarray(observation.state, dtype=np.float32).reshape(-1)
            if s.shape != (c.state_dim,):
                raise ValueError(
                    f"{self.name} was trained on a {c.state_dim}-d state, the observation has {s.size} "
                    f"(--state {'proprio' if c.state_dim == 4 else 'full'})"
                )
            state = torch.from_numpy(s)[None]
        instruction = observation.instruction or self._instruction
        images = torch.from_numpy(np.stack(list(self._frames)))[None]
        out = self.model.predict(images, state, self._embedding(instruction), generator=self._gen)
        return out[0].numpy().astype(np.float32)

    def act(self, observation: Observation) -> np.ndarray:
        c = self.config
        chunk = self.predict_chunk(observation)
        if c.temporal_ensemble is not None:
            step = int(observation.step)
            self._plans.append((step, chunk))
            preds = [p[step - s0] for s0, p in self._plans if 0 <= step - s0 < len(p)]
            w = np.exp(-c.temporal_ensemble * np.arange(len(preds)))
            return (np.tensordot(w / w.sum(), np.stack(preds), axes=1)).astype(np.float32)
        if c.action_steps == 1:
            return chunk[0]
        return chunk[: c.action_steps]

    def close(self) -> None:
        self._frames.clear()


def _default_stats(config: VLAConfig) -> dict[str, dict[str, list[float]]]:
    """Identity normalisation (actions in [-1, 1]) for an untrained policy without stats."""
    out = {
        ACTION_KEY: {
            "mean": [0.0] * config.action_dim,
            "std": [1.0] * config.action_dim,
            "min": [-1.0] * config.action_dim,
            "max": [1.0] * config.action_dim,
        }
    }
    if config.state_dim:
        d = config.state_dim
        out[STATE_KEY] = {"mean": [0.0] * d, "std": [1.0] * d, "min": [-1.0] * d, "max": [1.0] * d}
    return out


def build_model(config: VLAConfig, stats: Mapping[str, Any] | None = None, *, seed: int | None = None) -> VLAModel:
    """A freshly initialised `VLAModel` (``torch.manual_seed(seed or config.seed)`` first)."""
    set_threads()
    torch.manual_seed(config.seed if seed is None else seed)
    return VLAModel(config, stats if stats is not None else _default_stats(config))


def make_vla_policy(head: str, *, stats: Mapping[str, Any] | None = None, config: VLAConfig | None = None, **overrides):
    """An untrained `VLAPolicy`: ``config`` or `make_config(head, **overrides)`."""
    cfg = config if config is not None else make_config(head, **overrides)
    return VLAPolicy(build_model(cfg, stats))


def vla_discrete(**kwargs: Any) -> VLAPolicy:
    """``vla-discrete``: 256 bins per action dimension (OpenVLA-like)."""
    return make_vla_policy("discrete", **kwargs)


def vla_continuous(**kwargs: Any) -> VLAPolicy:
    """``vla-continuous``: regressed action chunks (Octo-like)."""
    return make_vla_policy("continuous", **kwargs)


def vla_flow(**kwargs: Any) -> VLAPolicy:
    """``vla-flow``: flow matching over action chunks (π0-like)."""
    return make_vla_policy("flow", **kwargs)


__all__ = ["VLAPolicy", "build_model", "make_vla_policy", "vla_continuous", "vla_discrete", "vla_flow"]
