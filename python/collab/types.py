"""Small value types shared by envs, policies, experts and the runner."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Observation:
    """What a policy or an expert sees at one control step.

    state      the robot state the policy is given (MetaWorld's 39-d observation, or the
               4-d proprio part: hand xyz + gripper opening), float64.
    images     camera name -> HxWx3 uint8 RGB frame (may be empty when rendering is off).
    instruction  the task's natural-language instruction.
    task       the MetaWorld task name ("pick-place-v3").
    step       control step index within the episode.
    sim_state  the full 39-d MetaWorld observation, always present: privileged (it holds
               object and goal positions); scripted experts use it, learned policies should not.
    """

    state: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    instruction: str = ""
    task: str = ""
    step: int = 0
    sim_state: np.ndarray | None = None


__all__ = ["Observation"]
