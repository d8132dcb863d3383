"""Evaluation episodes as Ray tasks (``collab evaluate --ray ADDRESS``).

One task per episode (``num_cpus=1``), handed the episode's `EpisodeSpec` and its
`metaworld.Task` (the driver builds the suite once, as for local workers). Each Ray worker
process keeps one `collab.runner.EpisodeWorker` (policy, expert, a few envs) per evaluation,
built by its first task and reused by the next ones, so an episode runs exactly as it does in
a local worker: its outcome depends on its spec alone (`collab.runner.core`, "Determinism").

A worker that dies (killed, out of memory, its node lost) fails the task it was running; Ray
runs that task again elsewhere (``max_retries``, system failures only: an exception in the
episode is an error, not retried). Each task's result is taken once, and results are kept by
episode index, so a report has every episode exactly once.

``COLLAB_RAY_TEST_PID_DIR`` (tests only): each task first creates
``<dir>/<episode index>-<worker pid>`` there, so a test can kill the worker running an
episode.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable, Sequence
from typing import Any

from . import RayUnavailable, connect, disconnect

#: Ray runs an episode again this many times after its worker died.
MAX_RETRIES = 3
PID_DIR_ENV = "COLLAB_RAY_TEST_PID_DIR"

# Per Ray worker process: the EpisodeWorker of the evaluation it serves (token -> worker).
_WORKERS: dict[str, Any] = {}


def _worker_for(token: str, config) -> Any:
    w = _WORKERS.get(token)
    if w is not None:
        return w
    for old in list(_WORKERS):  # a worker serves one evaluation at a time
        _WORKERS.pop(old).close()
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:
        pass
    from ..runner.core import EpisodeWorker

    w = _WORKERS[token] = EpisodeWorker(config, worker_id=os.getpid(), recording_path=None)
    return w


def _episodes_task(token: str, config, batch: Sequence[tuple], pid_dir: str | None) -> list:
    """The Ray task: runs ``batch`` (``[(EpisodeSpec, metaworld.Task)]``) in this worker."""
    if pid_dir:
        for spec, _ in batch:
            with open(os.path.join(pid_dir, f"{spec.index}-{os.getpid()}"), "w"):
                pass
    w = _worker_for(token, config)
    return [w.run_episode(spec, variant) for spec, variant in batch]


def run_episodes(
    config,
    jobs: Sequence[tuple],
    address: str,
    *,
    progress: bool = False,
    desc: str = "",
    on_result: Callable[[Any], None] | None = None,
    max_retries: int = MAX_RETRIES,
    batch_size: int = 1,
) -> list:
    """Runs ``jobs`` (``[(EpisodeSpec, metaworld.Task)]``) of the `RunConfig` ``config`` on
    the Ray cluster at ``address``; returns their `EpisodeResult`s in episode order.
    `RayUnavailable` without ``ray`` or without a cluster there; `RuntimeError` when an
    episode raises or keeps losing its worker."""
    ray = connect(address, what="--ray")
    from ray.exceptions import RayError, RayTaskError

    bar = None
    results: dict[int, Any] = {}
    ok = 0
    pending: list = []
    try:
        task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_episodes_task)
        token = uuid.uuid4().hex
        pid_dir = os.environ.get(PID_DIR_ENV) or None
        cfg_ref = ray.put(config)
        step = max(1, batch_size)
        pending = [task.remote(token, cfg_ref, list(jobs[i : i + step]), pid_dir) for i in range(0, len(jobs), step)]
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), unit="ep", desc=desc or "ray", dynamic_ncols=True)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    got = ray.get(ref)
                except RayTaskError as e:
                    raise RuntimeError(f"an episode failed on Ray:\n{e}") from None
                except RayError as e:
                    raise RuntimeError(
                        f"an episode task failed on Ray after {max_retries} retries: {type(e).__name__}: {e}"
                    ) from None
                for r in got:
                    if r.index in results:  # a task reported twice: counted once
                        continue
                    results[r.index] = r
                    ok += int(r.success)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(success=f"{ok / len(results):.0%}")
                    if on_result is not None:
                        on_result(r)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if bar is not None:
            bar.close()
        disconnect()
    want = {s.index for s, _ in jobs}
    if set(results) != want:
        missing = sorted(want - set(results))
        raise RuntimeError(f"Ray returned no result for episode(s) {missing[:10]}")
    return [results[i] for i in sorted(results)]


def run(runner, specs, address: str, *, progress: bool = False, on_result=None):
    """`collab.runner.Runner.run` on Ray: the same `RunReport` (no recordings: ``--record``
    is refused with ``--ray``)."""
    from ..envs.suites import suite_for
    from ..runner.core import RunReport

    c = runner.config
    if c.record.out is not None:
        raise RayUnavailable("recording (--record) is not supported with --ray: record with local workers")
    t0 = time.perf_counter()
    connect(address, what="--ray")  # fails now, before the suite is built, if there is no cluster
    try:
        suite = suite_for(c.seed_set, c.env.suite)
        jobs = [(s, suite.variant(s.task, s.variant)) for s in specs]
    except BaseException:
        disconnect()
        raise
    results = run_episodes(c, jobs, address, progress=progress, on_result=on_result,
                           desc=f"{c.env.suite} {runner.schedule.name} (ray)")
    return RunReport(config=c, results=results, recordings=[], wall_time_s=time.perf_counter() - t0)


__all__ = ["MAX_RETRIES", "PID_DIR_ENV", "run", "run_episodes"]
