"""`ThreadedExpert`: an `AsyncExpert` whose decisions are made in one background thread.

A subclass says how one decision is made (``decide``, which may block for as long as the
decision takes: an EEG window, a network round trip) and, optionally, what it needs from
the observation at the request (``prepare``, run on the caller's thread so it can read
state shared with the policy without a lock). This base issues, times, collects and drops
decisions; the latency it reports is wall time from ``request`` to the end of ``decide``.
"""

from __future__ import annotations

import abc
import threading
import time
from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

from ..types import Observation
from .base import AsyncExpert, ExpertAnswer


class ThreadedExpert(AsyncExpert):
    """Decisions in one background thread (a single-worker `ThreadPoolExecutor`, started
    on the first request; `close` stops it).

    ``decide(payload, cancelled)`` returns an `ExpertAnswer` (its ``latency_s`` is
    overwritten with the measured one). It should return soon after ``cancelled`` is set
    (wait on the event rather than sleeping); what it returns then is discarded."""

    def __init__(self) -> None:
        self._pool: ThreadPoolExecutor | None = None
        self._future: Future | None = None
        self._cancelled: threading.Event | None = None

    def prepare(self, observation: Observation) -> Any:
        """What ``decide`` gets, taken on the requesting thread (default: the observation)."""
        return observation

    @abc.abstractmethod
    def decide(self, payload: Any, cancelled: threading.Event) -> ExpertAnswer | None:
        """One decision (runs in the background thread; may block)."""

    # AsyncExpert --------------------------------------------------------------
    @property
    def pending(self) -> bool:
        return self._future is not None

    def request(self, observation: Observation) -> None:
        if self._future is not None:
            raise RuntimeError(f"{type(self).__name__}: a decision is already pending (one at a time)")
        t0 = time.perf_counter()
        payload = self.prepare(observation)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"collab-expert-{self.kind}")
        self._cancelled = threading.Event()
        self._future = self._pool.submit(self._run, payload, self._cancelled, t0)

    def _run(self, payload: Any, cancelled: threading.Event, t0: float) -> ExpertAnswer | None:
        answer = self.decide(payload, cancelled)
        if answer is not None:
            answer.latency_s = time.perf_counter() - t0
        return answer

    def poll(self) -> ExpertAnswer | None:
        if self._future is None or not self._future.done():
            return None
        return self._collect()

    def wait(self, timeout: float | None = None) -> ExpertAnswer | None:
        if self._future is None:
            return None
        try:
            self._future.result(timeout=timeout)
        except FutureTimeout:
            return None
        except BaseException:
            pass  # `_collect` raises it
        return self._collect()

    def _collect(self) -> ExpertAnswer | None:
        fut, self._future, self._cancelled = self._future, None, None
        return fut.result()  # a failed decision raises here, on the caller's thread

    def cancel(self) -> bool:
        fut, ev = self._future, self._cancelled
        if fut is None:
            return False
        self._future = self._cancelled = None
        ev.set()
        if not fut.cancel():  # running: it returns soon (decide waits on the event)
            try:
                fut.result()
            except (CancelledError, Exception):
                pass  # a dropped decision's failure is dropped with it
        return True

    def close(self) -> None:
        self.cancel()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


__all__ = ["ThreadedExpert"]
