"""MetaWorld MT10 / MT50 environments with the paper's camera, seed sets and instructions.

Importing this package sets ``MUJOCO_GL=egl`` when it is unset (headless rendering).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from .instructions import INSTRUCTIONS, instruction_for  # noqa: E402
from .metaworld_env import (  # noqa: E402
    ACTION_DIM,
    FPS,
    MAX_PATH_LENGTH,
    STATE_MODES,
    MetaWorldEnv,
    StepResult,
    state_names,
)
from .render import PAPER_CAMERA, CameraPose, SceneRenderer  # noqa: E402
from .suites import (  # noqa: E402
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
