"""`EvalConfig`: what ``collab evaluate`` runs (its flags are generated from these fields by
`collab.dataclass_cli`). Importing it never imports MuJoCo, metaworld or torch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..dataclass_cli import option
from ..envs.spec import MAX_PATH_LENGTH
from ..envs.suites import SUITES
from ..runner.config import SuiteName
from ..schedules import FixedInterval, PolicyOnly, Schedule, parse_schedule


class EvaluationError(ValueError):
    """Bad evaluation input (unknown task / suite / policy, a mode that does not parse, a
    checkpoint that cannot be loaded): the message names what is wrong."""


def parse_mode(mode: str) -> Schedule:
    """``"policy"`` -> `PolicyOnly`; ``"collab:N"`` (N >= 1) -> `FixedInterval(N)`: N policy
    steps, then one expert step; ``"adaptive:SHARE"`` (0 < SHARE < 1; options as
    `collab.schedules.parse_schedule` takes them, ``adaptive:0.2,slack=2``) ->
    `AdaptiveHandoff`: the expert takes about SHARE of the steps, where the policy is least
    sure (the policy needs an ``uncertainty``: the VLA checkpoints have one)."""
    s = str(mode).strip()
    if s == "policy":
        return PolicyOnly()
    if s.startswith("collab:"):
        tail = s.split(":", 1)[1]
        if tail.isdigit() and int(tail) >= 1:
            return FixedInterval(int(tail))
    if s.startswith("adaptive:"):
        try:
            return parse_schedule(s)
        except ValueError as e:
            raise EvaluationError(
                f"--mode {mode!r} does not parse: {e}".replace(f"schedule {s!r}: ", "")
            ) from None
    raise EvaluationError(
        f"--mode {mode!r} does not parse: expected 'policy' (the policy alone), 'collab:N' with N >= 1 "
        "policy steps per expert step (e.g. collab:4), or 'adaptive:SHARE' with 0 < SHARE < 1, the expert's "
        "share of the steps, given where the policy is least sure (e.g. adaptive:0.2)"
    )


@dataclass
class EvalConfig:
    """One evaluation: a policy on a seed set's episodes, alone or on a collaboration schedule.

    The result is fixed by these fields alone (not by ``workers``, ``ray``, ``out``,
    ``record``, ``register`` or ``registry``):
    every episode's variant comes from the seed set and its policy / expert noise from the
    episode's identity (`collab.envs.episode_seed`)."""

    policy: str = option(
        "noisy-scripted", "ckpt:DIR (a trained checkpoint) | scripted | noisy-scripted | a registered policy name"
    )
    suite: SuiteName = option("MT10", "MetaWorld benchmark")
    tasks: list[str] | None = option(None, "only these tasks (default: every task of the suite)", metavar="TASK")
    seed_set: str = option("eval-v1", "named seed set (collab seeds lists them)")
    episodes_per_task: int = option(50, "first K variants of the seed set per task", metavar="K")
    mode: str = option(
        "policy",
        "policy (the policy alone) | collab:N (N policy steps, then 1 expert step) | adaptive:SHARE (0 < SHARE "
        "< 1: the expert takes that share of the steps, where the policy's uncertainty is highest; VLA "
        "checkpoints)",
    )
    expert: str = option("scripted", "the expert of collab:N / adaptive:SHARE (collab.experts.EXPERTS)")
    workers: int = option(1, "worker processes (results do not depend on it)")
    ray: str | None = option(
        None,
        "run the episodes as Ray tasks on the cluster at this address (the GCS HOST:PORT `ray start --head` "
        "prints; this machine must be a node of it) instead of local workers; same results",
        metavar="HOST:PORT",
    )
    out: str | None = option(
        None, "write the results JSON here and the bar chart next to it (.png) (default: the table only)"
    )
    record: str | None = option(None, "also record the episodes (collab.v1 MCAP) into this directory")
    max_steps: int = option(MAX_PATH_LENGTH, "steps per episode at most (MetaWorld's 500; fewer for smoke tests)")
    images: bool | None = option(
        None, "render camera frames (default: when the policy needs them: checkpoints yes, scripted ones no)"
    )
    noise_std: float | None = option(None, "noisy-scripted: Gaussian action noise std (default: 1.0)")
    dropout: float | None = option(None, "noisy-scripted: probability of a zero action (default: 0)")
    register: str | None = option(
        None,
        "record the results (--out) in the model registry as an evaluation of this version; the policy must be "
        "its weights",
        metavar="NAME@VERSION",
    )
    registry: str | None = option(
        None, "the model registry of --register (default: $COLLAB_REGISTRY, else ./registry)", metavar="DIR"
    )

    def __post_init__(self) -> None:
        if self.suite not in SUITES:
            raise EvaluationError(f"unknown suite {self.suite!r} (known: {', '.join(SUITES)})")
        if not isinstance(self.episodes_per_task, int) or self.episodes_per_task < 1:
            raise EvaluationError(f"--episodes-per-task must be >= 1, got {self.episodes_per_task!r}")
        if self.workers < 1:
            raise EvaluationError(f"--workers must be >= 1, got {self.workers!r}")
        if not 0 < self.max_steps <= MAX_PATH_LENGTH:
            raise EvaluationError(f"--max-steps must be in [1, {MAX_PATH_LENGTH}], got {self.max_steps!r}")
        if not self.policy or not str(self.policy).strip():
            raise EvaluationError("--policy is empty")
        if self.tasks is not None:
            if not self.tasks:
                raise EvaluationError("--tasks names no task")
            dup = sorted({t for t in self.tasks if self.tasks.count(t) > 1})
            if dup:
                raise EvaluationError(f"--tasks names {dup} more than once")
        parse_mode(self.mode)
        if self.ray is not None:
            from ..ray import RayUnavailable, split_address

            try:
                split_address(self.ray)
            except RayUnavailable as e:
                raise EvaluationError(f"--ray: {e}") from None
            if self.record is not None:
                raise EvaluationError("--record is not supported with --ray (the episodes run on other machines)")
        if self.register is not None and not self.out:
            raise EvaluationError("--register needs --out (the results file the registry records)")
        if self.registry is not None and self.register is None:
            raise EvaluationError("--registry is the registry of --register NAME@VERSION; give --register too")

    @property
    def schedule(self) -> Schedule:
        return parse_mode(self.mode)

    def policy_kwargs(self) -> dict[str, Any]:
        return {k: v for k, v in (("noise_std", self.noise_std), ("dropout", self.dropout)) if v is not None}


__all__ = ["EvalConfig", "EvaluationError", "parse_mode"]
