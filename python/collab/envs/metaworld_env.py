"""One MetaWorld v3 task as a collab environment: state + the paper's camera + instruction."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..types import Observation
from .instructions import instruction_for
from .render import PAPER_CAMERA, CameraPose, SceneRenderer
from .spec import (
    ACTION_DIM,
    ACTION_NAMES,
    FPS,
    FULL_STATE_NAMES,
    MAX_PATH_LENGTH,
    PROPRIO_STATE_NAMES,
    STATE_MODES,
    state_names,
)


@dataclass
class StepResult:
    observation: Observation
    reward: float
    success: bool
    truncated: bool  # the 500-step limit was reached
    info: dict[str, Any] = field(default_factory=dict)


def _size(image_size: int | tuple[int, int]) -> tuple[int, int]:
    if isinstance(image_size, int):
        return image_size, image_size
    w, h = image_size
    return int(w), int(h)


class MetaWorldEnv:
    """A MetaWorld v3 task (any of its variants) with headless rendering.

    ``image_size``  int or (width, height); ``cameras`` name -> `CameraPose` (default: the
    paper's camera as "main"); ``render=False`` gives observations without images;
    ``state`` is "full" (39-d) or "proprio" (4-d: hand xyz + gripper).

    >>> env = MetaWorldEnv("pick-place-v3")                 # doctest: +SKIP
    >>> obs = env.reset(suite.variant("pick-place-v3", 0))
    >>> res = env.step(np.zeros(4)); env.close()
    """

    def __init__(
        self,
        task: str,
        *,
        image_size: int | tuple[int, int] = 64,
        cameras: Mapping[str, CameraPose] | None = None,
        state: str = "full",
        render: bool = True,
        fast_render: bool = True,
        instruction: str | None = None,
    ) -> None:
        import metaworld.env_dict as d

        if task not in d.ALL_V3_ENVIRONMENTS:
            raise ValueError(f"unknown MetaWorld v3 task {task!r}")
        if state not in STATE_MODES:
            raise ValueError(f"state must be one of {sorted(STATE_MODES)}, got {state!r}")
        self.task = task
        self.instruction = instruction if instruction is not None else instruction_for(task)
        self.state_mode = state
        self.state_dim = STATE_MODES[state]
        self.action_dim = ACTION_DIM
        self.fps = FPS
        self.max_steps = MAX_PATH_LENGTH
        self.width, self.height = _size(image_size)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._env = d.ALL_V3_ENVIRONMENTS[task]()
        self._renderer: SceneRenderer | None = None
        self.camera_poses = dict(cameras or {"main": PAPER_CAMERA}) if render else {}
        if render:
            self._renderer = SceneRenderer(
                self._env.model, self.width, self.height, self.camera_poses, fast=fast_render
            )
        self._steps = 0
        self._variant = None
        self._last_obs: np.ndarray | None = None

    # ---------------------------------------------------------------- properties
    @property
    def raw(self):
        """The underlying `SawyerXYZEnv`."""
        return self._env

    @property
    def camera_names(self) -> list[str]:
        return list(self.camera_poses)

    @property
    def state_names(self) -> list[str]:
        return state_names(self.state_mode)

    @property
    def steps(self) -> int:
        return self._steps

    # ---------------------------------------------------------------- api
    def render(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            return {}
        return self._renderer.render_all(self._env.data)

    def _observation(self, sim_state: np.ndarray) -> Observation:
        state = sim_state if self.state_mode == "full" else sim_state[:4]
        return Observation(
            state=np.array(state, dtype=np.float64),
            images=self.render(),
            instruction=self.instruction,
            task=self.task,
            step=self._steps,
            sim_state=np.array(sim_state, dtype=np.float64),
        )

    def reset(self, variant) -> Observation:
        """Start an episode on ``variant`` (a `metaworld.Task` of this task)."""
        if variant.env_name != self.task:
            raise ValueError(f"variant is for {variant.env_name}, this env is {self.task}")
        self._env.set_task(variant)
        obs, _ = self._env.reset()
        self._place_target_sites()
        self._variant = variant
        self._steps = 0
        self._last_obs = obs
        return self._observation(obs)

    def _place_target_sites(self) -> None:
        """MetaWorld writes its target sites' positions (``data.site_xpos``) after each step,
        not at reset, so the first frame of an episode showed where the previous episode's
        sites were: the same variant rendered differently on a reused env than on a fresh
        one, and an image policy's episode depended on which episode its worker ran before.
        Recomputing the kinematics and placing the sites as `step` does makes the first
        frame a function of the variant alone."""
        import mujoco

        env = self._env.unwrapped
        mujoco.mj_forward(env.model, env.data)
        for site in getattr(env, "_target_site_config", ()):
            env._set_pos_site(*site)

    def step(self, action) -> StepResult:
        if self._variant is None:
            raise RuntimeError("reset() first")
        if self._steps >= self.max_steps:
            raise RuntimeError(f"episode already has {self.max_steps} steps (MetaWorld max_path_length); reset()")
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(-1), -1.0, 1.0)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have {ACTION_DIM} values, got {a.shape}")
        obs, reward, _terminated, truncated, info = self._env.step(a)
        self._steps += 1
        self._last_obs = obs
        return StepResult(
            observation=self._observation(obs),
            reward=float(reward),
            success=bool(info.get("success", 0.0) >= 1.0),
            truncated=bool(truncated) or self._steps >= self.max_steps,
            info=info,
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        try:
            self._env.close()
        except Exception:  # pragma: no cover
            pass

    def __enter__(self) -> MetaWorldEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = [
    "ACTION_DIM",
    "ACTION_NAMES",
    "FPS",
    "FULL_STATE_NAMES",
    "MAX_PATH_LENGTH",
    "MetaWorldEnv",
    "PROPRIO_STATE_NAMES",
    "STATE_MODES",
    "StepResult",
    "state_names",
]
