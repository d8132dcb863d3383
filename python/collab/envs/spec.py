"""MetaWorld v3 facts that configs and trainers need without the simulator: episode length,
control rate, action and state layouts. Importing this module never imports MuJoCo or
metaworld (a trainer or a client reads these without `collab[sim]`)."""

from __future__ import annotations

MAX_PATH_LENGTH = 500
#: Bumped when a change to the environment wrapper alters what an episode sees (2: the target
#: sites are placed at reset, so the first frame no longer depends on the previous episode).
#: Evaluations record it; `collab reproduce` reuses only evaluations of the current one.
ENV_REVISION = 2
FPS = 80.0  # MetaWorld: frame_skip 5 x timestep 0.0025 s = 12.5 ms per control step
ACTION_DIM = 4
STATE_MODES = {"full": 39, "proprio": 4}

_OBJ = ["pos_x", "pos_y", "pos_z", "quat_w", "quat_x", "quat_y", "quat_z"]
_FRAME = ["hand_x", "hand_y", "hand_z", "gripper"] + [f"obj{i}_{c}" for i in (1, 2) for c in _OBJ]
FULL_STATE_NAMES = _FRAME + ["prev_" + n for n in _FRAME] + ["goal_x", "goal_y", "goal_z"]
PROPRIO_STATE_NAMES = _FRAME[:4]
ACTION_NAMES = ["dx", "dy", "dz", "gripper"]


def state_names(mode: str) -> list[str]:
    return list(FULL_STATE_NAMES if mode == "full" else PROPRIO_STATE_NAMES)


__all__ = [
    "ACTION_DIM",
    "ACTION_NAMES",
    "FPS",
    "FULL_STATE_NAMES",
    "MAX_PATH_LENGTH",
    "PROPRIO_STATE_NAMES",
    "STATE_MODES",
    "state_names",
]
