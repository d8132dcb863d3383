"""Experts: the `Expert` interface and the built-in ones."""

from .base import Expert, ExpertAnswer
from .scripted import ScriptedExpert, scripted_action

EXPERTS = {"scripted": ScriptedExpert}


def make_expert(name: str, **kwargs) -> Expert:
    """Build a registered expert by name ("scripted")."""
    try:
        cls = EXPERTS[name]
    except KeyError:
        raise KeyError(f"unknown expert {name!r} (known: {sorted(EXPERTS)})") from None
    return cls(**kwargs)


__all__ = ["EXPERTS", "Expert", "ExpertAnswer", "ScriptedExpert", "make_expert", "scripted_action"]
