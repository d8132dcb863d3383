"""Per-actor sample weights (numpy only): Sirius-style re-weighting of expert frames."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

ACTOR_CODES = {"policy": 0, "expert": 1}
"""The `actor` column's codes."""


def _codes(weights: Mapping[str | int, float]) -> dict[int, float]:
    out: dict[int, float] = {}
    for k, w in weights.items():
        code = ACTOR_CODES.get(k) if isinstance(k, str) else int(k)
        if code is None:
            raise ValueError(f"actor weights: unknown actor {k!r} (expected 'policy', 'expert', 0 or 1)")
        w = float(w)
        if not np.isfinite(w) or w < 0:
            raise ValueError(f"actor weights: weight of {k!r} is {w}; weights must be finite and >= 0")
        out[code] = w
    return out


def actor_sample_weights(actors: np.ndarray, weights: Mapping[str | int, float]) -> np.ndarray:
    """float64 weight of every frame: ``weights[actor]`` (actors missing from ``weights``
    weigh 1). ``actors`` holds the `actor` codes (0 policy, 1 expert). Raises ValueError for
    an unknown actor name, a negative or non-finite weight, or weights that are all zero."""
    actors = np.asarray(actors, dtype=np.int64)
    codes = _codes(weights)
    out = np.ones(actors.shape, dtype=np.float64)
    for code, w in codes.items():
        out[actors == code] = w
    if out.size and out.sum() <= 0:
        raise ValueError(f"actor weights {dict(weights)}: every selected frame has weight 0")
    return out


def expected_actor_share(actors: np.ndarray, weights: Mapping[str | int, float], actor: str | int) -> float:
    """The share of draws that land on frames of ``actor`` when sampling with these weights."""
    w = actor_sample_weights(actors, weights)
    code = ACTOR_CODES[actor] if isinstance(actor, str) else int(actor)
    return float(w[np.asarray(actors) == code].sum() / w.sum())
