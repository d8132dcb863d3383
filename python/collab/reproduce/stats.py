"""Paired comparisons of two evaluations on the same episodes.

`paired_difference`: the difference of two success rates measured on the same episodes
(pairs by task, variant and seed), with Newcombe's hybrid score interval for paired
proportions (Newcombe 1998, method 10): from the 2x2 table of pairs, both successes ``a``,
only the first ``b``, only the second ``c``, neither ``d`` (n pairs), ``p1 = (a+b)/n``,
``p2 = (a+c)/n``, ``(l_i, u_i)`` Wilson's interval of each and ``phi`` the table's
correlation, the interval of ``p1 - p2`` is

    [ (p1-p2) - sqrt((p1-l1)^2 - 2 phi (p1-l1)(u2-p2) + (u2-p2)^2),
      (p1-p2) + sqrt((u1-p1)^2 - 2 phi (u1-p1)(p2-l2) + (p2-l2)^2) ]

It stays inside [-1, 1] and, unlike the Wald interval, is not empty when the discordant pairs
are few. McNemar's exact two-sided p-value (binomial on the ``b + c`` discordant pairs) comes
with it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from ..evaluate.stats import wilson_interval


def pair_by_episode(
    first: Sequence[Mapping[str, Any]], second: Sequence[Mapping[str, Any]]
) -> list[tuple[Mapping[str, Any], Mapping[str, Any]]]:
    """The episodes both lists hold, paired by ``(task, variant, seed)``, in ``first``'s order."""
    from ..evaluate.report import episode_key

    other = {episode_key(e): e for e in second}
    return [(e, other[episode_key(e)]) for e in first if episode_key(e) in other]


def mcnemar_exact_p(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def paired_difference(
    first: Sequence[Mapping[str, Any]], second: Sequence[Mapping[str, Any]], confidence: float = 0.95
) -> dict[str, Any]:
    """``success(first) - success(second)`` over the episodes both hold: the difference, its
    Newcombe interval, McNemar's p and the 2x2 counts."""
    pairs = pair_by_episode(first, second)
    n = len(pairs)
    a = sum(bool(x["success"]) and bool(y["success"]) for x, y in pairs)
    b = sum(bool(x["success"]) and not bool(y["success"]) for x, y in pairs)
    c = sum(not bool(x["success"]) and bool(y["success"]) for x, y in pairs)
    d = n - a - b - c
    if n == 0:
        return {
            "pairs": 0,
            "difference": float("nan"),
            "ci95": [float("nan"), float("nan")],
            "p_mcnemar": 1.0,
            "both": 0,
            "first_only": 0,
            "second_only": 0,
            "neither": 0,
        }
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson_interval(a + b, n, confidence)
    l2, u2 = wilson_interval(a + c, n, confidence)
    den = (a + b) * (c + d) * (a + c) * (b + d)
    phi = (a * d - b * c) / math.sqrt(den) if den > 0 else 0.0
    diff = p1 - p2
    lo = diff - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    hi = diff + math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return {
        "pairs": n,
        "difference": diff,
        "ci95": [max(-1.0, lo), min(1.0, hi)],
        "p_mcnemar": mcnemar_exact_p(b, c),
        "both": a,
        "first_only": b,
        "second_only": c,
        "neither": d,
    }


def monotone_within_intervals(points: Sequence[tuple[int, float, float, float]]) -> dict[str, Any]:
    """``points``: ``(N, rate, low, high)``. Success should not fall as N falls: a violation
    is a pair ``N_big > N_small`` whose intervals do not overlap with the smaller N below.
    Also the point-estimate drops (smaller N, lower rate) however small."""
    pts = sorted(points, key=lambda p: -p[0])
    violations, drops = [], []
    for i, (n_big, r_big, lo_big, _hi_big) in enumerate(pts):
        for n_small, r_small, _lo_small, hi_small in pts[i + 1 :]:
            if hi_small < lo_big:
                violations.append([n_big, n_small])
            if r_small < r_big:
                drops.append([n_big, n_small])
    return {"monotone_within_intervals": not violations, "violations": violations, "point_drops": drops}


__all__ = ["mcnemar_exact_p", "monotone_within_intervals", "pair_by_episode", "paired_difference"]
