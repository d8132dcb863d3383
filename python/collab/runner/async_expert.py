"""An asynchronous expert's turns within one episode (docs/bci.md, "Asynchronous experts").

The schedule still says which steps are the expert's (its *slots*). With an `AsyncExpert`:

- a slot makes a request *due*; a due request is issued, on the current step's observation,
  at the first step at which no decision is pending. A slot that falls while one is pending
  is deferred, not stacked: at most one request is due;
- while a decision is pending the policy acts (the slot's own step included). A schedule
  without a policy (expert-only) has nothing else to act, so the runner waits for it;
- the step at which the runner finds the decision arrived (polled before the step acts) is
  an expert step with the decided action; its ``expert_latency_s`` is the expert's measured
  latency, request to decision;
- a decision still pending when the episode ends (success, the step limit, an error) is
  cancelled and recorded as dropped.

Each request, decision and drop is written on the diagnostics channel
``/collab/expert_decision`` (JSON; ingest ignores it) with the steps it concerns.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from ..experts.base import AsyncExpert, ExpertAnswer
from ..schedules import EXPERT
from ..types import Observation

DECISION_TOPIC = "/collab/expert_decision"


@dataclass
class _Request:
    index: int  # 0-based within the episode
    step: int  # the control step whose observation the decision is made on
    t_s: float  # seconds from the episode start to the request


class AsyncExpertTurns:
    """One episode of an `AsyncExpert`: call `step` at every control step before it acts,
    `finish` when the episode ends. ``blocking`` (no policy to act meanwhile) waits for
    each decision. ``events`` holds the diagnostics of the last `step` / `finish` call, for
    the recorder."""

    def __init__(self, expert: AsyncExpert, *, blocking: bool, t_start: float) -> None:
        self.expert = expert
        self.blocking = blocking
        self.t_start = t_start
        self.due = False
        self.request: _Request | None = None
        self.requests = 0
        self.decisions = 0
        self.dropped = 0
        self.wait_s = 0.0  # time the episode stood still waiting (blocking only)
        self.latency_s = 0.0  # sum over the decisions applied
        self.events: list[dict[str, Any]] = []

    def _now(self) -> float:
        return time.perf_counter() - self.t_start

    def step(self, k: int, slot: str, observation: Observation) -> ExpertAnswer | None:
        """The decision to apply at step ``k`` (schedule actor ``slot``), or None: the
        policy acts."""
        self.events = []
        if slot == EXPERT:
            self.due = True
        answer = self.expert.poll() if self.request is not None else None
        if answer is None and self.request is None and self.due:
            req = _Request(self.requests, k, self._now())
            self.expert.request(observation)  # may raise (a bad observation): nothing is pending then
            self.request = req
            self.requests += 1
            self.due = False
            self.events.append({"event": "request", "request": self.request.index, "step": k, "t_s": self.request.t_s})
        if answer is None and self.request is not None and self.blocking:
            t0 = time.perf_counter()
            answer = self.expert.wait()
            self.wait_s += time.perf_counter() - t0
        if answer is None:
            return None
        req, self.request = self.request, None
        self.decisions += 1
        self.latency_s += float(answer.latency_s)
        self.events.append(
            {
                "event": "decision",
                "request": req.index,
                "request_step": req.step,
                "step": k,
                "latency_s": float(answer.latency_s),
                "t_s": self._now(),
                "info": dict(answer.info),
            }
        )
        return answer

    def finish(self, reason: str) -> list[dict[str, Any]]:
        """End of the episode: cancels a pending decision (recorded as dropped); returns the
        events to record."""
        self.events = []
        req, self.request = self.request, None
        self.due = False
        if req is not None:
            self.expert.cancel()
            self.dropped += 1
            self.events.append(
                {
                    "event": "dropped",
                    "request": req.index,
                    "request_step": req.step,
                    "pending_s": self._now() - req.t_s,
                    "reason": reason,
                }
            )
        return self.events


__all__ = ["DECISION_TOPIC", "AsyncExpertTurns"]
