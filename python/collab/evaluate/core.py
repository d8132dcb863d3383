"""`evaluate`: one `EvalConfig` through the collaboration runner (`collab.runner.Runner`,
workers and deterministic per-episode seeds included) -> an `EvalReport`."""

from __future__ import annotations

import datetime as _dt
import platform
import time
from collections.abc import Callable
from typing import Any

from ..envs.spec import ENV_REVISION
from .config import EvalConfig, EvaluationError, parse_mode
from .policies import ResolvedPolicy, env_overrides, resolve_policy
from .report import CONFIDENCE, EvalReport, episode_record


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    from .. import _version

    out = {"collab": _version(), "python": platform.python_version()}
    for pkg in ("metaworld", "mujoco", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    return out


class _Prebuilt:
    """Hands the runner the policy already built here (in-process runs load a checkpoint once)."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def __call__(self) -> Any:
        return self.policy


def _run_on_ray(config: EvalConfig, runner, specs, progress: bool, on_result):
    """``--ray ADDRESS``: the episodes as Ray tasks (`collab.ray.evaluate`)."""
    from ..ray import RayUnavailable
    from ..ray.evaluate import run

    try:
        return run(runner, specs, config.ray, progress=progress, on_result=on_result)
    except RayUnavailable as e:
        raise EvaluationError(str(e)) from None


def check_inputs(config: EvalConfig) -> None:
    """What `EvalConfig` cannot check without the task lists: the seed set, the tasks of the
    suite, the number of variants."""
    from ..envs.suites import get_seed_set, suite_task_names

    try:
        ss = get_seed_set(config.seed_set)
    except KeyError as e:
        raise EvaluationError(str(e.args[0])) from None
    names = suite_task_names(config.suite)
    if config.tasks is not None:
        unknown = [t for t in config.tasks if t not in names]
        if unknown:
            raise EvaluationError(f"unknown task(s) {unknown} for {config.suite} (its tasks: {', '.join(names)})")
    if config.episodes_per_task > len(ss.variants):
        raise EvaluationError(
            f"--episodes-per-task {config.episodes_per_task}: seed set {ss.name} has {len(ss.variants)} "
            "variants per task"
        )
    if config.schedule.uses_expert:
        from ..experts import EXPERTS

        if config.expert not in EXPERTS:
            raise EvaluationError(f"unknown expert {config.expert!r} (known: {', '.join(EXPERTS.names())})")


def evaluate(
    config: EvalConfig,
    *,
    progress: bool = False,
    on_result: Callable[[Any], None] | None = None,
) -> EvalReport:
    """Runs the evaluation and returns its report (nothing is written; `EvalReport.write`)."""
    from ..envs.suites import get_seed_set, suite_for
    from ..runner import EnvConfig, RecordConfig, RunConfig, Runner

    check_inputs(config)
    schedule = parse_mode(config.mode)
    resolved: ResolvedPolicy = resolve_policy(config.policy, config.policy_kwargs())
    inline = config.workers == 1 and config.ray is None  # the episodes run in this process
    try:
        policy = resolved.build()
    except EvaluationError:
        raise
    except Exception as e:
        raise EvaluationError(f"--policy {config.policy}: cannot build it: {type(e).__name__}: {e}") from e
    try:
        from ..runner.core import check_uncertainty

        try:  # an adaptive mode needs a policy that can say how unsure it is
            check_uncertainty(schedule, policy, config.policy)
        except ValueError as e:
            raise EvaluationError(f"--mode {config.mode}: {e}") from None
        env = env_overrides(policy, resolved.kind)
        if config.images is not None:
            env["render"] = config.images
        env_cfg = EnvConfig(suite=config.suite, **env)
        policy_name = str(getattr(policy, "name", config.policy))
        factory = _Prebuilt(policy) if inline else resolved.factory
        run_cfg = RunConfig(
            env=env_cfg,
            record=RecordConfig(out=config.record),
            seed_set=config.seed_set,
            tasks=list(config.tasks) if config.tasks is not None else None,
            episodes_per_task=config.episodes_per_task,
            schedule=schedule.name,
            policy=factory,
            expert=config.expert if schedule.uses_expert else None,
            max_steps=config.max_steps,
            stop_on_success=True,
            workers=config.workers,
        )
        runner = Runner(run_cfg)
        specs = runner.episodes()
        started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        t0 = time.perf_counter()
        if config.ray is not None:
            run = _run_on_ray(config, runner, specs, progress, on_result)
        else:
            run = runner.run(progress=progress, on_result=on_result, specs=specs)
        wall = time.perf_counter() - t0
    finally:
        if not inline and hasattr(policy, "close"):
            policy.close()  # the in-process runner closed it already otherwise
    suite = suite_for(config.seed_set, config.suite)
    ss = get_seed_set(config.seed_set)
    tasks = list(dict.fromkeys(s.task for s in specs))
    cfg: dict[str, Any] = {
        "policy": config.policy,
        "policy_name": policy_name,
        "policy_kind": resolved.kind,
        "policy_kwargs": resolved.kwargs,
        "checkpoint": resolved.checkpoint,
        "suite": config.suite,
        "tasks": tasks,
        "seed_set": ss.name,
        "benchmark_seed": ss.benchmark_seed,
        "episodes_per_task": config.episodes_per_task,
        "mode": config.mode,
        "schedule": schedule.name,
        "expert": config.expert if schedule.uses_expert else None,
        "max_steps": config.max_steps,
        "stop_on_success": True,
        "env": {"image_size": env_cfg.image_size, "state": env_cfg.state, "images": env_cfg.render,
                "revision": ENV_REVISION},
        "confidence": CONFIDENCE,
        "interval": "wilson",
        "suite_fingerprint": suite.fingerprint([(s.task, s.variant) for s in specs]),
        "versions": _versions(),
    }
    results = run.results
    steps = sum(r.steps for r in results)
    timing = {
        "started_at": started,
        "wall_time_s": wall,
        "steps_per_s": steps / wall if wall > 0 else 0.0,
        "workers": config.workers,
        **({"ray": config.ray} if config.ray is not None else {}),
        "episode_wall_time_s": [r.wall_time_s for r in results],
        "recordings": run.recordings,
    }
    return EvalReport(config=cfg, episodes=[episode_record(r) for r in results], timing=timing)


__all__ = ["check_inputs", "evaluate"]
