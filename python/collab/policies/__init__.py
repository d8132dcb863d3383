"""Policies: the `Policy` interface and the built-in ones."""

from ..types import Observation
from .base import Policy
from .scripted import NoisyScriptedPolicy, RandomPolicy

POLICIES = {"noisy-scripted": NoisyScriptedPolicy, "random": RandomPolicy}


def make_policy(name: str, **kwargs) -> Policy:
    """Build a registered policy by name ("noisy-scripted", "random")."""
    try:
        cls = POLICIES[name]
    except KeyError:
        raise KeyError(f"unknown policy {name!r} (known: {sorted(POLICIES)})") from None
    return cls(**kwargs)


__all__ = ["NoisyScriptedPolicy", "Observation", "POLICIES", "Policy", "RandomPolicy", "make_policy"]
