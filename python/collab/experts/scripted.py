"""MetaWorld's scripted policies (``metaworld.policies.ENV_POLICY_MAP``) as an expert."""

from __future__ import annotations

import time
import warnings

import numpy as np

from ..types import Observation
from .base import Expert, ExpertAnswer

# The scripted policies warn "Constant(s) may be too high" on most steps; the action is
# clipped to [-1, 1] anyway (by us and by the env).
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high", category=UserWarning)


def scripted_action(task: str, sim_state: np.ndarray, _cache: dict = {}) -> np.ndarray:  # noqa: B006
    """The scripted policy's action for ``task`` at the full 39-d observation, in [-1, 1]."""
    p = _cache.get(task)
    if p is None:
        from metaworld.policies import ENV_POLICY_MAP

        try:
            p = _cache[task] = ENV_POLICY_MAP[task]()
        except KeyError:
            raise KeyError(f"no scripted policy for task {task!r}") from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        a = p.get_action(np.asarray(sim_state, dtype=np.float64))
    return np.clip(np.asarray(a, dtype=np.float32), -1.0, 1.0)


class ScriptedExpert(Expert):
    """MetaWorld's scripted policy for the observation's task (all 50 tasks).

    ``latency_s`` is the decision latency it reports (0 by default); with ``sleep=True`` it
    also waits that long before answering, to stand in for a slow (human / BCI) expert.
    """

    kind = "scripted"

    def __init__(self, *, latency_s: float = 0.0, sleep: bool = False, operator_id: str = "") -> None:
        if latency_s < 0:
            raise ValueError("latency_s must be >= 0")
        self.latency_s = float(latency_s)
        self.sleep = sleep
        self.operator_id = operator_id

    def act(self, observation: Observation) -> ExpertAnswer:
        if observation.sim_state is None:
            raise ValueError("ScriptedExpert needs observation.sim_state (the full MetaWorld observation)")
        a = scripted_action(observation.task, observation.sim_state)
        if self.sleep and self.latency_s > 0:
            time.sleep(self.latency_s)
        return ExpertAnswer(action=a, latency_s=self.latency_s)


__all__ = ["ScriptedExpert", "scripted_action"]
