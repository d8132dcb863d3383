"""The one `Expert` interface: scripts, keyboard / web teleoperators, BCI users.

Two kinds of expert:

- a synchronous `Expert` answers ``act(observation)`` before the robot moves on (a script;
  a teleoperator the runner may wait for);
- an asynchronous `AsyncExpert` (``asynchronous = True``) is asked with ``request`` and
  answers later through ``poll`` / ``wait``: an SSVEP BCI decides seconds after it is asked,
  and the runner lets the policy act meanwhile (docs/bci.md, "Asynchronous experts").
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..types import Observation


@dataclass
class ExpertAnswer:
    """An expert's action and its decision latency (seconds from the request to the
    decision; slow experts such as an SSVEP BCI answer seconds late). ``info`` is what the
    expert wants recorded about the decision (a BCI: the intended and the decoded target);
    it must be JSON-serializable."""

    action: np.ndarray
    latency_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


class Expert(abc.ABC):
    """``act(observation) -> ExpertAnswer``. May block until the expert has decided; the
    runner measures the wall time it waited and records ``latency_s`` as the step's
    ``expert_latency_s``. ``act`` may return None to decline the turn (a teleoperator handing
    back control while a take-over turn waits): the policy acts at that step instead.

    ``kind`` is recorded as the expert kind ("scripted", "keyboard", "web", "bci") and
    ``operator_id`` as the operator. ``asynchronous`` is True for an `AsyncExpert`.
    """

    kind: str = "expert"
    operator_id: str = ""
    asynchronous: bool = False

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        """Start of an episode."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> ExpertAnswer | None: ...

    def close(self) -> None:
        """Free resources."""


class AsyncExpert(Expert):
    """An expert whose decision arrives later than it is asked for.

    ``request(observation)`` starts a decision on that observation and returns at once;
    ``poll()`` returns the decision once it has arrived (and forgets it), else None, without
    blocking; ``wait(timeout)`` blocks for it; ``cancel()`` drops a pending decision. One
    decision is pending at most: a user attends one stimulus at a time.

    The answer's ``latency_s`` is the wall time from the request to the decision. ``act``
    (request, then wait) keeps the synchronous interface usable, blocking for the whole
    latency.
    """

    asynchronous = True

    @abc.abstractmethod
    def request(self, observation: Observation) -> None:
        """Start a decision on ``observation``; `RuntimeError` while one is pending."""

    @abc.abstractmethod
    def poll(self) -> ExpertAnswer | None:
        """The pending decision if it has arrived (it is then no longer pending), else None."""

    @abc.abstractmethod
    def wait(self, timeout: float | None = None) -> ExpertAnswer | None:
        """Block until the pending decision arrives (at most ``timeout`` s: None when it has
        not by then, or when nothing is pending)."""

    @abc.abstractmethod
    def cancel(self) -> bool:
        """Drop the pending decision; True when one was pending. When it returns, nothing of
        the dropped decision runs any more (the expert can be reset safely)."""

    @property
    @abc.abstractmethod
    def pending(self) -> bool:
        """Whether a decision has been requested and not yet collected or cancelled."""

    def act(self, observation: Observation) -> ExpertAnswer:
        self.request(observation)
        answer = self.wait()
        if answer is None:  # pragma: no cover - wait() without a timeout returns the answer
            raise RuntimeError(f"{type(self).__name__}: the decision was cancelled")
        return answer


__all__ = ["AsyncExpert", "Expert", "ExpertAnswer"]
