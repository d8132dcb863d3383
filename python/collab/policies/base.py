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

    Optional capability, **uncertainty**: a policy that can say how unsure it is overrides
    ``uncertainty(observation) -> float`` (larger = less sure; any scale, finite; schedules
    that use it rank it within an episode, e.g. `collab.schedules.AdaptiveHandoff`), and
    `supports_uncertainty` is then True. The runner calls it at every step of such a
    schedule *before* the step's `act` (which may not come: the expert may take the step),
    with the same observation; it must not change what `act` returns for the observation
    sequence it is given (it may cache work for the `act` that follows on the same
    observation). The base class has none: `uncertainty` raises `NotImplementedError`.
    `supports_uncertainty` (the function) also answers for duck-typed policies.
    """

    name: str = "policy@0"

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        """Start of an episode. ``seed`` is the episode's seed (deterministic per episode)."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> np.ndarray: ...

    @property
    def supports_uncertainty(self) -> bool:
        """Whether `uncertainty` is implemented (by default: whether a subclass overrides it)."""
        return type(self).uncertainty is not Policy.uncertainty

    def uncertainty(self, observation: Observation) -> float:
        """How unsure the policy is of its action for ``observation`` (optional; see the
        class docstring). Deterministic per episode given `reset`'s seed."""
        raise NotImplementedError(f"policy {self.name} has no uncertainty()")

    def close(self) -> None:
        """Free resources (models, sessions)."""


def supports_uncertainty(policy: object) -> bool:
    """Whether ``policy`` (a `Policy` or any object with ``act``) can be asked for its
    ``uncertainty(observation)``: its ``supports_uncertainty`` when it has one, else whether
    it has a callable ``uncertainty``."""
    if policy is None:
        return False
    flag = getattr(policy, "supports_uncertainty", None)
    if isinstance(flag, bool):
        return flag
    return callable(getattr(policy, "uncertainty", None))


__all__ = ["Policy", "supports_uncertainty"]
