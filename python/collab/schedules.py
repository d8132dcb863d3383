"""Who acts at each control step.

- ``FixedInterval(N)``: the paper's schedule: N policy steps, then 1 expert step, repeated
  (step k is the expert's iff ``k % (N + 1) == N``). N=4 gives PPPPE PPPPE ..., the expert
  taking floor(steps / 5) of the steps; N=0 is the expert alone.
- ``PolicyOnly()``: the policy alone (evaluation).
- ``ExpertOnly()``: the expert alone (demonstrations); same actors as ``FixedInterval(0)``.
- ``AdaptiveHandoff(SHARE)``: the expert takes about SHARE of the steps, the ones where the
  policy is least sure of itself (``policy.uncertainty(observation)``, ThriftyDAgger /
  Sirius style): the threshold is a running quantile of the episode's uncertainty at a
  level tuned online (Robbins-Monro) to the target share, and a credit band keeps the
  expert's step count within ``slack`` steps of SHARE x steps at every step of every
  episode (docs/schedules.md, "adaptive").

A schedule's ``name`` is what recordings store: "fixed-interval:N", "policy-only",
"expert-only", "adaptive:SHARE"; `parse_schedule` turns it back into a schedule.

Schedules that decide from the policy's uncertainty say so with ``needs_uncertainty``; the
runner then asks the policy for it at every step and calls ``actor(step, uncertainty=u)``.
The others are called as ``actor(step)``.
"""

from __future__ import annotations

import abc
import bisect
import math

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

    @property
    def needs_uncertainty(self) -> bool:
        """True when `actor` decides from the policy's uncertainty at the step: the runner
        then calls ``policy.uncertainty(observation)`` before each step and passes it as
        ``actor(step, uncertainty=u)``; it refuses a policy without one."""
        return False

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


class AdaptiveHandoff(Schedule):
    """The expert acts where the policy is least sure: about ``target_share`` (rho) of the
    steps of every episode.

    At step k the runner passes the policy's uncertainty ``u_k``. Let ``b_k = rho * (k + 1)
    - E_k`` (E_k: expert steps before step k): how many steps the expert is behind its share
    once step k is counted. The step is the expert's when

    - ``b_k > slack`` (forced: the policy acting would leave the expert more than ``slack``
      steps behind), or
    - ``b_k - 1 >= -slack`` (the expert acting leaves it at most ``slack`` steps ahead) and
      ``r_k > level_k``: ``r_k`` is the rank of ``u_k`` among the episode's earlier
      uncertainties (the empirical CDF, ties counted half: the fraction of them below
      ``u_k``; the last ``window`` of them, or all when ``window`` is None; no hand-off on
      rank before ``ceil(1 / rho)`` of them, the warm-up) and

          level_k = 1 - rho - gain * b_k,   gain = rho / slack.

    ``u_k`` above the level-``level_k`` quantile of the past: the threshold (`threshold`)
    is the episode's running quantile at a level tuned online to the target share. Since
    ``b_{k+1} - b_k = rho - [expert at k]``, the level follows the Robbins-Monro update
    ``level <- level + gain * ([expert] - rho)`` from ``1 - rho``: the level rises while the
    expert takes more than its share, falls while it takes less (``1 - 2 rho`` when
    ``slack`` behind, 1 (nothing) when ``slack`` ahead). Without this feedback a fixed
    ``1 - rho`` level hands over the right share on average, but its credit does a random
    walk against the band and loses spikes there.

    Why ranks: a quantile needs no gain and no scale for ``u``, so the one rule serves an
    entropy in [0, 1] and a spread in action units (any increasing transform of ``u`` gives
    the same hand-offs). Why the band: ``|E - rho * steps| <= slack`` after every step,
    so every episode of T steps has a realised share within ``slack / T`` of the target
    (+-2 points at T = 150 with slack 3) whatever the uncertainty does, and the expert may
    still bunch a few steps where the policy is unsure. Why per episode: all state resets
    with `reset`, so an episode's hand-offs depend on its own uncertainties only, and results
    do not depend on workers or episode order.
    """

    def __init__(self, target_share: float, *, window: int | None = None, slack: float = 3.0) -> None:
        try:
            share = float(target_share)
        except (TypeError, ValueError):
            raise ValueError(f"AdaptiveHandoff needs a share 0 < SHARE < 1, got {target_share!r}") from None
        if not 0.0 < share < 1.0:
            raise ValueError(f"AdaptiveHandoff needs a share 0 < SHARE < 1, got {target_share!r}")
        if window is not None and (int(window) != window or window < 2):
            raise ValueError(
                f"AdaptiveHandoff window must be an integer >= 2 (or None: the whole episode), got {window!r}"
            )
        if not (math.isfinite(float(slack)) and slack >= 1.0):
            raise ValueError(f"AdaptiveHandoff slack must be >= 1 step, got {slack!r}")
        self.target_share = share
        self.window = None if window is None else int(window)
        self.slack = float(slack)
        self.gain = share / self.slack
        self.warmup = math.ceil(1.0 / share - 1e-9)
        opts = ([f"window={self.window}"] if self.window is not None else []) + (
            [f"slack={self.slack:g}"] if self.slack != 3.0 else []
        )
        self.name = ",".join([f"adaptive:{share!r}", *opts])
        self.reset()

    def reset(self) -> None:
        self.steps = 0  # steps decided this episode
        self.expert_steps = 0
        self._sorted: list[float] = []  # the window's uncertainties, sorted
        self._recent: list[float] = []  # the same, in step order (for the window)
        self.level = 1.0 - self.target_share  # the last step's level
        self.threshold = math.inf  # the last step's threshold: the past's quantile at `level`

    @property
    def needs_uncertainty(self) -> bool:
        return True

    def rank(self, u: float) -> float:
        """The fraction of the (windowed) past uncertainties below ``u``, ties counted half."""
        xs = self._sorted
        lo, hi = bisect.bisect_left(xs, u), bisect.bisect_right(xs, u)
        return (lo + 0.5 * (hi - lo)) / len(xs)

    def quantile(self, level: float) -> float:
        """The past's empirical quantile at ``level`` (numpy's "linear"; +inf in the warm-up,
        or past level 1)."""
        xs = self._sorted
        if len(xs) < self.warmup or level >= 1.0:
            return math.inf
        pos = max(0.0, level) * (len(xs) - 1)
        lo = int(math.floor(pos))
        hi = min(lo + 1, len(xs) - 1)
        return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)

    def actor(self, step: int, uncertainty: float | None = None) -> str:
        """The actor of the episode's next step (steps are counted here: call it once per
        step, in order, after `reset`); ``uncertainty`` is the policy's at this step."""
        if uncertainty is None:
            raise ValueError(
                f"schedule {self.name} decides from the policy's uncertainty: call actor(step, uncertainty=u)"
            )
        u = float(uncertainty)
        if not math.isfinite(u):
            raise ValueError(
                f"schedule {self.name}: the uncertainty at step {step} is {uncertainty!r}, not a finite number"
            )
        eps = 1e-9  # rho * (k + 1) in floating point
        behind = self.target_share * (self.steps + 1) - self.expert_steps
        self.level = level = 1.0 - self.target_share - self.gain * behind
        self.threshold = self.quantile(level)
        warm = len(self._sorted) >= self.warmup
        if behind > self.slack + eps:
            who = EXPERT
        elif behind - 1.0 >= -self.slack - eps and warm and self.rank(u) > level:
            who = EXPERT
        else:
            who = POLICY
        self.steps += 1
        self.expert_steps += who == EXPERT
        bisect.insort(self._sorted, u)
        if self.window is not None:
            self._recent.append(u)
            if len(self._recent) > self.window:
                old = self._recent.pop(0)
                del self._sorted[bisect.bisect_left(self._sorted, old)]
        return who


def _parse_adaptive(s: str) -> AdaptiveHandoff:
    """``adaptive:SHARE[,window=W][,slack=S]`` (raises ValueError saying what is wrong)."""
    head, *opts = s.split(",")
    tail = head.split(":", 1)[1].strip()
    try:
        share = float(tail)
    except ValueError:
        share = math.nan
    if not 0.0 < share < 1.0:
        raise ValueError(
            f"schedule {s!r}: adaptive:SHARE needs a number 0 < SHARE < 1 (the expert's share of the steps, "
            f"e.g. adaptive:0.2), got {tail!r}"
        )
    kw: dict = {}
    for o in opts:
        key, _, value = o.partition("=")
        key = key.strip()
        try:
            if key == "window":
                kw["window"] = int(value)
            elif key == "slack":
                kw["slack"] = float(value)
            else:
                raise ValueError
        except ValueError:
            raise ValueError(
                f"schedule {s!r}: unknown adaptive option {o!r} (adaptive:SHARE[,window=W][,slack=S])"
            ) from None
    return AdaptiveHandoff(share, **kw)


def parse_schedule(spec: str | int | Schedule) -> Schedule:
    """"fixed-interval:4" | "policy-only" | "expert-only" | "adaptive:0.2" | an int N | a Schedule."""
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
    if s.startswith("adaptive:"):
        return _parse_adaptive(s)
    raise ValueError(f"unknown schedule {spec!r} (fixed-interval:N, policy-only, expert-only, adaptive:SHARE)")


__all__ = [
    "EXPERT",
    "POLICY",
    "AdaptiveHandoff",
    "ExpertOnly",
    "FixedInterval",
    "PolicyOnly",
    "Schedule",
    "parse_schedule",
]
