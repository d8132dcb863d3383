"""The person's keys and the MetaWorld action each one makes (docs/teleop.md, "Keys").

An action is ``[dx, dy, dz, gripper]`` in [-1, 1]. A move key moves ``step`` along one axis
and holds the gripper command in force; space toggles the gripper (open -1, closed +1) and
does not move. One key press is one expert step. ``t`` toggles take-over: it is a request to
the session, not a step.
"""

from __future__ import annotations

import numpy as np

#: key -> (axis, sign): W/S ±x, A/D ±y, Q/E ±z.
MOVES: dict[str, tuple[int, float]] = {
    "w": (0, +1.0),
    "s": (0, -1.0),
    "a": (1, +1.0),
    "d": (1, -1.0),
    "q": (2, +1.0),
    "e": (2, -1.0),
}
GRIPPER = "space"
#: Every key that makes an expert step.
STEP_KEYS: tuple[str, ...] = (*MOVES, GRIPPER)
TAKE_OVER = "t"
OPEN, CLOSED = -1.0, 1.0


def gripper_of(action) -> float:
    """The gripper command an action holds: closed when its last component is positive."""
    return CLOSED if float(np.asarray(action).reshape(-1)[-1]) > 0 else OPEN


def action_for_key(key: str, gripper: float, step: float = 1.0) -> np.ndarray:
    """The action of ``key`` with the gripper command ``gripper`` in force (`OPEN`/`CLOSED`)."""
    a = np.zeros(4, dtype=np.float32)
    if key == GRIPPER:
        a[3] = OPEN if gripper == CLOSED else CLOSED
        return a
    try:
        axis, sign = MOVES[key]
    except KeyError:
        raise ValueError(f"unknown key {key!r} (keys: {', '.join(STEP_KEYS)})") from None
    a[axis] = sign * step
    a[3] = gripper
    return a


__all__ = ["CLOSED", "GRIPPER", "MOVES", "OPEN", "STEP_KEYS", "TAKE_OVER", "action_for_key", "gripper_of"]
