"""Runs collaboration episodes, in this process or in parallel worker processes, and records them.

Determinism: an episode is fixed by its `EpisodeSpec` alone: the task variant comes from
the seed set, the policy / expert noise from ``spec.seed`` (derived from the episode's
identity), and the environment is reset from the variant. Results are therefore identical
whatever the number of workers or the order episodes are handed out in.

Workers (``workers > 1``): spawned processes (``multiprocessing`` "spawn" by default) pull
episodes from one queue (dynamic load balancing) and return results on another. Worker
processes never build a MetaWorld suite (70-100 s for MT50): the parent sends each
episode's `metaworld.Task`. Each worker keeps a few environments open (one per task, LRU).

Recording: each worker process writes its own session file,
``<out>/<session>-w<k>.mcap`` (``<out>/<session>.mcap`` when running in-process), holding
the episodes that worker ran, in the order it ran them; each is a complete collab.v1
recording with its own recording uid. Nothing crosses a process boundary but small results,
and each episode is flushed to disk as it ends. A worker that got no episode writes no file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import hashlib
import multiprocessing as mp
import queue as _queue
import time
import traceback
import uuid
from collections import OrderedDict
from collections.abc import Callable, Collection, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..envs.suites import EpisodeSpec, episodes, suite_for
from ..schedules import EXPERT, POLICY, Schedule, parse_schedule
from .async_expert import DECISION_TOPIC, AsyncExpertTurns
from .config import RunConfig

if TYPE_CHECKING:  # pragma: no cover
    from ..envs.metaworld_env import MetaWorldEnv


@dataclass
class EpisodeResult:
    index: int
    task: str
    variant: int
    seed: int
    success: bool
    steps: int
    expert_steps: int
    policy_steps: int
    reason: str
    wall_time_s: float
    expert_wait_s: float
    episode_uid: str = ""
    recording: str = ""
    worker: int = 0
    initial_state_sha256: str = ""
    initial_image_sha256: str = ""
    trajectory_sha256: str = ""  # over every step's state, action, actor and reward
    expert_requests: int = 0  # decisions asked for (a synchronous expert: its steps)
    expert_dropped: int = 0  # asynchronous: decisions still pending at the episode's end
    expert_latency_s: float = 0.0  # sum of the applied decisions' latencies
    # Schedules that decide from the policy's uncertainty (`Schedule.needs_uncertainty`): the
    # mean of `policy.uncertainty` over the expert's / the policy's steps (None: no such
    # step, or a schedule that does not ask), and the wall time the calls took.
    uncertainty_expert_mean: float | None = None
    uncertainty_policy_mean: float | None = None
    uncertainty_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def outcome(self) -> tuple:
        """What must not depend on workers / timing (for determinism checks)."""
        return (
            self.index,
            self.task,
            self.variant,
            self.seed,
            self.success,
            self.steps,
            self.expert_steps,
            self.policy_steps,
            self.reason,
            self.initial_state_sha256,
            self.initial_image_sha256,
            self.trajectory_sha256,
        )


@dataclass
class TaskSummary:
    task: str
    episodes: int
    successes: int
    steps: int
    expert_steps: int
    policy_steps: int
    wall_time_s: float
    expert_wait_s: float

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0

    @property
    def expert_share(self) -> float:
        return self.expert_steps / self.steps if self.steps else 0.0

    @property
    def mean_steps(self) -> float:
        return self.steps / self.episodes if self.episodes else 0.0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(success_rate=self.success_rate, expert_share=self.expert_share, mean_steps=self.mean_steps)
        return d


@dataclass
class RunReport:
    config: RunConfig
    results: list[EpisodeResult]
    recordings: list[str]
    wall_time_s: float
    per_task: dict[str, TaskSummary] = field(default_factory=dict)
    total: TaskSummary | None = None

    def __post_init__(self) -> None:
        if not self.per_task:
            self.per_task, self.total = summarize(self.results)

    @property
    def success_rate(self) -> float:
        return self.total.success_rate if self.total else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "wall_time_s": self.wall_time_s,
            "recordings": self.recordings,
            "total": self.total.to_dict() if self.total else None,
            "per_task": {k: v.to_dict() for k, v in self.per_task.items()},
            "episodes": [r.to_dict() for r in self.results],
        }

    def table(self) -> str:
        return format_table(self.per_task, self.total)


def summarize(results: Sequence[EpisodeResult]) -> tuple[dict[str, TaskSummary], TaskSummary]:
    per: dict[str, TaskSummary] = OrderedDict()
    total = TaskSummary("all", 0, 0, 0, 0, 0, 0.0, 0.0)
    for r in sorted(results, key=lambda r: r.index):
        s = per.get(r.task)
        if s is None:
            s = per[r.task] = TaskSummary(r.task, 0, 0, 0, 0, 0, 0.0, 0.0)
        for t in (s, total):
            t.episodes += 1
            t.successes += int(r.success)
            t.steps += r.steps
            t.expert_steps += r.expert_steps
            t.policy_steps += r.policy_steps
            t.wall_time_s += r.wall_time_s
            t.expert_wait_s += r.expert_wait_s
    return per, total


def format_table(per_task: dict[str, TaskSummary], total: TaskSummary | None = None) -> str:
    rows = list(per_task.values()) + ([total] if total is not None else [])
    w = max([len("task")] + [len(r.task) for r in rows])
    head = (
        f"{'task':<{w}}  {'episodes':>8}  {'success':>7}  {'mean steps':>10}  {'expert steps':>12}  "
        f"{'expert share':>12}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        if r is total:
            lines.append("-" * len(head))
        lines.append(
            f"{r.task:<{w}}  {r.episodes:>8d}  {r.success_rate:>7.1%}  {r.mean_steps:>10.1f}  "
            f"{r.expert_steps:>12d}  {r.expert_share:>12.1%}"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------- building blocks
def _build_agent(spec, kwargs, registry_fn):
    if spec is None:
        return None
    if callable(spec):
        return spec()
    return registry_fn(spec, **(kwargs or {}))


def policy_factory(config: RunConfig) -> Callable[[], Any] | None:
    """``config.policy`` as a zero-argument factory: a callable as given; a spec (a
    registered name or ``ckpt:DIR``) through `collab.policies.resolve_policy_spec`, which
    raises `collab.policies.PolicySpecError` for one that names no policy."""
    spec = config.policy
    if spec is None or callable(spec):
        return spec
    from ..policies import resolve_policy_spec

    return resolve_policy_spec(spec, config.policy_kwargs)


def check_uncertainty(schedule: Schedule, policy: Any, spec: Any = None) -> None:
    """Raises `ValueError` naming the policy and the schedule when ``schedule`` decides from
    the policy's uncertainty (``needs_uncertainty``) and ``policy`` has none
    (`collab.policies.base.supports_uncertainty`)."""
    from ..policies.base import supports_uncertainty

    if not getattr(schedule, "needs_uncertainty", False) or supports_uncertainty(policy):
        return
    name = getattr(policy, "name", None) or type(policy).__name__
    given = f" (--policy {spec})" if isinstance(spec, str) and spec != name else ""
    raise ValueError(
        f"schedule {schedule.name} hands the step to the expert where the policy is unsure, but policy "
        f"{name}{given} has no uncertainty(observation) (the VLA policies and their checkpoints have one); "
        "use a fixed schedule (fixed-interval:N / collab:N) with this policy"
    )


#: `EnvConfig` field -> its ``collab run`` flag (for messages).
_ENV_FLAGS = {"render": "--images", "image_size": "--image-size", "state": "--state", "fast_render": "--fast-render"}


def _flag(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return _ENV_FLAGS[key] if value else _ENV_FLAGS[key].replace("--", "--no-", 1)
    return f"{_ENV_FLAGS[key]} {value}"


def apply_policy_env(config: RunConfig, given: Collection[str] = ()) -> RunConfig:
    """``config`` with the environment its policy needs: a policy with ``env_overrides()``
    (a checkpoint: camera frames at its image size, the state it was trained on) sets those
    `EnvConfig` fields, except the ones named in ``given`` (dotted, ``"env.state"``: set by
    the user), which must agree or a `collab.policies.PolicySpecError` says which flag to use;
    a schedule that needs the policy's uncertainty and a policy without one raise it too.
    The policy is built once here to ask it (then closed); a config whose schedule uses no
    policy, or whose policy needs nothing, comes back unchanged."""
    from ..policies import PolicySpecError

    schedule = parse_schedule(config.schedule)
    factory = policy_factory(config) if schedule.uses_policy else None
    if factory is None:
        return config
    try:
        policy = factory()
    except Exception as e:
        raise PolicySpecError(f"--policy {config.policy}: cannot build it: {type(e).__name__}: {e}") from e
    try:
        try:
            check_uncertainty(schedule, policy, config.policy)
        except ValueError as e:
            raise PolicySpecError(str(e)) from None
        got = getattr(policy, "env_overrides", None)
        wanted = dict(got() if callable(got) else (got or {}))
    finally:
        if hasattr(policy, "close"):
            policy.close()
    bad = sorted(set(wanted) - set(_ENV_FLAGS))
    if bad:
        raise PolicySpecError(f"--policy {config.policy}: unknown env_overrides {bad}")
    env = config.env
    changes: dict[str, Any] = {}
    for key, value in wanted.items():
        have = getattr(env, key)
        if have == value:
            continue
        if f"env.{key}" in given:
            raise PolicySpecError(
                f"--policy {config.policy} needs {_flag(key, value)} (it was trained so), not {_flag(key, have)}"
            )
        changes[key] = value
    if not changes:
        return config
    return dataclasses.replace(config, env=dataclasses.replace(env, **changes))


def _sha(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def default_session_name(config: RunConfig) -> str:
    ts = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    sched = config.schedule.replace(":", "")
    return f"{config.env.suite}-{config.seed_set}-{sched}-{ts}-{uuid.uuid4().hex[:8]}"


class EndEpisode(Exception):
    """Raised by an expert, a policy or an `EpisodeObserver` to end the running episode as an
    *outcome*, not an error: the episode ends with ``reason`` (recorded as its end reason, in
    `EpisodeResult.reason`) and keeps its steps. A teleoperator whose browser went away ends
    the episode ``abandoned``; the recording keeps what they did."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class EpisodeObserver:
    """Hooks into `EpisodeWorker.run_episode`, called on the episode's thread (a live view
    such as the teleoperation page). Each may raise `EndEpisode`; any other exception aborts
    the episode as an error would. The default hooks do nothing."""

    def episode_started(self, spec: EpisodeSpec, episode_uid: str, env: MetaWorldEnv, observation) -> None:
        """After the reset (and the recorder's start event), before step 0."""

    def step_done(self, k: int, actor: str, action: np.ndarray, result) -> None:
        """After step ``k`` was applied (and recorded); ``result`` is the env's `StepResult`."""

    def episode_ending(self, reason: str) -> None:
        """Before the end event is written (not called when the episode aborts on an error)."""


class EpisodeWorker:
    """Everything one process needs to run episodes: policy, expert, schedule, a small
    env cache and (lazily) its recorder. Used in-process and inside worker processes."""

    def __init__(self, config: RunConfig, *, worker_id: int = 0, recording_path: str | None = None) -> None:
        from ..experts import make_expert

        self.config = config
        self.worker_id = worker_id
        self.schedule: Schedule = parse_schedule(config.schedule)
        uses_policy, uses_expert = self.schedule.uses_policy, self.schedule.uses_expert
        factory = policy_factory(config) if uses_policy else None
        self.policy = factory() if factory is not None else None
        self.expert = _build_agent(config.expert, config.expert_kwargs, make_expert) if uses_expert else None
        if self.schedule.uses_policy and self.policy is None:
            raise ValueError(f"schedule {self.schedule.name} needs a policy")
        if self.schedule.uses_expert and self.expert is None:
            raise ValueError(f"schedule {self.schedule.name} needs an expert")
        if getattr(self.schedule, "needs_uncertainty", False):
            check_uncertainty(self.schedule, self.policy, config.policy)
        self._envs: OrderedDict[str, MetaWorldEnv] = OrderedDict()
        self.recording_path = recording_path
        self._recorder = None

    # envs ---------------------------------------------------------------
    def env(self, task: str) -> MetaWorldEnv:
        env = self._envs.get(task)
        if env is not None:
            self._envs.move_to_end(task)
            return env
        while len(self._envs) >= max(1, self.config.max_envs_per_worker):
            _, old = self._envs.popitem(last=False)
            old.close()
        from ..envs.metaworld_env import MetaWorldEnv

        c = self.config.env
        env = MetaWorldEnv(task, image_size=c.image_size, state=c.state, render=c.render, fast_render=c.fast_render)
        self._envs[task] = env
        return env

    # recording ----------------------------------------------------------
    @property
    def recorder(self):
        if self._recorder is None and self.recording_path is not None:
            from ..record import Recorder

            r = self.config.record
            self._recorder = Recorder(
                self.recording_path,
                chunk_size=r.chunk_size,
                png_compression=r.png_compression,
                fsync=r.fsync,
                metadata={
                    "suite": self.config.env.suite,
                    "seed_set": self.config.seed_set,
                    "schedule": self.schedule.name,
                    "worker": str(self.worker_id),
                    **({} if r.round is None else {"round": str(r.round)}),
                },
            )
        return self._recorder

    def record_to(self, path: str | None) -> None:
        """Close the recording in progress (if any) and write the next episodes to ``path``
        (None: do not record). Teleoperation gives each episode its own file, so an episode's
        recording is final (and can be uploaded) as soon as it ends."""
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None
        self.recording_path = path

    # one episode --------------------------------------------------------
    def run_episode(self, spec: EpisodeSpec, variant, *, observer: EpisodeObserver | None = None) -> EpisodeResult:
        """One episode, recorded when the worker has a recording path. ``observer`` (a live
        view) is told of the start, each step and the end, and may end the episode early
        (`EndEpisode`)."""
        from ..record import CameraSpec

        cfg = self.config
        env = self.env(spec.task)
        sched, policy, expert = self.schedule, self.policy, self.expert
        sched.reset()
        if policy is not None:
            policy.reset(seed=spec.seed, task=spec.task, instruction=env.instruction)
        if expert is not None:
            expert.reset(seed=spec.seed ^ 0x5DEECE66D, task=spec.task, instruction=env.instruction)
        t_start = time.perf_counter()
        obs = env.reset(variant)
        init_state_sha = _sha(obs.state)
        init_image_sha = _sha(*[obs.images[k] for k in sorted(obs.images)]) if obs.images else ""
        traj = hashlib.sha256()

        rec = self.recorder
        uid = ""
        if rec is not None:
            uid = rec.start_episode(
                task=spec.task,
                instruction=env.instruction,
                fps=env.fps,
                robot_type=cfg.record.robot_type,
                source=cfg.record.source,
                policy=getattr(policy, "name", "") if policy is not None else "",
                expert_kind=getattr(expert, "kind", "") if expert is not None else "",
                operator_id=getattr(expert, "operator_id", "") if expert is not None else "",
                schedule=sched.name,
                state_dim=env.state_dim,
                action_dim=env.action_dim,
                cameras=[CameraSpec(n, env.width, env.height, cfg.record.image_format) for n in env.camera_names],
                state_names=env.state_names,
                extra={
                    "suite": spec.suite,
                    "seed_set": spec.seed_set,
                    "benchmark_seed": suite_benchmark_seed(spec),
                    "variant": spec.variant,
                    "episode_index": spec.index,
                    "episode_seed": spec.seed,
                    # The collaboration round (docs/recording-format.md, "extra_json keys").
                    **({} if cfg.record.round is None else {"round": cfg.record.round}),
                },
            )
        if observer is not None:
            observer.episode_started(spec, uid, env, obs)

        pending: list[np.ndarray] = []
        # `needs_uncertainty` schedules: the policy says how unsure it is before each step
        asks = bool(getattr(sched, "needs_uncertainty", False))
        u_sum = {EXPERT: 0.0, POLICY: 0.0}
        u_n = {EXPERT: 0, POLICY: 0}
        u_time = 0.0
        steps = expert_steps = 0
        expert_wait = expert_latency = 0.0
        success = False
        reason = "max_steps"
        # An asynchronous expert (a BCI) is asked at its slots and answers steps later; the
        # policy acts meanwhile (runner/async_expert.py). Synchronous ones answer in the step.
        turns = None
        if expert is not None and getattr(expert, "asynchronous", False):
            turns = AsyncExpertTurns(expert, blocking=policy is None, t_start=t_start)
        period = cfg.control_period_s

        def finish_turns(reason: str) -> None:
            if turns is not None:
                dropped = turns.finish(reason)
                if rec is not None:
                    for event in dropped:
                        rec.diagnostic(DECISION_TOPIC, {"episode_uid": uid, **event})

        try:
            for k in range(cfg.max_steps):
                t_step = time.perf_counter()
                u = None
                if asks:
                    u = float(policy.uncertainty(obs))
                    u_time += time.perf_counter() - t_step
                    if not np.isfinite(u):
                        who = getattr(policy, "name", "?")
                        raise ValueError(f"policy {who} returned uncertainty {u!r} at step {k} of {spec.key}")
                    actor = sched.actor(k, uncertainty=u)
                else:
                    actor = sched.actor(k)
                latency = 0.0
                ans = None
                if turns is not None:  # the expert acts when a decision has arrived
                    ans = turns.step(k, actor, obs)
                    actor = POLICY if ans is None else EXPERT
                elif actor == EXPERT:
                    t0 = time.perf_counter()
                    ans = expert.act(obs)
                    expert_wait += time.perf_counter() - t0
                    if ans is None:  # the expert declined the turn (a person handing back): the policy acts
                        if policy is None:
                            raise ValueError(f"the expert declined step {k} of {spec.key} and there is no policy")
                        actor = POLICY
                if ans is not None:
                    action, latency = ans.action, float(ans.latency_s)
                    pending.clear()
                else:
                    if not pending:
                        out = np.asarray(policy.act(obs), dtype=np.float32)
                        if out.ndim == 2:
                            pending.extend(out)
                        elif out.ndim == 1:
                            pending.append(out)
                        else:
                            raise ValueError(f"policy returned an array of shape {out.shape}")
                    action = pending.pop(0)
                action = np.asarray(action, dtype=np.float32).reshape(-1)
                if action.shape != (env.action_dim,) or not np.all(np.isfinite(action)):
                    raise ValueError(f"{actor} returned a bad action {action!r} at step {k} of {spec.key}")
                action = np.clip(action, -1.0, 1.0)
                res = env.step(action)
                traj.update(np.asarray(obs.state, dtype=np.float64).tobytes())
                traj.update(action.tobytes())
                traj.update(actor.encode())
                traj.update(np.float64(res.reward).tobytes())
                if rec is not None:
                    for event in turns.events if turns is not None else ():
                        rec.diagnostic(DECISION_TOPIC, {"episode_uid": uid, **event})
                    rec.step(
                        obs.state,
                        action,
                        actor=actor,
                        images=obs.images,
                        reward=res.reward,
                        success=res.success,
                        expert_kind=expert.kind if actor == EXPERT else "",
                        expert_latency_s=latency,
                    )
                steps += 1
                expert_steps += actor == EXPERT
                expert_latency += latency if actor == EXPERT else 0.0
                if u is not None:
                    u_sum[actor] += u
                    u_n[actor] += 1
                obs = res.observation
                if res.success:
                    success = True
                if observer is not None:
                    observer.step_done(k, actor, action, res)
                if res.success and cfg.stop_on_success:
                    reason = "success"
                    break
                if period > 0:  # a robot's control rate: a step takes at least its period
                    time.sleep(max(0.0, t_step + period - time.perf_counter()))
            else:
                reason = "success" if success and not cfg.stop_on_success else "max_steps"
            finish_turns(reason)
        except EndEpisode as e:  # an outcome, not an error: the steps so far are kept
            reason = e.reason
            finish_turns(reason)
        except BaseException as e:
            if turns is not None:
                # Best effort: the original error is what the caller must see.
                with contextlib.suppress(Exception):
                    dropped = turns.finish(f"aborted: {type(e).__name__}")
                    if rec is not None and rec.in_episode and rec.steps > 0:
                        for event in dropped:
                            rec.diagnostic(DECISION_TOPIC, {"episode_uid": uid, **event})
            if rec is not None and rec.in_episode:
                # Ends with the recorded success (some step may have succeeded before the
                # abort, with stop_on_success=False), or drops an episode that has no step yet
                # (ingest refuses empty episodes): the session's other episodes stay valid.
                rec.abort_episode(reason=f"aborted: {type(e).__name__}")
            raise
        if observer is not None:
            observer.episode_ending(reason)
        if rec is not None:
            if rec.steps:
                # `success` is "some step succeeded", the value the reader requires.
                rec.end_episode(success=success, reason=reason)
            else:  # ended (`EndEpisode`) before its first step: nothing to keep (ingest refuses empty episodes)
                rec.abort_episode(reason=reason)
        return EpisodeResult(
            index=spec.index,
            task=spec.task,
            variant=spec.variant,
            seed=spec.seed,
            success=success,
            steps=steps,
            expert_steps=expert_steps,
            policy_steps=steps - expert_steps,
            reason=reason,
            wall_time_s=time.perf_counter() - t_start,
            expert_wait_s=expert_wait + (turns.wait_s if turns is not None else 0.0),
            episode_uid=uid,
            recording=str(self.recording_path) if rec is not None else "",
            worker=self.worker_id,
            initial_state_sha256=init_state_sha,
            initial_image_sha256=init_image_sha,
            trajectory_sha256=traj.hexdigest(),
            expert_requests=turns.requests if turns is not None else expert_steps,
            expert_dropped=turns.dropped if turns is not None else 0,
            expert_latency_s=expert_latency,
            uncertainty_expert_mean=u_sum[EXPERT] / u_n[EXPERT] if u_n[EXPERT] else None,
            uncertainty_policy_mean=u_sum[POLICY] / u_n[POLICY] if u_n[POLICY] else None,
            uncertainty_s=u_time,
        )

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
        if self._recorder is not None:
            self._recorder.close()
        for a in (self.policy, self.expert):
            if a is not None and hasattr(a, "close"):
                a.close()


def suite_benchmark_seed(spec: EpisodeSpec) -> int:
    from ..envs.suites import get_seed_set

    return get_seed_set(spec.seed_set).benchmark_seed


# ---------------------------------------------------------------------------- worker processes
def _worker_main(worker_id: int, config: RunConfig, recording_path: str | None, jobs, results) -> None:
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:
        pass
    w = None
    try:
        w = EpisodeWorker(config, worker_id=worker_id, recording_path=recording_path)
        while True:
            job = jobs.get()
            if job is None:
                break
            spec, variant = job
            results.put(("result", worker_id, w.run_episode(spec, variant)))
    except BaseException:
        results.put(("error", worker_id, traceback.format_exc()))
    finally:
        wrote = None
        if w is not None:
            try:
                wrote = w.recording_path if w._recorder is not None else None
                w.close()
            except BaseException:
                results.put(("error", worker_id, traceback.format_exc()))
        results.put(("done", worker_id, wrote))


class Runner:
    """Runs the episodes of a `RunConfig` and returns a `RunReport`.

    >>> report = Runner(RunConfig(tasks=["reach-v3"], episodes_per_task=2)).run()   # doctest: +SKIP
    >>> print(report.table())
    """

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self.schedule = parse_schedule(config.schedule)
        if self.schedule.uses_policy:
            policy_factory(config)  # an unknown policy / missing checkpoint fails here, not in each worker

    def episodes(self) -> list[EpisodeSpec]:
        c = self.config
        return episodes(c.seed_set, c.env.suite, tasks=c.tasks, episodes_per_task=c.episodes_per_task, salt=c.salt)

    def _session_paths(self, n_workers: int) -> list[str | None]:
        r = self.config.record
        if r.out is None:
            return [None] * n_workers
        out = Path(r.out)
        out.mkdir(parents=True, exist_ok=True)
        stem = r.session or default_session_name(self.config)
        if n_workers == 1 and self.config.workers == 1:
            return [str(out / f"{stem}.mcap")]
        return [str(out / f"{stem}-w{k}.mcap") for k in range(n_workers)]

    def run(
        self,
        *,
        progress: bool = False,
        on_result: Callable[[EpisodeResult], None] | None = None,
        specs: Sequence[EpisodeSpec] | None = None,
    ) -> RunReport:
        c = self.config
        specs = list(specs) if specs is not None else self.episodes()
        suite = suite_for(c.seed_set, c.env.suite)
        jobs = [(s, suite.variant(s.task, s.variant)) for s in specs]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), unit="ep", desc=f"{c.env.suite} {self.schedule.name}", dynamic_ncols=True)
        t0 = time.perf_counter()
        results: list[EpisodeResult] = []
        ok = [0]

        def got(r: EpisodeResult) -> None:
            results.append(r)
            ok[0] += int(r.success)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{ok[0] / len(results):.0%}")
            if on_result is not None:
                on_result(r)

        try:
            n_workers = min(c.workers, max(1, len(jobs)))
            if c.workers == 1:
                recordings = self._run_inline(jobs, got)
            else:
                recordings = self._run_pool(jobs, got, n_workers)
        finally:
            if bar is not None:
                bar.close()
        results.sort(key=lambda r: r.index)
        return RunReport(config=c, results=results, recordings=recordings, wall_time_s=time.perf_counter() - t0)

    def _run_inline(self, jobs, got) -> list[str]:
        (path,) = self._session_paths(1)
        w = EpisodeWorker(self.config, worker_id=0, recording_path=path)
        try:
            for spec, variant in jobs:
                got(w.run_episode(spec, variant))
        finally:
            wrote = w._recorder is not None
            w.close()
        return [path] if (path and wrote) else []

    def _run_pool(self, jobs, got, n_workers: int) -> list[str]:
        ctx = mp.get_context(self.config.start_method)
        job_q, res_q = ctx.Queue(), ctx.Queue()
        paths = self._session_paths(n_workers)
        procs = [
            ctx.Process(
                target=_worker_main,
                args=(k, self.config, paths[k], job_q, res_q),
                name=f"collab-worker-{k}",
                daemon=True,
            )
            for k in range(n_workers)
        ]
        for p in procs:
            p.start()
        for j in jobs:
            job_q.put(j)
        for _ in procs:
            job_q.put(None)
        done: dict[int, str | None] = {}
        errors: list[str] = []
        try:
            while len(done) < n_workers:
                try:
                    kind, wid, payload = res_q.get(timeout=1.0)
                except _queue.Empty:
                    dead = [p for k, p in enumerate(procs) if k not in done and not p.is_alive()]
                    if dead:
                        # give a dying worker's last messages a moment to arrive
                        try:
                            kind, wid, payload = res_q.get(timeout=5.0)
                        except _queue.Empty:
                            raise RuntimeError(
                                ", ".join(f"{p.name} exited with code {p.exitcode}" for p in dead)
                                + " before finishing"
                            ) from None
                    else:
                        continue
                if kind == "result":
                    got(payload)
                elif kind == "error":
                    errors.append(f"worker {wid}:\n{payload}")
                elif kind == "done":
                    done[wid] = payload
                if errors:
                    break
        finally:
            if errors or len(done) < n_workers:
                for p in procs:
                    if p.is_alive():
                        p.terminate()
            for p in procs:
                p.join(timeout=30)
        if errors:
            raise RuntimeError("episode worker failed:\n" + "\n".join(errors))
        return [p for k, p in sorted(done.items()) if p]


def run(config: RunConfig, **kwargs) -> RunReport:
    """`Runner(config).run(**kwargs)`."""
    return Runner(config).run(**kwargs)


__all__ = [
    "EndEpisode",
    "EpisodeObserver",
    "EpisodeResult",
    "EpisodeWorker",
    "RunReport",
    "Runner",
    "TaskSummary",
    "apply_policy_env",
    "check_uncertainty",
    "default_session_name",
    "format_table",
    "policy_factory",
    "run",
    "summarize",
]
