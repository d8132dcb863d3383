"""Experts: the `Expert` interface and the built-in ones (registered in `EXPERTS`)."""

from ..factory import Factories
from .base import Expert, ExpertAnswer
from .scripted import ScriptedExpert, scripted_action

#: Expert name -> factory (``RunConfig.expert``, ``collab run --expert``).
EXPERTS: Factories[Expert] = Factories("expert")
EXPERTS.register("scripted", ScriptedExpert)

#: Builds a registered expert by name ("scripted") with keyword arguments.
make_expert = EXPERTS.make

__all__ = ["EXPERTS", "Expert", "ExpertAnswer", "ScriptedExpert", "make_expert", "scripted_action"]
