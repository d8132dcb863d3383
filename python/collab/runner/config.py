"""Run configurations (plain dataclasses, LeRobot style). Importing them never imports MuJoCo
or metaworld."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

from ..dataclass_cli import option
from ..envs.spec import MAX_PATH_LENGTH

SuiteName = Literal["MT10", "MT50"]


@dataclass
class EnvConfig:
    suite: SuiteName = option("MT10", "MetaWorld benchmark")
    image_size: int = option(64, "square frames from the paper's camera (\"main\"), in pixels")
    state: Literal["full", "proprio"] = option("full", "the state a policy sees: full (39-d) or proprio (4-d)")
    render: bool = option(True, "render and record camera frames (off: state-only runs)", flag="images")
    fast_render: bool = option(True, "fast rendering (no multisampling, shadows, reflections)")


@dataclass
class RecordConfig:
    out: str | None = option(None, "directory for the MCAP recordings (default: do not record)")
    session: str | None = option(None, "recording file stem (default: suite-seedset-schedule-time-uid)")
    image_format: Literal["png", "jpeg"] = option("png", "camera frame encoding")
    png_compression: int = option(1, "PNG level (1: the native fast encoder)")
    chunk_size: int = option(4 << 20, "MCAP chunk size in bytes (a chunk also closes at each episode end)")
    source: str = option("sim/metaworld", "recorded episode source")
    robot_type: str = option("sawyer", "recorded robot type")
    fsync: bool = option(False, "fsync at each episode end (survives power loss, not only kills)")
    round: int | None = option(
        None, "the collaboration round, recorded on every episode (extra_json \"round\"; default: none)", metavar="R"
    )


@dataclass
class RunConfig:
    """One collaboration run: which episodes, who acts when, how many workers, where to record.

    ``policy`` is a policy spec: a registered name (`collab.policies.POLICIES`) with
    ``policy_kwargs``, or ``ckpt:DIR`` (a trained checkpoint), resolved by
    `collab.policies.resolve_policy_spec`; ``expert`` a registered name
    (`collab.experts.EXPERTS`) with ``expert_kwargs``. Either may instead be a picklable
    zero-argument factory (a top-level function / ``functools.partial``) for custom ones. ``policy=None`` is fine for
    expert-only schedules, ``expert=None`` for policy-only.

    The ``collab collect`` / ``collab run`` flags are generated from these fields
    (`collab.dataclass_cli`): a field's default and help are written here once.
    """

    env: EnvConfig = option(default_factory=EnvConfig)
    record: RecordConfig = option(default_factory=RecordConfig)
    seed_set: str = option("eval-v1", "named seed set (collab seeds lists them)")
    tasks: list[str] | None = option(None, "restrict to these tasks (default: every task of the suite)", metavar="TASK")
    episodes_per_task: int | None = option(None, "first K variants per task (default: all 50)", metavar="K")
    salt: int = option(0, "changes policy/expert noise seeds, not the task variants")
    schedule: str = option(
        "fixed-interval:4",
        "fixed-interval:N | policy-only | expert-only | adaptive:SHARE (the expert takes SHARE of the steps, "
        "where the policy is least sure; needs a policy with an uncertainty, e.g. a VLA checkpoint)",
    )
    policy: str | Callable[[], Any] | None = option(
        "noisy-scripted", "ckpt:DIR (a trained checkpoint) | scripted | noisy-scripted | a registered policy name"
    )
    policy_kwargs: dict[str, Any] = option(default_factory=dict, cli=False)
    expert: str | Callable[[], Any] | None = option("scripted", "registered expert name (collab.experts.EXPERTS)")
    expert_kwargs: dict[str, Any] = option(default_factory=dict, cli=False)
    max_steps: int = option(MAX_PATH_LENGTH, "steps per episode at most (MetaWorld max_path_length)")
    stop_on_success: bool = option(True, "end an episode at its first success")
    control_period_s: float = option(
        0.0,
        "a control step takes at least this long in wall time, as on a robot (0: as fast as the simulator "
        "runs); wall-time comparisons with a slow (BCI) expert need it",
        flag="control-period",
        metavar="SECONDS",
    )
    workers: int = option(1, "worker processes (each writes its own session file); 1: in this process")
    start_method: Literal["spawn", "forkserver"] = option("spawn", "how worker processes start")
    max_envs_per_worker: int = option(4, "environments (one per task) kept open per worker, LRU")

    def __post_init__(self) -> None:
        if not 0 < self.max_steps <= MAX_PATH_LENGTH:
            raise ValueError(f"max_steps must be in [1, {MAX_PATH_LENGTH}] (MetaWorld max_path_length)")
        if self.workers < 1:
            raise ValueError("workers must be >= 1")
        if not self.control_period_s >= 0:
            raise ValueError("control_period_s must be >= 0")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("policy", "expert"):
            if callable(getattr(self, k)):
                d[k] = repr(getattr(self, k))
        return d


__all__ = ["EnvConfig", "RecordConfig", "RunConfig"]
