"""collab.runner: schedules in practice, determinism across worker counts, recordings."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from collab.policies import PolicySpecError
from collab.record import images as I
from collab.record import read_recording
from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner


def _cfg(tmp_path, **kw):
    base = dict(
        env=EnvConfig(image_size=64),
        record=RecordConfig(out=str(tmp_path)),
        seed_set="eval-v1",
        tasks=["reach-v3", "pick-place-v3"],
        episodes_per_task=2,
        schedule="fixed-interval:4",
        policy="noisy-scripted",
        policy_kwargs={"noise_std": 1.0},
        max_steps=150,
    )
    base.update(kw)
    return RunConfig(**base)


def _episodes_by_uid(paths):
    out = {}
    for p in paths:
        rec = read_recording(p)
        assert not rec.truncated, rec.error
        assert rec.profile == "collab.v1"
        for e in rec.episodes:
            out[e.uid] = e
    return out


def test_results_and_recordings_do_not_depend_on_the_worker_count(tmp_path):
    one = Runner(_cfg(tmp_path / "w1", workers=1)).run()
    two = Runner(_cfg(tmp_path / "w2", workers=2)).run()
    assert [r.outcome() for r in one.results] == [r.outcome() for r in two.results]
    assert len(one.recordings) == 1 and one.recordings[0].endswith(".mcap")
    assert sorted(p.rsplit("-", 1)[-1] for p in two.recordings) == ["w0.mcap", "w1.mcap"]
    assert {r.worker for r in two.results} == {0, 1}

    for report in (one, two):
        eps = _episodes_by_uid(report.recordings)
        assert len(eps) == len(report.results) == 4
        for r in report.results:
            e = eps[r.episode_uid]
            assert e.complete and e.start.task == r.task and e.start.schedule == "fixed-interval:4"
            assert e.start.policy == "noisy-scripted@std1-drop0" and e.start.expert_kind == "scripted"
            assert json.loads(e.start.extra_json)["variant"] == r.variant
            assert len(e.steps) == e.end.steps == r.steps
            assert e.end.expert_steps == r.expert_steps == r.steps // 5
            assert "".join("E" if s.actor == "expert" else "P" for s in e.steps) == ("PPPPE" * 100)[: r.steps]
            assert [s.msg.step_index for s in e.steps] == list(range(r.steps))
            assert e.end.success == r.success and e.end.reason == r.reason
            assert e.steps[-1].msg.success == r.success
            # the first frame in the file decodes to exactly the rendered one
            frame = I.decode(e.steps[0].images["main"])
            assert hashlib.sha256(frame.tobytes()).hexdigest() == r.initial_image_sha256
            # expert steps carry the expert kind, policy steps do not
            assert {s.msg.expert_kind for s in e.steps if s.actor == "expert"} == {"scripted"}
            assert {s.msg.expert_kind for s in e.steps if s.actor == "policy"} <= {""}
    # same episode, same content, whichever worker wrote it
    a, b = _episodes_by_uid(one.recordings), _episodes_by_uid(two.recordings)
    for r1, r2 in zip(one.results, two.results, strict=True):
        s1, s2 = a[r1.episode_uid].steps, b[r2.episode_uid].steps
        assert [s.msg.observation_state for s in s1] == [s.msg.observation_state for s in s2]
        assert [s.msg.action for s in s1] == [s.msg.action for s in s2]
        assert [s.images["main"] for s in s1[:5]] == [s.images["main"] for s in s2[:5]]


def test_expert_only_and_policy_only(tmp_path):
    ex = Runner(_cfg(tmp_path, schedule="expert-only", policy=None, tasks=["reach-v3"], episodes_per_task=1)).run()
    (r,) = ex.results
    assert r.success and r.expert_steps == r.steps and r.policy_steps == 0
    (e,) = _episodes_by_uid(ex.recordings).values()
    assert e.start.schedule == "expert-only" and e.start.policy == ""
    po = Runner(_cfg(tmp_path, schedule="policy-only", expert=None, record=RecordConfig(out=None),
                     tasks=["reach-v3"], episodes_per_task=1)).run()
    (r,) = po.results
    assert r.expert_steps == 0 and r.policy_steps == r.steps and po.recordings == []
    n0 = Runner(_cfg(tmp_path, schedule="fixed-interval:0", policy=None, record=RecordConfig(out=None),
                     tasks=["reach-v3"], episodes_per_task=1)).run()
    assert n0.results[0].outcome()[4:9] == ex.results[0].outcome()[4:9]


def test_bad_configs_fail_clearly(tmp_path):
    with pytest.raises(ValueError, match="max_steps"):
        RunConfig(max_steps=501)
    with pytest.raises(ValueError, match="needs a policy"):
        Runner(_cfg(tmp_path, policy=None, episodes_per_task=1, tasks=["reach-v3"])).run()
    with pytest.raises(PolicySpecError, match="unknown policy 'gpt'"):
        Runner(_cfg(tmp_path, policy="gpt", episodes_per_task=1, tasks=["reach-v3"]))


def test_cli_run_json_and_collect(tmp_path, subprocess_env):
    cmd = [sys.executable, "-m", "collab", "run", "--suite", "MT10", "--policy", "noisy-scripted",
           "--expert", "scripted", "--n", "4", "--seed-set", "eval-v1", "--out", str(tmp_path), "--tasks", "reach-v3",
           "--episodes-per-task", "2", "--max-steps", "100", "--json", "--no-progress"]
    out = subprocess.run(cmd, env=subprocess_env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["total"]["episodes"] == 2 and len(d["episodes"]) == 2 and len(d["recordings"]) == 1
    assert d["per_task"]["reach-v3"]["expert_steps"] == sum(e["steps"] // 5 for e in d["episodes"])
    cmd = [sys.executable, "-m", "collab", "collect", "--tasks", "reach-v3", "--episodes-per-task", "1",
           "--out", str(tmp_path / "demos"), "--no-images"]
    out = subprocess.run(cmd, env=subprocess_env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "expert share" in out.stdout and "100.0%" in out.stdout and "recorded:" in out.stdout
    (p,) = (tmp_path / "demos").glob("*.mcap")
    (e,) = read_recording(p).episodes
    assert e.start.schedule == "expert-only" and len(e.start.cameras) == 0 and e.complete
    assert np.isfinite(e.steps[0].state).all()


class ChunkPolicy:
    """Returns a chunk of 3 scripted actions; counts its calls."""

    name = "chunk@1"

    def __init__(self):
        self.calls = 0

    def reset(self, **kw):
        pass

    def act(self, obs):
        from collab.experts.scripted import scripted_action

        self.calls += 1
        return np.stack([scripted_action(obs.task, obs.sim_state)] * 3)


def test_action_chunks_and_a_slow_expert(tmp_path):
    policy = ChunkPolicy()
    cfg = _cfg(tmp_path, env=EnvConfig(render=False), tasks=["reach-v3"], episodes_per_task=1, max_steps=50,
               stop_on_success=False, policy=lambda: policy, expert_kwargs={"latency_s": 0.01, "sleep": True})
    rep = Runner(cfg).run()
    (r,) = rep.results
    assert r.steps == 50 and r.expert_steps == 10
    # per PPPPE cycle: a call at step 0 (plays 0-2) and at step 3 (rest dropped by the expert step)
    assert policy.calls == 20
    assert r.expert_wait_s >= 10 * 0.01
    (e,) = _episodes_by_uid(rep.recordings).values()
    assert {round(s.msg.expert_latency_s, 4) for s in e.steps if s.actor == "expert"} == {0.01}
    assert e.start.policy == "chunk@1" and len(e.start.cameras) == 0


class CrashingPolicy:
    """Scripted actions until it raises: at call ``crash_at_call`` of episode ``crash_in_episode``
    (1-based, counted by resets)."""

    name = "crashing@1"

    def __init__(self, crash_in_episode: int, crash_at_call: int):
        self.crash_in_episode, self.crash_at_call = crash_in_episode, crash_at_call
        self.episode = self.calls = 0

    def reset(self, **kw):
        self.episode += 1
        self.calls = 0

    def act(self, obs):
        from collab.experts.scripted import scripted_action

        self.calls += 1
        if self.episode == self.crash_in_episode and self.calls == self.crash_at_call:
            raise RuntimeError(f"policy crashed at call {self.calls}")
        return scripted_action(obs.task, obs.sim_state)


def _crash_cfg(tmp_path, policy, episodes):
    return _cfg(tmp_path, env=EnvConfig(image_size=64), record=RecordConfig(out=str(tmp_path), session="crash"),
                tasks=["reach-v3"], episodes_per_task=episodes, schedule="policy-only", policy=lambda: policy,
                expert=None, stop_on_success=False, max_steps=150)


def test_an_abort_after_a_success_records_the_success(tmp_path):
    """stop_on_success=False, a success, then the policy raises: the episode ends with
    success=True (the steps' value), which the Rust reader requires."""
    from collab import _core

    policy = CrashingPolicy(crash_in_episode=1, crash_at_call=100)
    with pytest.raises(RuntimeError, match="policy crashed at call 100"):
        Runner(_crash_cfg(tmp_path, policy, episodes=1)).run()
    path = tmp_path / "crash.mcap"
    (e,) = read_recording(path).episodes
    assert len(e.steps) == 99 and any(s.msg.success for s in e.steps)  # it did succeed before the abort
    assert (e.end.success, e.end.reason, e.end.steps) == (True, "aborted: RuntimeError", 99)
    (ep,) = _core.read_recording(path)["episodes"]  # accepted: no success_mismatch
    assert (ep["uid"], ep["steps"], ep["success"], ep["end_reason"]) == (e.uid, 99, True, "aborted: RuntimeError")


def test_an_abort_before_the_first_step_leaves_the_session_valid(tmp_path):
    """The second episode's policy raises before its first step: that episode is dropped (an
    episode without steps is refused at ingest), the first one stays readable."""
    from collab import _core

    policy = CrashingPolicy(crash_in_episode=2, crash_at_call=1)
    done = []
    with pytest.raises(RuntimeError, match="policy crashed at call 1"):
        Runner(_crash_cfg(tmp_path, policy, episodes=2)).run(on_result=done.append)
    (first,) = done
    summary = _core.read_recording(tmp_path / "crash.mcap")
    assert summary["truncated"] is None
    assert [(e["uid"], e["steps"], e["success"]) for e in summary["episodes"]] == [
        (first.episode_uid, first.steps, first.success)
    ]
    assert [e.uid for e in read_recording(tmp_path / "crash.mcap").episodes] == [first.episode_uid]


# ------------------------------------------------------------------ hooks for live experts
class _HookExpert:
    """A synchronous expert that declines its turns from ``decline_from`` on and ends the
    episode (`EndEpisode`) at its ``end_at``-th turn."""

    kind, operator_id, asynchronous = "hook", "tester", False

    def __init__(self, *, decline_from: int = 10**9, end_at: int = 10**9) -> None:
        self.turns = 0
        self.decline_from, self.end_at = decline_from, end_at

    def reset(self, **kw):
        self.turns = 0

    def act(self, observation):
        from collab.experts import ExpertAnswer
        from collab.runner import EndEpisode

        self.turns += 1
        if self.turns >= self.end_at:
            raise EndEpisode("abandoned")
        if self.turns >= self.decline_from:
            return None
        return ExpertAnswer(action=np.array([0.0, 0.0, 1.0, -1.0], dtype=np.float32), latency_s=0.25)

    def close(self):
        pass


def _hook_run(tmp_path, expert, observer=None, **kw):
    from collab.envs import suite_for
    from collab.runner import EpisodeWorker

    cfg = _cfg(tmp_path, tasks=["reach-v3"], episodes_per_task=1, expert=lambda: expert, max_steps=30,
               stop_on_success=False, **kw)
    (spec,) = Runner(cfg).episodes()
    variant = suite_for(cfg.seed_set, "MT10").variant(spec.task, spec.variant)
    w = EpisodeWorker(cfg, recording_path=str(tmp_path / "hook.mcap"))
    try:
        return w.run_episode(spec, variant, observer=observer)
    finally:
        w.close()


def test_an_end_episode_raised_by_the_expert_keeps_the_steps_with_its_reason(tmp_path):
    from collab import _core

    r = _hook_run(tmp_path, _HookExpert(end_at=3), record=RecordConfig(out=str(tmp_path), round=2))
    assert (r.reason, r.steps, r.expert_steps) == ("abandoned", 14, 2)  # PPPPE PPPPE PPPP, then the 3rd turn ends it
    (ep,) = _core.read_recording(tmp_path / "hook.mcap")["episodes"]
    assert (ep["steps"], ep["expert_steps"], ep["end_reason"]) == (14, 2, "abandoned")
    rec = read_recording(tmp_path / "hook.mcap")
    (e,) = rec.episodes
    assert json.loads(e.start.extra_json)["round"] == 2 and rec.metadata["collab"]["round"] == "2"
    assert [s.msg.expert_latency_s for s in e.steps if s.actor == "expert"] == [0.25, 0.25]


def test_a_declined_turn_is_a_policy_step_and_an_observer_sees_every_step(tmp_path):
    from collab.runner import EpisodeObserver

    class Seen(EpisodeObserver):
        def __init__(self):
            self.started, self.steps, self.ending = None, [], None

        def episode_started(self, spec, uid, env, obs):
            self.started = (uid, obs.step)

        def step_done(self, k, actor, action, result):
            self.steps.append((k, actor))

        def episode_ending(self, reason):
            self.ending = reason

    seen = Seen()
    r = _hook_run(tmp_path, _HookExpert(decline_from=2), observer=seen)
    assert (r.steps, r.expert_steps, r.reason) == (30, 1, "max_steps")  # only the first turn was taken
    (e,) = read_recording(tmp_path / "hook.mcap").episodes
    assert [s.actor for s in e.steps] == ["expert" if k == 4 else "policy" for k in range(30)]
    assert seen.started == (r.episode_uid, 0) and seen.ending == "max_steps"
    assert seen.steps == [(k, "expert" if k == 4 else "policy") for k in range(30)]
