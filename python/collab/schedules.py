"""Who acts at each control step.

- ``FixedInterval(N)``: the paper's schedule: N policy steps, then 1 expert step, repeated
  (step k is the expert's iff ``k % (N + 1) == N``). N=4 gives PPPPE PPPPE ..., the expert
  taking floor(steps / 5) of the steps; N=0 is the expert alone.
- ``PolicyOnly()``: the policy alone (evaluation).
- ``ExpertOnly()``: the expert alone (demonstrations); same actors as ``FixedInterval(0)``.

A schedule's ``name`` is what recordings store: "fixed-interval:N", "policy-only",
"expert-only"; `parse_schedule` turns it back into a schedule.
"""

from __future__ import annotations

import abc

POLICY = "policy"
EXPERT = "expert"


class Schedule(abc.ABC):
    name: str = ""

    def reset(self) -> None:
        """Start of an episode (for schedules with state)."""

    @abc.abstractmethod
    def actor(self, step: int) -> str:
        """``"policy"`` or ``"expert"`` for control step ``step`` (0-based)."""

    @property
    def uses_policy(self) -> bool:
        return True

    @property
    def uses_expert(self) -> bool:
        return True

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}>"


class FixedInterval(Schedule):
    def __init__(self, n: int) -> None:
        if int(n) != n or n < 0:
            raise ValueError(f"FixedInterval needs an integer N >= 0, got {n!r}")
        self.n = int(n)
        self.name = f"fixed-interval:{self.n}"

    def actor(self, step: int) -> str:
        return EXPERT if step % (self.n + 1) == self.n else POLICY

    @property
    def uses_policy(self) -> bool:
        return self.n > 0


class PolicyOnly(Schedule):
    name = "policy-only"

    def actor(self, step: int) -> str:
        return POLICY

    @property
    def uses_expert(self) -> bool:
        return False


class ExpertOnly(Schedule):
    name = "expert-only"

    def actor(self, step: int) -> str:
        return EXPERT

    @property
    def uses_policy(self) -> bool:
        return False


def parse_schedule(spec: str | int | Schedule) -> Schedule:
    """"fixed-interval:4" | "policy-only" | "expert-only" | an int N | a Schedule."""
    if isinstance(spec, Schedule):
        return spec
    if isinstance(spec, int):
        return FixedInterval(spec)
    s = spec.strip()
    if s == "policy-only":
        return PolicyOnly()
    if s == "expert-only":
        return ExpertOnly()
    if s.startswith("fixed-interval:"):
        tail = s.split(":", 1)[1]
        if tail.isdigit():
            return FixedInterval(int(tail))
    raise ValueError(f"unknown schedule {spec!r} (fixed-interval:N, policy-only, expert-only)")


__all__ = ["EXPERT", "POLICY", "ExpertOnly", "FixedInterval", "PolicyOnly", "Schedule", "parse_schedule"]
