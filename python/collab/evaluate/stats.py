"""Binomial confidence intervals for success rates (no scipy needed).

Wilson's score interval (Wilson 1927): for ``k`` successes in ``n`` trials, ``p = k / n`` and
``z`` the two-sided normal quantile of the confidence (1.959964 for 95%),

    centre    = (p + z^2 / (2n)) / (1 + z^2 / n)
    half-width = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))

so 8/10 gives [0.490, 0.943]. Unlike the normal ("Wald") interval it stays inside [0, 1] and
is not empty at 0/n or n/n (0/10 gives [0, 0.278]), which is what small per-task evaluations
(3-50 episodes) need.
"""

from __future__ import annotations

import math
from statistics import NormalDist


def z_value(confidence: float = 0.95) -> float:
    """The two-sided standard normal quantile: 1.959964 for 0.95."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson's score interval ``(low, high)`` for ``successes`` out of ``trials``;
    ``(0.0, 1.0)`` when there are no trials (nothing is known)."""
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes}/{trials}")
    if trials == 0:
        return 0.0, 1.0
    z = z_value(confidence)
    n = float(trials)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    # exact ends at 0/n and n/n (the formula gives them up to rounding)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


__all__ = ["wilson_interval", "z_value"]
