"""Accuracy and Wolpaw's information transfer rate (docs/bci.md)."""

from __future__ import annotations

import math

import numpy as np


def accuracy(predicted, intended) -> float:
    """The fraction of decisions equal to the intended targets."""
    p, t = np.asarray(predicted).reshape(-1), np.asarray(intended).reshape(-1)
    if p.shape != t.shape:
        raise ValueError(f"{p.size} predictions for {t.size} intended targets")
    if p.size == 0:
        raise ValueError("no trials")
    return float(np.mean(p == t))


def wolpaw_bits(p: float, n: int) -> float:
    """Bits per selection (Wolpaw et al. 2002) for ``n`` targets at accuracy ``p``:

        B = log2 N + P log2 P + (1 - P) log2((1 - P) / (N - 1))

    with ``0 log2 0 = 0`` (so B = log2 N at P = 1), and B = 0 at or below chance
    (P <= 1/N), where the formula no longer describes a channel that carries information."""
    if int(n) != n or n < 2:
        raise ValueError(f"targets={n}: the ITR needs at least 2 targets")
    if not 0 <= p <= 1:
        raise ValueError(f"accuracy={p}: need 0 <= P <= 1")
    if p <= 1 / n:
        return 0.0
    bits = math.log2(n) + p * math.log2(p)
    if p < 1:
        bits += (1 - p) * math.log2((1 - p) / (n - 1))
    return bits


def itr_bits_per_min(p: float, n: int, decision_time_s: float) -> float:
    """Information transfer rate in bits/min: ``B * 60 / T`` with `wolpaw_bits` B and T the
    time per decision (s): the window plus any gaze-shift time."""
    if not decision_time_s > 0:
        raise ValueError(f"decision time {decision_time_s} s: need > 0 (window + gaze shift)")
    return wolpaw_bits(p, n) * 60.0 / decision_time_s


__all__ = ["accuracy", "itr_bits_per_min", "wolpaw_bits"]
