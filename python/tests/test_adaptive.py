"""Adaptive hand-off (`collab.schedules.AdaptiveHandoff`, ``adaptive:SHARE``): the expert takes
the steps where the policy is least sure, about SHARE of them in every episode.

The schedule alone on synthetic uncertainty streams; the VLA policies' `uncertainty` (it
leaves `act` untouched); the runner hook on real MetaWorld episodes with a test policy whose
uncertainty spikes at known steps and with a tiny random-init VLA checkpoint written here
(CI has no bench/out; the bench checkpoints are used only when present).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from collab.envs.instructions import instruction_for
from collab.policies import Policy, PolicySpecError
from collab.policies.base import supports_uncertainty
from collab.record import read_recording
from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner, apply_policy_env
from collab.schedules import EXPERT, AdaptiveHandoff, FixedInterval, parse_schedule

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")

TASKS = ["reach-v3", "push-v3"]
BENCH = Path(__file__).resolve().parents[2] / "bench" / "out" / "train_mt10" / "runs"


def _decide(sched: AdaptiveHandoff, us) -> np.ndarray:
    sched.reset()
    return np.array([sched.actor(k, uncertainty=float(u)) == EXPERT for k, u in enumerate(us)])


# ------------------------------------------------------------------------------ the schedule alone
@pytest.mark.parametrize("share", [0.1, 0.2, 0.5])
def test_threshold_tracks_the_target_share_on_a_synthetic_stream(share):
    from statistics import NormalDist

    rng = np.random.default_rng(int(share * 100))
    us = rng.lognormal(0.0, 1.0, 3000)
    s = AdaptiveHandoff(share)
    levels, above, experts = [], [], []
    for k, u in enumerate(us):
        experts.append(s.actor(k, uncertainty=u) == EXPERT)
        levels.append(s.level)
        above.append(u > s.threshold)
        # the credit band: never more than `slack` steps from share x steps
        assert abs(sum(experts) - share * (k + 1)) <= s.slack + 1e-9
    e, above = np.array(experts), np.array(above)
    # the Robbins-Monro level settles at 1 - share, and the past's quantile there converges
    # to the distribution's (lognormal: exp(z_{1 - share}))
    assert abs(np.mean(levels[200:]) - (1 - share)) < 0.03
    assert s.quantile(1 - share) == pytest.approx(math.exp(NormalDist().inv_cdf(1 - share)), rel=0.1)
    # the tuned threshold hands over `share` of the steps by itself (hardly any forced step)...
    assert abs(above[200:].mean() - share) < 0.02
    assert (e & above).sum() >= 0.95 * e.sum()
    assert abs(e.mean() - share) < 0.002
    # ... and they are the uncertain ones
    assert us[e].mean() > 3 * us[~e].mean()
    # the band bounds the level: 1 - 2 share (slack behind, + the step's own share) .. 1
    assert 1 - 2 * share - s.gain * share - 1e-9 <= min(levels) and max(levels) <= 1 + 1e-9
    assert min(levels) < 1 - share - 0.5 * share and max(levels) > 1 - share + 0.5 * share  # it does move


@pytest.mark.parametrize("kind", ["iid", "ar1", "trend", "constant"])
@pytest.mark.parametrize("steps", [40, 150, 500])
def test_every_episode_lands_within_slack_steps_of_the_share(kind, steps):
    rng = np.random.default_rng(steps)
    s = AdaptiveHandoff(0.2)
    for _ in range(5):
        if kind == "iid":
            us = rng.lognormal(0, 1, steps)
        elif kind == "ar1":
            x = np.zeros(steps)
            for t in range(1, steps):
                x[t] = 0.95 * x[t - 1] + 0.3 * rng.normal()
            us = np.exp(x)
        elif kind == "trend":
            us = np.exp(np.linspace(-2, 2, steps) + 0.3 * rng.normal(size=steps))
        else:
            us = np.ones(steps)
        e = _decide(s, us)
        prefix = np.cumsum(e) - 0.2 * np.arange(1, steps + 1)
        assert np.abs(prefix).max() <= 3 + 1e-9, kind
        assert abs(e.mean() - 0.2) <= 3 / steps + 1e-9


def test_the_expert_takes_the_spikes_and_resets_per_episode():
    rng = np.random.default_rng(3)
    spikes = set(range(7, 300, 10))  # 10 % of the steps, under the 20 % budget
    us = [1.0 if k in spikes else 0.1 + 0.01 * rng.random() for k in range(300)]
    s = AdaptiveHandoff(0.2)
    e = _decide(s, us)
    assert all(e[k] for k in spikes if k >= s.warmup), "an uncertainty spike went to the policy"
    assert abs(e.mean() - 0.2) <= 3 / 300
    # the same stream again gives the same actors: nothing carries over between episodes
    assert np.array_equal(_decide(s, us), e)
    # more spikes than the budget: the expert takes only spikes, as many as the band allows
    many = [1.0 if k % 3 == 0 else 0.1 for k in range(150)]
    e2 = _decide(AdaptiveHandoff(0.2), many)
    assert all(many[k] == 1.0 for k in np.flatnonzero(e2)) and abs(e2.mean() - 0.2) <= 3 / 150
    # the window variant forgets old steps (a rising stream stays above a windowed quantile)
    w = AdaptiveHandoff(0.2, window=16)
    assert w.name == "adaptive:0.2,window=16"
    _decide(w, np.linspace(0, 1, 100))
    assert len(w._sorted) == 16 and w._sorted[0] == pytest.approx(84 / 99)


def test_names_parse_and_errors_are_clear():
    from collab.evaluate import EvaluationError, parse_mode

    for s in (AdaptiveHandoff(0.2), AdaptiveHandoff(0.05, slack=2), AdaptiveHandoff(0.5, window=32, slack=4)):
        p = parse_schedule(s.name)
        assert type(p) is AdaptiveHandoff and p.name == s.name and p.slack == s.slack and p.window == s.window
    assert parse_schedule("adaptive:0.2").name == "adaptive:0.2" and parse_mode("adaptive:0.2").target_share == 0.2
    assert parse_schedule("adaptive:0.2").needs_uncertainty and not FixedInterval(4).needs_uncertainty
    for bad in ("adaptive:0", "adaptive:1", "adaptive:1.5", "adaptive:-0.1", "adaptive:x", "adaptive:", "adaptive:nan"):
        with pytest.raises(ValueError, match=r"adaptive:SHARE needs a number 0 < SHARE < 1"):
            parse_schedule(bad)
        with pytest.raises(EvaluationError, match=rf"--mode '{bad}' does not parse: adaptive:SHARE needs"):
            parse_mode(bad)
    with pytest.raises(ValueError, match="unknown adaptive option 'gain=2'"):
        parse_schedule("adaptive:0.2,gain=2")
    with pytest.raises(EvaluationError, match="window must be an integer >= 2"):
        parse_mode("adaptive:0.2,window=1")
    with pytest.raises(ValueError, match="adaptive:SHARE"):
        parse_schedule("adaptively")
    with pytest.raises(EvaluationError, match="or 'adaptive:SHARE' with 0 < SHARE < 1"):
        parse_mode("adaptive")
    with pytest.raises(ValueError, match="slack must be >= 1"):
        AdaptiveHandoff(0.2, slack=0.5)
    with pytest.raises(ValueError, match=r"call actor\(step, uncertainty=u\)"):
        AdaptiveHandoff(0.2).actor(0)
    with pytest.raises(ValueError, match="not a finite number"):
        AdaptiveHandoff(0.2).actor(0, uncertainty=float("nan"))


def test_cli_refuses_a_bad_share(capsys):
    from collab import cli

    with pytest.raises(SystemExit, match="2") as e:
        cli.main(["evaluate", "--no-progress", "--mode", "adaptive:2"])
    assert e.value.code == 2
    assert "--mode 'adaptive:2' does not parse: adaptive:SHARE needs a number 0 < SHARE < 1" in capsys.readouterr().err


# ------------------------------------------------------------------------------ VLA uncertainty
def _tiny_model(head: str, *, chunk: int = 4, seed: int = 0, history: int = 1):
    from collab.policies.vla.config import make_config
    from collab.policies.vla.model import VLAModel
    from collab.policies.vla.policy import _default_stats

    cfg = make_config(
        head, d_model=32, encoder_widths=[8, 16], encoder_pool=2, encoder_out_dim=32, head_hidden=32,
        image_size=32, state_dim=4, tasks=[instruction_for(t) for t in TASKS],
        head_chunk=1 if head == "discrete" else chunk, seed=seed, history=history,
    )
    torch.manual_seed(seed)
    model = VLAModel(cfg, _default_stats(cfg), embed_tasks=False)  # no sentence encoder
    with torch.no_grad():
        emb = torch.randn(len(TASKS), cfg.text_dim)
        model.task_embeddings.copy_(emb / emb.norm(dim=1, keepdim=True))
    return model


def _observations(n: int, seed: int = 0):
    from collab.types import Observation

    rng = np.random.default_rng(seed)
    return [
        Observation(
            state=rng.uniform(-1, 1, 4), images={"main": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)},
            instruction=instruction_for("reach-v3"), task="reach-v3", step=k,
        )
        for k in range(n)
    ]


@pytest.mark.parametrize("head", ["discrete", "continuous", "flow"])
@pytest.mark.parametrize("history", [1, 2])
def test_vla_uncertainty_leaves_act_untouched_and_is_deterministic(head, history):
    from collab.policies.vla.policy import VLAPolicy

    p = VLAPolicy(_tiny_model(head, history=history), uncertainty_samples=6)
    assert p.supports_uncertainty and supports_uncertainty(p)
    obs = _observations(12)
    p.reset(seed=11)
    plain = [p.act(o) for o in obs]
    def interleaved():
        p.reset(seed=11)
        acts, us = [], []
        for k, o in enumerate(obs):
            us.append(p.uncertainty(o))
            if k % 3 != 2:  # some steps are the expert's: uncertainty without act
                acts.append(p.act(o))
        return acts, us

    with_u, us = interleaved()
    again, us2 = interleaved()
    assert us == us2 and all(np.array_equal(a, b) for a, b in zip(with_u, again, strict=True))
    assert all(math.isfinite(u) and u >= 0 for u in us)
    assert len(set(us)) > 1  # it depends on the observation
    # act's outputs are bit-identical with or without uncertainty calls in between, when
    # act sees the same observations (here: the uncertainty-only steps skipped in both)
    p.reset(seed=11)
    skipped = [p.act(o) for k, o in enumerate(obs) if k % 3 != 2]
    assert all(np.array_equal(a, b) for a, b in zip(skipped, with_u, strict=True))
    if history == 1 and head != "flow":  # deterministic heads: act(o) is a function of o alone
        kept = [plain[k] for k in range(len(obs)) if k % 3 != 2]
        assert all(np.array_equal(a, b) for a, b in zip(kept, with_u, strict=True))
    if head == "discrete":
        assert all(0.0 <= u <= 1.0 for u in us) and min(us) > 0.9  # random init: near-uniform bins
    else:  # the episode seed drives the samples / views
        p.reset(seed=11)
        first = p.uncertainty(obs[0])
        p.reset(seed=12)
        assert p.uncertainty(obs[0]) != first == us[0]


def test_vla_uncertainty_grows_with_disagreement():
    """Flow: the spread is that of the K samples, in action units: half the action range,
    half the spread (the same noise: the generator is reseeded)."""
    from collab.policies.vla.model import ACTION_KEY
    from collab.policies.vla.policy import VLAPolicy

    model = _tiny_model("flow")
    p = VLAPolicy(model, uncertainty_samples=16)
    o = _observations(1)[0]
    _, scale = model.normalizer._p(ACTION_KEY)
    scale.mul_(0.05)  # small enough that nothing is clipped to [-1, 1]
    p.reset(seed=1)
    u1 = p.uncertainty(o)
    scale.mul_(0.5)
    p.reset(seed=1)
    u2 = p.uncertainty(o)
    assert u1 > 0 and u2 == pytest.approx(u1 / 2, rel=1e-4)
    with pytest.raises(ValueError, match="uncertainty_samples must be an integer >= 2"):
        VLAPolicy(model, uncertainty_samples=1)


@pytest.mark.skipif(not BENCH.is_dir(), reason="no bench checkpoints (bench/out is not in CI)")
def test_bench_checkpoints_keep_their_actions():
    from collab.policies.vla.checkpoint import load_policy
    from collab.types import Observation

    found = [BENCH / f"vla-{h}" / "checkpoint" for h in ("discrete", "continuous", "flow")]
    found = [d for d in found if d.is_dir()]
    if not found:
        pytest.skip("no bench checkpoints")
    rng = np.random.default_rng(0)
    for d in found:
        p = load_policy(d)
        obs = [
            Observation(state=rng.uniform(-0.5, 0.5, p.config.state_dim),
                        images={"main": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)},
                        instruction=p.config.tasks[0], step=k)
            for k in range(5)
        ]
        p.reset(seed=3)
        a = [p.act(o) for o in obs]
        p.reset(seed=3)
        b = [(p.uncertainty(o), p.act(o))[1] for o in obs]
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True)), d


# ------------------------------------------------------------------------------ through the runner
class SpikyPolicy(Policy):
    """MetaWorld's scripted action plus a little seeded noise; its uncertainty is 1.0 at the
    steps in ``SPIKES`` and about 0.1 elsewhere (a genuine function of the observation's step)."""

    name = "spiky@1"
    SPIKES = frozenset(range(6, 200, 8))  # 12.5 %: under a 20 % budget

    def reset(self, *, seed=None, task="", instruction=""):
        self.rng = np.random.default_rng(seed)

    def act(self, observation):
        from collab.experts.scripted import scripted_action

        a = scripted_action(observation.task, observation.sim_state)
        return np.clip(a + self.rng.normal(0, 0.3, a.shape), -1, 1)

    def uncertainty(self, observation):
        return 1.0 if observation.step in self.SPIKES else 0.1 + 0.001 * (observation.step % 7)


class NoUncertainty(Policy):
    name = "plain@1"

    def act(self, observation):
        return np.zeros(4)


def test_runner_hands_the_spikes_to_the_expert(tmp_path):
    cfg = RunConfig(
        env=EnvConfig(render=False), record=RecordConfig(out=str(tmp_path)), tasks=["push-v3"],
        episodes_per_task=2, schedule="adaptive:0.2", policy=SpikyPolicy, max_steps=120, stop_on_success=False,
    )
    rep = Runner(cfg).run()
    assert len(rep.results) == 2
    eps = {e.uid: e for p in rep.recordings for e in read_recording(p).episodes}
    for r in rep.results:
        assert r.steps == 120 and abs(r.expert_steps - 0.2 * r.steps) <= 3
        e = eps[r.episode_uid]
        assert e.start.schedule == "adaptive:0.2" and e.end.expert_steps == r.expert_steps
        actors = [s.actor for s in e.steps]
        missed = [k for k in SpikyPolicy.SPIKES if 5 <= k < r.steps and actors[k] != "expert"]
        assert not missed, f"spikes the policy kept: {missed}"
        assert r.uncertainty_expert_mean > 0.5 > r.uncertainty_policy_mean
        assert r.uncertainty_s >= 0
    assert abs(rep.total.expert_share - 0.2) < 0.02


def test_a_policy_without_uncertainty_is_refused(tmp_path):
    cfg = RunConfig(env=EnvConfig(render=False), tasks=["reach-v3"], episodes_per_task=1,
                    schedule="adaptive:0.2", policy="noisy-scripted", max_steps=10)
    msg = r"schedule adaptive:0\.2 hands the step .* policy noisy-scripted@std1-drop0 .* has no uncertainty"
    with pytest.raises(ValueError, match=msg):
        Runner(cfg).run()
    with pytest.raises(PolicySpecError, match=msg):
        apply_policy_env(cfg)
    with pytest.raises(ValueError, match=r"policy plain@1 has no uncertainty"):
        Runner(RunConfig(**{**cfg.__dict__, "policy": NoUncertainty})).run()
    assert not supports_uncertainty(NoUncertainty()) and supports_uncertainty(SpikyPolicy())
    with pytest.raises(NotImplementedError, match="plain@1 has no uncertainty"):
        NoUncertainty().uncertainty(None)
    # `collab run` says so and exits 2, before any episode runs
    from collab import cli

    rc = cli.main(["run", "--policy", "noisy-scripted", "--schedule", "adaptive:0.2", "--tasks", "reach-v3",
                   "--episodes-per-task", "1", "--max-steps", "5", "--no-progress", "--no-images"])
    assert rc == 2


def test_fixed_schedules_never_ask_for_uncertainty():
    class Raising(SpikyPolicy):
        def uncertainty(self, observation):
            raise AssertionError("a fixed schedule asked for the uncertainty")

    cfg = RunConfig(env=EnvConfig(render=False), tasks=["reach-v3"], episodes_per_task=1,
                    schedule="fixed-interval:4", policy=Raising, max_steps=30, stop_on_success=False)
    (r,) = Runner(cfg).run().results
    assert r.expert_steps == 6 and r.uncertainty_expert_mean is None and r.uncertainty_s == 0.0


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory) -> Path:
    """A tiny random-init flow checkpoint (32 px, proprio): its K samples genuinely disagree."""
    from collab.policies.vla.checkpoint import save_checkpoint

    out = tmp_path_factory.mktemp("adaptive") / "ckpt"
    save_checkpoint(out, _tiny_model("flow", chunk=4, seed=5), lineage={"test": "adaptive"})
    return out


def test_vla_checkpoint_determinism_across_workers_and_the_realised_share(tiny_ckpt):
    cfg = RunConfig(
        env=EnvConfig(image_size=32, state="proprio"), record=RecordConfig(out=None), tasks=TASKS,
        episodes_per_task=2, schedule="adaptive:0.2", policy=f"ckpt:{tiny_ckpt}", max_steps=40,
    )
    one = Runner(cfg).run()
    two = Runner(RunConfig(**{**cfg.__dict__, "workers": 2})).run()
    assert [r.outcome() for r in one.results] == [r.outcome() for r in two.results]
    assert [(r.uncertainty_expert_mean, r.uncertainty_policy_mean) for r in one.results] == [
        (r.uncertainty_expert_mean, r.uncertainty_policy_mean) for r in two.results
    ]
    assert {r.worker for r in two.results} == {0, 1}
    for r in one.results:
        assert abs(r.expert_steps - 0.2 * r.steps) <= 3, r
        assert r.uncertainty_expert_mean > r.uncertainty_policy_mean  # the expert got the unsure steps
    assert abs(one.total.expert_share - 0.2) <= 0.03


def test_evaluate_and_run_end_to_end(tiny_ckpt, tmp_path, capsys):
    from collab import cli

    out = tmp_path / "eval.json"
    rc = cli.main(["evaluate", "--policy", f"ckpt:{tiny_ckpt}", "--mode", "adaptive:0.2", "--expert", "scripted",
                   "--tasks", "reach-v3", "--episodes-per-task", "2", "--max-steps", "50", "--no-progress",
                   "--out", str(out)])
    assert rc == 0
    rep = json.loads(out.read_text())
    s, eps = rep["summary"], rep["episodes"]
    assert rep["config"]["mode"] == "adaptive:0.2" and rep["config"]["schedule"] == "adaptive:0.2"
    assert s["expert_steps"] == sum(e["expert_steps"] for e in eps) and s["steps"] == sum(e["steps"] for e in eps)
    assert s["expert_share"] == pytest.approx(s["expert_steps"] / s["steps"]) and abs(s["expert_share"] - 0.2) <= 0.04
    capsys.readouterr()
    rc = cli.main(["run", "--policy", f"ckpt:{tiny_ckpt}", "--schedule", "adaptive:0.2", "--tasks", "reach-v3",
                   "--episodes-per-task", "2", "--max-steps", "50", "--no-progress", "--json"])
    assert rc == 0
    run = json.loads(capsys.readouterr().out)
    assert run["config"]["schedule"] == "adaptive:0.2"
    # the same episodes as the evaluation (same seeds, same schedule): same actors, same steps
    assert [(e["steps"], e["expert_steps"], e["trajectory_sha256"]) for e in run["episodes"]] == [
        (e["steps"], e["expert_steps"], e["trajectory_sha256"]) for e in eps
    ]
    assert all(e["uncertainty_policy_mean"] is not None for e in run["episodes"])
