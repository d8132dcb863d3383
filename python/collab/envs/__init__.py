"""MetaWorld MT10 / MT50 environments with the paper's camera, seed sets and instructions.

Importing this package is light: seed sets, instructions, camera poses and the task layout
(`spec`) need neither MuJoCo nor metaworld. The simulator parts (`MetaWorldEnv`,
`SceneRenderer`, `StepResult`) are imported on first use, and need ``collab[sim]``.
Importing this package sets ``MUJOCO_GL=egl`` when it is unset (headless rendering).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from .camera import PAPER_CAMERA, CameraPose
from .instructions import INSTRUCTIONS, instruction_for
from .spec import ACTION_DIM, FPS, MAX_PATH_LENGTH, STATE_MODES, state_names
from .suites import (
    SEED_SETS,
    SUITES,
    EpisodeSpec,
    SeedSet,
    Suite,
    episode_seed,
    episodes,
    get_seed_set,
    load_suite,
    suite_for,
    suite_task_names,
)

# name -> submodule: these import MuJoCo, so they load when first asked for.
_SIM = {"MetaWorldEnv": "metaworld_env", "StepResult": "metaworld_env", "SceneRenderer": "render"}


def __getattr__(name: str):
    if name in _SIM:
        import importlib

        value = getattr(importlib.import_module(f".{_SIM[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ACTION_DIM",
    "FPS",
    "INSTRUCTIONS",
    "MAX_PATH_LENGTH",
    "PAPER_CAMERA",
    "SEED_SETS",
    "STATE_MODES",
    "SUITES",
    "CameraPose",
    "EpisodeSpec",
    "MetaWorldEnv",
    "SceneRenderer",
    "SeedSet",
    "StepResult",
    "Suite",
    "episode_seed",
    "episodes",
    "get_seed_set",
    "instruction_for",
    "load_suite",
    "state_names",
    "suite_for",
    "suite_task_names",
]
