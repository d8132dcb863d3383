"""`EpisodePlan`: hands out episodes to operator sessions, each once.

Episodes are taken variant-major (variant 0 of every task, then variant 1, ...), so a
session with a few episodes still sees several tasks, and two sessions never get the same
task variant until the seed set is used up; then the plan starts over with the next salt
(new policy noise, same variants)."""

from __future__ import annotations

import threading

from ...envs.suites import EpisodeSpec, episodes


class EpisodePlan:
    def __init__(self, seed_set: str, suite: str, tasks: list[str] | None = None, salt: int = 0) -> None:
        self.seed_set, self.suite, self.tasks, self.salt = seed_set, suite, tasks, salt
        self._lock = threading.Lock()
        self._round = 0
        self._order = self._specs(salt)
        self._next = 0

    def _specs(self, salt: int) -> list[EpisodeSpec]:
        specs = episodes(self.seed_set, self.suite, tasks=self.tasks, salt=salt)
        return sorted(specs, key=lambda s: (s.variant, s.index))

    def take(self) -> EpisodeSpec:
        with self._lock:
            if self._next >= len(self._order):
                self._round += 1
                self._order, self._next = self._specs(self.salt + self._round), 0
            spec = self._order[self._next]
            self._next += 1
            return spec


__all__ = ["EpisodePlan"]
