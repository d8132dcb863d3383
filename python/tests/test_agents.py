"""Policies and experts: the scripted expert's success rate, the noisy policy's seeding."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from collab.envs import MetaWorldEnv, suite_task_names
from collab.experts import Expert, ExpertAnswer, ScriptedExpert, make_expert
from collab.policies import NoisyScriptedPolicy, Policy, RandomPolicy, make_policy
from collab.runner import EnvConfig, RunConfig, Runner


def test_scripted_expert_succeeds_on_mt10(mt10_train):
    """>= 95% on 10 tasks x 10 variants of train-v1 (state only: rendering is not needed)."""
    cfg = RunConfig(
        env=EnvConfig(render=False),
        seed_set="train-v1",
        episodes_per_task=10,
        schedule="expert-only",
        policy=None,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the scripted policies' warnings are silenced
        report = Runner(cfg).run()
    assert report.total.episodes == 100
    assert report.success_rate >= 0.95, report.table()
    assert all(r.expert_steps == r.steps and r.policy_steps == 0 for r in report.results)
    assert all(r.reason == ("success" if r.success else "max_steps") for r in report.results)
    assert all(r.steps == 500 for r in report.results if not r.success)


def test_scripted_expert_has_a_policy_for_every_mt50_task():
    from metaworld.policies import ENV_POLICY_MAP

    assert set(suite_task_names("MT50")) <= set(ENV_POLICY_MAP)


def test_expert_answer_and_clipping(mt10_eval):
    e = make_expert("scripted", latency_s=0.25)
    assert isinstance(e, Expert) and e.kind == "scripted"
    with MetaWorldEnv("pick-place-v3", render=False) as env:
        obs = env.reset(mt10_eval.variant("pick-place-v3", 0))
        ans = e.act(obs)
    assert isinstance(ans, ExpertAnswer) and ans.latency_s == 0.25
    assert ans.action.shape == (4,) and ans.action.dtype == np.float32
    assert np.all(np.abs(ans.action) <= 1.0)


def test_noisy_policy_is_seeded_per_episode(mt10_eval):
    with MetaWorldEnv("push-v3", render=False) as env:
        obs = env.reset(mt10_eval.variant("push-v3", 0))
    p = make_policy("noisy-scripted", noise_std=0.5, dropout=0.3)
    assert isinstance(p, Policy) and p.name == "noisy-scripted@std0.5-drop0.3"

    def actions(seed):
        p.reset(seed=seed)
        return np.stack([p.act(obs) for _ in range(50)])

    a, b, c = actions(1), actions(1), actions(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(np.abs(a) <= 1.0)
    assert (np.abs(a).sum(axis=1) == 0).sum() > 5  # dropout: some all-zero actions
    clean = NoisyScriptedPolicy(noise_std=0.0)
    assert np.array_equal(clean.act(obs), ScriptedExpert().act(obs).action)
    r = RandomPolicy()
    r.reset(seed=3)
    x = r.act(obs)
    r.reset(seed=3)
    assert np.array_equal(x, r.act(obs))
    with pytest.raises(ValueError, match=r"dropout in \[0, 1\]"):
        NoisyScriptedPolicy(dropout=2.0)


def test_one_registry_builds_policies_and_experts_by_name():
    from collab.experts import EXPERTS
    from collab.factory import Factories
    from collab.policies import POLICIES

    assert isinstance(POLICIES, Factories) and isinstance(EXPERTS, Factories)
    names = [
        "ckpt", "lerobot-act", "lerobot-diffusion", "noisy-scripted", "random", "scripted",
        "vla-continuous", "vla-discrete", "vla-flow",
    ]
    assert POLICIES.names() == names and list(EXPERTS) == ["bci-lsl", "bci-sim", "scripted"]
    assert make_policy.__self__ is POLICIES and make_expert.__self__ is EXPERTS
    p = POLICIES.make("random", action_dim=3, seed=1)
    assert type(p) is RandomPolicy and p.action_dim == 3
    known = r"\[" + ", ".join(f"'{n}'" for n in names) + r"\]"
    with pytest.raises(KeyError, match=rf"unknown policy 'gpt' \(known: {known}\)"):
        make_policy("gpt")
    with pytest.raises(KeyError, match=r"unknown expert 'human' \(known: \['bci-lsl', 'bci-sim', 'scripted'\]\)"):
        make_expert("human")


def test_registry_decorator_lazy_factories_and_duplicates():
    import sys

    from collab.factory import Factories

    reg: Factories[Policy] = Factories("policy")

    @reg.register("zero")
    class Zero(Policy):
        def __init__(self, *, dim=4):
            self.dim = dim

        def act(self, observation):
            return np.zeros(self.dim, np.float32)

    assert reg["zero"] is Zero and reg.make("zero", dim=2).dim == 2 and "zero" in reg and len(reg) == 1
    with pytest.raises(ValueError, match="policy 'zero' is already registered"):
        reg.register("zero", RandomPolicy)
    # A "module:attr" factory is imported on first use only.
    sys.modules.pop("colorsys", None)
    reg.register("lazy", "colorsys:rgb_to_hsv")
    assert "colorsys" not in sys.modules
    assert reg.factory("lazy")(1.0, 0.0, 0.0) == (0.0, 1.0, 1.0)
    assert "colorsys" in sys.modules
    with pytest.raises(ValueError, match="a lazy factory is 'module:attr'"):
        reg.register("bad", "no-colon")
    with pytest.raises(TypeError, match="factory must be callable"):
        reg.register("bad", 3)
