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

#: XOR-ed into the episode seed for the uncertainty's generator (a stream apart from act()'s).
_UNCERTAINTY_SEED = 0x2545F4914F6CDD1D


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

    Uncertainty (`uncertainty`, for `collab.schedules.AdaptiveHandoff`): every head has one,
    `VLAModel.uncertainty` on the observation as `act` would see it (the history with this
    frame appended), over the actions a plan made now would execute (``action_steps`` of
    the chunk; 1 with a temporal ensemble). discrete: mean normalised entropy of the bins;
    flow: the spread of ``uncertainty_samples`` (K, default 8) chunks from different noise,
    one batched integration; continuous: the spread over K test-time augmented views. It
    leaves what `act` returns untouched: it does not add the frame to the history, and
    its noise comes from a second generator, seeded by `reset` from the same episode seed
    (``act``'s generator stream does not shift). The trunk's features it computes are kept
    for an `act` on the same observation object right after, so a policy step costs one
    encoder pass either way.
    """

    def __init__(
        self,
        model: VLAModel,
        *,
        name: str | None = None,
        threads: int | None = None,
        uncertainty_samples: int = 8,
    ) -> None:
        set_threads(threads)
        self.model = model.eval()
        self.config: VLAConfig = model.config
        self.name = name or f"{self.config.policy_name}@untrained"
        self._frames: deque[np.ndarray] = deque(maxlen=self.config.history)
        self._instruction = ""
        self._text: tuple[str, torch.Tensor] | None = None
        if int(uncertainty_samples) != uncertainty_samples or uncertainty_samples < 2:
            raise ValueError(f"uncertainty_samples must be an integer >= 2, got {uncertainty_samples!r}")
        self.uncertainty_samples = int(uncertainty_samples)
        self._plans: deque[tuple[int, np.ndarray]] = deque(maxlen=self.config.head.chunk)
        #: (observation, frame, features) of the last `uncertainty` call, for the `act` after it.
        self._features: tuple[Observation, np.ndarray, torch.Tensor] | None = None
        self._seed_generators(self.config.seed)

    def _seed_generators(self, seed: int) -> None:
        seed = int(seed) & (2**63 - 1)
        self._gen = torch.Generator().manual_seed(seed)
        # the uncertainty's own stream: act()'s noise is the same with or without it
        self._ugen = torch.Generator().manual_seed(seed ^ _UNCERTAINTY_SEED)

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        self._frames.clear()
        self._plans.clear()
        self._features = None
        self._instruction = instruction
        self._seed_generators(self.config.seed if seed is None else seed)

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

    def _inputs(self, observation: Observation):
        """``(frames, images, state, text, frame)`` for ``observation``: the history as `act`
        would make it (this frame appended; the history itself is not changed), the model's
        inputs, and the camera frame."""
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
        frames = [img] * c.history if not self._frames else [*self._frames, img][-c.history :]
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
        images = torch.from_numpy(np.stack(frames))[None]
        return frames, images, state, self._embedding(instruction), img

    def predict_chunk(self, observation: Observation) -> np.ndarray:
        """The model's whole chunk ``(chunk, A)`` for this observation (updates the history)."""
        frames, images, state, text, img = self._inputs(observation)
        self._frames.clear()
        self._frames.extend(frames)
        cached, self._features = self._features, None
        if cached is not None and cached[0] is observation and cached[1] is img:
            h = cached[2]  # computed by uncertainty() on this very observation
        else:
            h = self.model.encode(images, state, text)
        out = self.model.decode(h, generator=self._gen)
        return out[0].numpy().astype(np.float32)

    @property
    def supports_uncertainty(self) -> bool:
        return True

    def uncertainty(self, observation: Observation) -> float:
        """How unsure the policy is at ``observation`` (see the class docstring): discrete,
        normalised entropy in [0, 1]; flow and continuous, a spread in action units."""
        c = self.config
        frames, images, state, text, img = self._inputs(observation)
        rows = 1 if c.temporal_ensemble is not None else c.action_steps
        h = None
        if c.head.kind != "continuous":
            h = self.model.encode(images, state, text)
            self._features = (observation, img, h)
        u = self.model.uncertainty(
            images, state, text, features=h, samples=self.uncertainty_samples, rows=rows, generator=self._ugen
        )
        return float(u[0])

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
        self._features = None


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
