"""Run configurations (plain dataclasses, LeRobot style)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Callable

from ..envs.metaworld_env import MAX_PATH_LENGTH


@dataclass
class EnvConfig:
    suite: str = "MT10"  # "MT10" | "MT50"
    image_size: int = 64  # square frames from the paper's camera ("main")
    state: str = "full"  # "full" (39-d) | "proprio" (4-d)
    render: bool = True  # False: no images (state-only runs, no camera in recordings)
    fast_render: bool = True


@dataclass
class RecordConfig:
    out: str | None = None  # directory; None: do not record
    session: str | None = None  # file stem; default "<suite>-<seed set>-<schedule>-<UTC time>-<uid>"
    image_format: str = "png"  # "png" | "jpeg"
    png_compression: int = 1
    chunk_size: int = 4 << 20
    source: str = "sim/metaworld"
    robot_type: str = "sawyer"
    fsync: bool = False


@dataclass
class RunConfig:
    """One collaboration run: which episodes, who acts when, how many workers, where to record.

    ``policy`` / ``expert`` are registered names (`collab.policies.POLICIES`,
    `collab.experts.EXPERTS`) with ``*_kwargs``, or picklable zero-argument factories
    (top-level functions / ``functools.partial``) for custom ones. ``policy=None`` is fine for
    expert-only schedules, ``expert=None`` for policy-only.
    """

    env: EnvConfig = field(default_factory=EnvConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    seed_set: str = "eval-v1"
    tasks: list[str] | None = None  # default: every task of the suite
    episodes_per_task: int | None = None  # default: the whole seed set (50)
    salt: int = 0  # changes the policy / expert noise seeds, not the task variants
    schedule: str = "fixed-interval:4"  # "fixed-interval:N" | "policy-only" | "expert-only"
    policy: str | Callable[[], Any] | None = "noisy-scripted"
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    expert: str | Callable[[], Any] | None = "scripted"
    expert_kwargs: dict[str, Any] = field(default_factory=dict)
    max_steps: int = MAX_PATH_LENGTH
    stop_on_success: bool = True
    workers: int = 1  # 1: in this process; >1: that many spawned worker processes
    start_method: str = "spawn"  # "spawn" | "forkserver"
    max_envs_per_worker: int = 4  # envs (one per task) kept open per worker, LRU

    def __post_init__(self) -> None:
        if not 0 < self.max_steps <= MAX_PATH_LENGTH:
            raise ValueError(f"max_steps must be in [1, {MAX_PATH_LENGTH}] (MetaWorld max_path_length)")
        if self.workers < 1:
            raise ValueError("workers must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("policy", "expert"):
            if callable(getattr(self, k)):
                d[k] = repr(getattr(self, k))
        return d


__all__ = ["EnvConfig", "RecordConfig", "RunConfig"]
