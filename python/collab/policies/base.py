"""The one `Policy` interface every policy implements (scripted, learned VLA, LeRobot adapter)."""

from __future__ import annotations

import abc

import numpy as np

from ..types import Observation


class Policy(abc.ABC):
    """``act(observation) -> action`` of shape (action_dim,), or an action chunk of shape
    (k, action_dim) that the runner plays out over the next k policy steps (an expert step in
    between drops the rest of the chunk: the policy re-plans from what the expert did).

    ``name`` is what recordings store as the policy (``model@version``).
    """

    name: str = "policy@0"

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        """Start of an episode. ``seed`` is the episode's seed (deterministic per episode)."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> np.ndarray: ...

    def close(self) -> None:
        """Free resources (models, sessions)."""


__all__ = ["Policy"]
