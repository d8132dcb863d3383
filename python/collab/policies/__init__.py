"""Policies: the `Policy` interface and the built-in ones (registered in `POLICIES`)."""

from ..registry import Registry
from ..types import Observation
from .base import Policy
from .scripted import NoisyScriptedPolicy, RandomPolicy

#: Policy name -> factory (``RunConfig.policy``, ``collab run --policy``).
POLICIES: Registry[Policy] = Registry("policy")
POLICIES.register("noisy-scripted", NoisyScriptedPolicy)
POLICIES.register("random", RandomPolicy)

#: Builds a registered policy by name ("noisy-scripted", "random") with keyword arguments.
make_policy = POLICIES.make

__all__ = ["NoisyScriptedPolicy", "Observation", "POLICIES", "Policy", "RandomPolicy", "make_policy"]
