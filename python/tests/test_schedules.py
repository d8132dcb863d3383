from __future__ import annotations

import re

import pytest

from collab.schedules import ExpertOnly, FixedInterval, PolicyOnly, parse_schedule


def _seq(s, n):
    return "".join("E" if s.actor(k) == "expert" else "P" for k in range(n))


def test_fixed_interval_4_is_ppppe_repeated():
    assert _seq(FixedInterval(4), 23) == "PPPPE" * 4 + "PPP"
    assert FixedInterval(4).name == "fixed-interval:4"


@pytest.mark.parametrize("n", [1, 2, 4, 9])
def test_expert_steps_are_floor_steps_over_n_plus_1(n):
    s = FixedInterval(n)
    for steps in range(0, 501):
        assert sum(s.actor(k) == "expert" for k in range(steps)) == steps // (n + 1)


def test_n0_is_expert_only_and_policy_only_has_no_expert():
    assert _seq(FixedInterval(0), 50) == "E" * 50 == _seq(ExpertOnly(), 50)
    assert _seq(PolicyOnly(), 50) == "P" * 50
    assert not FixedInterval(0).uses_policy and not ExpertOnly().uses_policy and not PolicyOnly().uses_expert


def test_parse_round_trips_names():
    for s in (FixedInterval(0), FixedInterval(4), FixedInterval(12), PolicyOnly(), ExpertOnly()):
        p = parse_schedule(s.name)
        assert type(p) is type(s) and p.name == s.name
    assert parse_schedule(3).name == "fixed-interval:3"
    for bad in ("fixed-interval:-1", "fixed-interval:x", "sometimes", "fixed-interval:"):
        with pytest.raises(ValueError, match=re.escape(f"unknown schedule {bad!r}")):
            parse_schedule(bad)
    with pytest.raises(ValueError, match="integer N >= 0, got -1"):
        FixedInterval(-1)
