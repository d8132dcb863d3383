"""The one `Expert` interface: scripts, keyboard / web teleoperators, BCI users."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from ..types import Observation


@dataclass
class ExpertAnswer:
    """An expert's action and its decision latency (seconds from the request to the
    decision; slow experts such as an SSVEP BCI answer seconds late)."""

    action: np.ndarray
    latency_s: float = 0.0


class Expert(abc.ABC):
    """``act(observation) -> ExpertAnswer``. May block until the expert has decided; the
    runner measures the wall time it waited and records ``latency_s`` as the step's
    ``expert_latency_s``.

    ``kind`` is recorded as the expert kind ("scripted", "keyboard", "web", "bci") and
    ``operator_id`` as the operator.
    """

    kind: str = "expert"
    operator_id: str = ""

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        """Start of an episode."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> ExpertAnswer: ...

    def close(self) -> None:
        """Free resources."""


__all__ = ["Expert", "ExpertAnswer"]
