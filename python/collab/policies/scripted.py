"""Weak but honest baseline policies built on the scripted experts (no learning)."""

from __future__ import annotations

import numpy as np

from ..experts.scripted import scripted_action
from ..types import Observation
from .base import Policy


class NoisyScriptedPolicy(Policy):
    """MetaWorld's scripted policy plus seeded Gaussian action noise and dropout.

    Each step: ``a = scripted(obs) + N(0, noise_std^2)``; with probability ``dropout`` the
    action is replaced by zeros (the arm stalls, gripper neutral); then clipped to [-1, 1].
    The noise comes from ``numpy.random.default_rng(seed)`` reset per episode, so an
    episode's actions depend on its seed alone. It uses the privileged ``sim_state``, so it
    stands in for a policy of known, tunable quality, not for a learned one.
    """

    def __init__(self, *, noise_std: float = 1.0, dropout: float = 0.0, seed: int | None = None) -> None:
        if noise_std < 0 or not 0 <= dropout <= 1:
            raise ValueError("noise_std must be >= 0 and dropout in [0, 1]")
        self.noise_std = float(noise_std)
        self.dropout = float(dropout)
        self._rng = np.random.default_rng(seed)
        self.name = f"noisy-scripted@std{self.noise_std:g}-drop{self.dropout:g}"

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation: Observation) -> np.ndarray:
        a = scripted_action(observation.task, observation.sim_state).astype(np.float64)
        noise = self._rng.normal(0.0, self.noise_std, size=a.shape) if self.noise_std > 0 else 0.0
        drop = self._rng.random() < self.dropout if self.dropout > 0 else False
        a = np.zeros_like(a) if drop else a + noise
        return np.clip(a, -1.0, 1.0).astype(np.float32)


class RandomPolicy(Policy):
    """Uniform random actions in [-1, 1] (seeded per episode)."""

    name = "random@1"

    def __init__(self, *, action_dim: int = 4, seed: int | None = None) -> None:
        self.action_dim = action_dim
        self._rng = np.random.default_rng(seed)

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation: Observation) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=self.action_dim).astype(np.float32)


__all__ = ["NoisyScriptedPolicy", "RandomPolicy"]
