"""Experts: the `Expert` interface and the built-in ones (registered in `EXPERTS`)."""

from ..factory import Factories
from .base import AsyncExpert, Expert, ExpertAnswer
from .scripted import ScriptedExpert, scripted_action
from .threaded import ThreadedExpert

#: Expert name -> factory (``RunConfig.expert``, ``collab run --expert``).
EXPERTS: Factories[Expert] = Factories("expert")
EXPERTS.register("scripted", ScriptedExpert)
# SSVEP BCI users, asynchronous (imported when first built): simulated, and a headset on LSL.
EXPERTS.register("bci-sim", "collab.experts.bci.expert:SimulatedBCIExpert")
EXPERTS.register("bci-lsl", "collab.experts.bci.lsl:LSLBCIExpert")

#: Builds a registered expert by name ("scripted", "bci-sim", "bci-lsl") with keyword arguments.
make_expert = EXPERTS.make

__all__ = [
    "EXPERTS",
    "AsyncExpert",
    "Expert",
    "ExpertAnswer",
    "ScriptedExpert",
    "ThreadedExpert",
    "make_expert",
    "scripted_action",
]
