"""collab.envs: MetaWorld tasks, seed sets, the paper's camera, determinism."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from collab.envs import (
    INSTRUCTIONS,
    SEED_SETS,
    MetaWorldEnv,
    episode_seed,
    episodes,
    load_suite,
    suite_task_names,
)

# sha256 over the variants' random vectors; if these change, metaworld (or numpy's legacy
# RNG) changed the episodes behind our seed sets: publish new seed sets, never edit these.
GOLDEN = {
    ("MT10", "eval-v1"): "445b11a4ee24ababdfb651feaa25c02e138efc397d65846367d29adb50c4a9b9",
    ("MT10", "train-v1"): "673754dd356491b63cebf38dbdd549ba64e4742fc5e4c413a87f692b638ac8b5",
}


def test_instructions_cover_mt50_and_seed_sets_are_disjoint():
    names = suite_task_names("MT50")
    assert len(names) == 50 and set(INSTRUCTIONS) == set(names)
    assert set(suite_task_names("MT10")) <= set(names)
    assert INSTRUCTIONS["pick-place-v3"] == "pick up the puck and place it at the goal"
    assert all(s and s == s.strip() and s[0].islower() for s in INSTRUCTIONS.values())
    assert SEED_SETS["eval-v1"].benchmark_seed != SEED_SETS["train-v1"].benchmark_seed


def test_episode_lists_are_deterministic():
    a = episodes("eval-v1", "MT10", episodes_per_task=3)
    assert len(a) == 30 and [e.index for e in a] == list(range(30))
    assert [(e.task, e.variant) for e in a[:4]] == [("reach-v3", 0), ("reach-v3", 1), ("reach-v3", 2), ("push-v3", 0)]
    assert a == episodes("eval-v1", "MT10", episodes_per_task=3)
    assert a[5].seed == episode_seed("MT10", "eval-v1", a[5].task, a[5].variant)
    assert len({e.seed for e in episodes("eval-v1", "MT50")}) == 2500
    b = episodes("eval-v1", "MT10", tasks=["push-v3"], episodes_per_task=2, salt=1)
    assert [e.variant for e in b] == [0, 1] and b[0].seed != a[3].seed
    with pytest.raises(ValueError, match=r"tasks not in MT10: \['assembly-v3'\]"):
        episodes("eval-v1", "MT10", tasks=["assembly-v3"])


@pytest.mark.parametrize("seed_set", ["eval-v1", "train-v1"])
def test_seed_sets_match_their_golden_fingerprints(seed_set):
    suite = load_suite("MT10", SEED_SETS[seed_set].benchmark_seed, disk_cache=False)
    assert suite.fingerprint() == GOLDEN[("MT10", seed_set)]


def _digest(obs) -> str:
    h = hashlib.sha256(np.ascontiguousarray(obs.state).tobytes())
    for k in sorted(obs.images):
        h.update(obs.images[k].tobytes())
    return h.hexdigest()


TASKS = ["pick-place-v3", "door-open-v3"]


def test_initial_observations_and_images_are_byte_identical(mt10_eval):
    first = {}
    for t in TASKS:  # each variant's first frame on a fresh env
        for v in (0, 1):
            with MetaWorldEnv(t) as env:
                first[(t, v)] = _digest(env.reset(mt10_eval.variant(t, v)))
    from collab.experts.scripted import scripted_action

    for t in (*TASKS, "push-v3"):  # one env, reused: each reset follows an episode on the other variant
        with MetaWorldEnv(t) as env:
            for v in (1, 0, 1):
                obs = env.reset(mt10_eval.variant(t, v))
                if (t, v) not in first:
                    with MetaWorldEnv(t) as fresh:
                        first[(t, v)] = _digest(fresh.reset(mt10_eval.variant(t, v)))
                assert _digest(obs) == first[(t, v)], (t, v)
                for _ in range(80):  # the scripted expert moves the objects (and the sites MetaWorld places)
                    res = env.step(scripted_action(t, obs.sim_state))
                    obs = res.observation
                    if res.success:
                        break
    assert first[(TASKS[0], 0)] != first[(TASKS[0], 1)]


CHILD = rf"""
import hashlib, json, numpy as np
from collab.envs import MetaWorldEnv, load_suite, get_seed_set
suite = load_suite("MT10", get_seed_set("eval-v1").benchmark_seed, disk_cache=False)
out = {{}}
for t in {TASKS!r}:
    with MetaWorldEnv(t) as env:
        for v in (0, 1):
            o = env.reset(suite.variant(t, v))
            h = hashlib.sha256(np.ascontiguousarray(o.state).tobytes())
            for k in sorted(o.images):
                h.update(o.images[k].tobytes())
            out[t + "/" + str(v)] = h.hexdigest()
print(json.dumps(out))
"""


def test_initial_observations_identical_in_a_fresh_process(mt10_eval, subprocess_env):
    """Another process builds MT10 itself (no disk cache) and renders the same bytes."""
    mine = {}
    for t in TASKS:
        with MetaWorldEnv(t) as env:
            for v in (0, 1):
                mine[f"{t}/{v}"] = _digest(env.reset(mt10_eval.variant(t, v)))
    out = subprocess.run([sys.executable, "-c", CHILD], env=subprocess_env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == mine


def test_camera_sizes_state_modes_and_step_limit(mt10_eval):
    v = mt10_eval.variant("reach-v3", 0)
    with MetaWorldEnv("reach-v3", image_size=(96, 72), state="proprio") as env:
        o = env.reset(v)
        assert o.images["main"].shape == (72, 96, 3) and o.images["main"].dtype == np.uint8
        assert o.state.shape == (4,) and np.array_equal(o.state, o.sim_state[:4])
        assert o.images["main"].std() > 5  # not a blank frame
        assert env.state_names == ["hand_x", "hand_y", "hand_z", "gripper"]
    with MetaWorldEnv("reach-v3", render=False) as env:
        o = env.reset(v)
        assert o.images == {} and o.state.shape == (39,) and len(env.state_names) == 39
        for _ in range(500):
            r = env.step(np.zeros(4))
        assert r.truncated and env.steps == 500
        with pytest.raises(RuntimeError, match="500"):
            env.step(np.zeros(4))
        assert env.reset(v).step == 0
    with pytest.raises(ValueError, match="state must be one of .*'joints'"):
        MetaWorldEnv("reach-v3", state="joints")
