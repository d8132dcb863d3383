"""Policies: the `Policy` interface and the built-in ones (registered in `POLICIES`).

``--policy`` (``collab run``, ``collab evaluate``) takes a registered name or ``ckpt:DIR``;
`resolve_policy_spec` turns either into a picklable factory (`collab.policies.specs`).
"""

from ..factory import Factories
from ..types import Observation
from .base import Policy
from .scripted import NoisyScriptedPolicy, RandomPolicy
from .specs import PolicySpecError, ScriptedPolicy, known_policy_specs, resolve_policy_spec

#: Policy name -> factory (``RunConfig.policy``, ``collab run --policy``).
POLICIES: Factories[Policy] = Factories("policy")
POLICIES.register("noisy-scripted", NoisyScriptedPolicy)
POLICIES.register("random", RandomPolicy)
POLICIES.register("scripted", ScriptedPolicy)  # MetaWorld's scripted policy, noise-free
# Learned VLA policies (torch is imported when one is built, not here).
POLICIES.register("vla-discrete", "collab.policies.vla.policy:vla_discrete")
POLICIES.register("vla-continuous", "collab.policies.vla.policy:vla_continuous")
POLICIES.register("vla-flow", "collab.policies.vla.policy:vla_flow")
# LeRobot policies (ACT, diffusion), random init from a dataset (dataset=DIR) or a saved one
# (path=DIR); lerobot and torch are imported when one is built.
POLICIES.register("lerobot-act", "collab.policies.lerobot_adapter:make_act")
POLICIES.register("lerobot-diffusion", "collab.policies.lerobot_adapter:make_diffusion")
POLICIES.register("ckpt", "collab.policies.vla.checkpoint:load_policy")  # ckpt, path=DIR (--policy ckpt:DIR)

#: Builds a registered policy by name ("noisy-scripted", "random") with keyword arguments.
make_policy = POLICIES.make

__all__ = [
    "NoisyScriptedPolicy",
    "Observation",
    "POLICIES",
    "Policy",
    "PolicySpecError",
    "RandomPolicy",
    "ScriptedPolicy",
    "known_policy_specs",
    "make_policy",
    "resolve_policy_spec",
]
