"""Policies: the `Policy` interface and the built-in ones (registered in `POLICIES`)."""

from ..registry import Registry
from ..types import Observation
from .base import Policy
from .scripted import NoisyScriptedPolicy, RandomPolicy

#: Policy name -> factory (``RunConfig.policy``, ``collab run --policy``).
POLICIES: Registry[Policy] = Registry("policy")
POLICIES.register("noisy-scripted", NoisyScriptedPolicy)
POLICIES.register("random", RandomPolicy)
# Learned VLA policies (torch is imported when one is built, not here).
POLICIES.register("vla-discrete", "collab.policies.vla.policy:vla_discrete")
POLICIES.register("vla-continuous", "collab.policies.vla.policy:vla_continuous")
POLICIES.register("vla-flow", "collab.policies.vla.policy:vla_flow")
POLICIES.register("ckpt", "collab.policies.vla.checkpoint:load_policy")  # ckpt, path=DIR

#: Builds a registered policy by name ("noisy-scripted", "random") with keyword arguments.
make_policy = POLICIES.make

__all__ = ["NoisyScriptedPolicy", "Observation", "POLICIES", "Policy", "RandomPolicy", "make_policy"]
