"""`TakeOverSchedule`: fixed-interval:N, plus a person who may take over.

Without take-over it gives the actors of `FixedInterval(N)` (N policy steps, then one
expert step). While take-over is on, every step is the expert's. When the person hands back,
the count starts again: the policy plays N steps, then the person's turn comes, as after any
expert step. A take-over turn the person hands back before answering is *declined*
(`declined`): the policy acts at that step, and it counts as the first of its N.

``take_over`` is set from the server's threads and read by the episode's; a plain bool
attribute is enough (the episode reads it once per step)."""

from __future__ import annotations

from ...schedules import EXPERT, POLICY, Schedule


class TakeOverSchedule(Schedule):
    def __init__(self, n: int) -> None:
        if int(n) != n or n < 0:
            raise ValueError(f"TakeOverSchedule needs an integer N >= 0, got {n!r}")
        self.n = int(n)
        # The recorded schedule is the plan the steps follow when nobody takes over; take-over
        # stretches are expert steps outside it (docs/teleop.md, "What is recorded").
        self.name = f"fixed-interval:{self.n}"
        self.take_over = False
        self.since = 0  # policy steps since the last expert step
        self.last_was_take_over = False

    def reset(self) -> None:
        self.take_over = False
        self.since = 0
        self.last_was_take_over = False

    def actor(self, step: int) -> str:
        if self.take_over and self.n > 0:
            self.since, self.last_was_take_over = 0, True
            return EXPERT
        self.last_was_take_over = False
        if self.since >= self.n:
            self.since = 0
            return EXPERT
        self.since += 1
        return POLICY

    def declined(self) -> None:
        """The take-over turn just asked for was handed back: the policy acts at that step."""
        self.since, self.last_was_take_over = 1, False

    def policy_steps_until_turn(self) -> int:
        """Policy steps still to come before the person's next turn (0 under take-over)."""
        return 0 if self.take_over and self.n > 0 else max(0, self.n - self.since)

    @property
    def uses_policy(self) -> bool:
        return self.n > 0


__all__ = ["TakeOverSchedule"]
