"""``bci-sim``: a simulated SSVEP BCI user as an asynchronous expert (docs/bci.md).

At each request the simulated user takes the move MetaWorld's scripted expert would make on
the request's observation, attends the SSVEP target nearest it (`TargetSet.nearest`: one of
+-x, +-y, +-z, gripper open / close), and the decoder (CCA or FBCCA) reads a simulated EEG
window at the configured SNR. The decision arrives after the gaze shift and the window, in
real wall time (the background thread waits on an event, so a cancel ends the wait at once),
plus the decoding time: the latency the runner records is measured, not assumed.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from ...types import Observation
from ..base import ExpertAnswer
from ..scripted import scripted_action
from ..threaded import ThreadedExpert
from .config import DecoderConfig, SimConfig
from .simulate import SimulatedBCI


class SimulatedBCIExpert(ThreadedExpert):
    """A simulated SSVEP BCI user (kind ``"bci"``).

    ``window_s`` (default: ``decoder.window_s``, 2.0 s) and ``snr_db`` (default:
    ``sim.snr_db``, -10 dB per channel) are the usual knobs; ``decoder`` / ``sim`` give
    every other field (8 targets, 128 Hz, 8 channels, gaze shift, 1/f noise). ``method`` is
    ``"fbcca"`` or ``"cca"``. ``reset(seed=...)`` reseeds the simulated EEG, so the same
    requests in the same order give the same decisions."""

    kind = "bci"

    def __init__(
        self,
        window_s: float | None = None,
        snr_db: float | None = None,
        *,
        method: str = "fbcca",
        decoder: DecoderConfig | None = None,
        sim: SimConfig | None = None,
        seed: int = 0,
        operator_id: str = "simulated-user",
    ) -> None:
        super().__init__()
        decoder = DecoderConfig.with_window(decoder, window_s)
        sim = sim if sim is not None else SimConfig()
        if snr_db is not None:
            sim = dataclasses.replace(sim, snr_db=float(snr_db))
        self.method = method
        self.operator_id = operator_id
        self.bci = SimulatedBCI(decoder, sim, method=method, seed=seed)
        # Fail here, not in the background thread steps into an episode: FBCCA's zero-phase
        # filters need more samples than a very short window has.
        try:
            self.bci.decoder.decide(np.random.default_rng(0).standard_normal((decoder.n_samples, decoder.channels)))
        except ValueError as e:
            raise ValueError(
                f"bci-sim: a {decoder.window_s:g} s window ({decoder.n_samples} samples at {decoder.fs:g} Hz) does "
                f"not decode with {method}: {e} (use a longer window or method='cca')"
            ) from e

    @property
    def decision_time_s(self) -> float:
        """Gaze shift + window: the least time a decision takes."""
        return self.bci.decision_time_s

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        # A decision of the previous episode never arrives in this one.
        self.cancel()
        self.bci.reset()
        if seed is not None:
            self.bci.user.rng = np.random.default_rng(seed)

    def prepare(self, observation: Observation) -> np.ndarray:
        # The user's intent is fixed at the request, from what the robot looked like then.
        # Computed here, on the runner's thread: the scripted policies are shared with the
        # noisy-scripted policy, which runs on that thread.
        if observation.sim_state is None:
            raise ValueError("bci-sim needs observation.sim_state (the full MetaWorld observation)")
        return scripted_action(observation.task, observation.sim_state)

    def decide(self, expert_action: np.ndarray, cancelled: threading.Event) -> ExpertAnswer | None:
        # The EEG window is recorded in real time: nothing to decode before it has passed.
        if cancelled.wait(self.decision_time_s):
            return None
        d = self.bci.decide(expert_action)
        moves = self.bci.decoder.targets.moves
        return ExpertAnswer(
            action=d.action,
            info={"intended": moves[d.intended], "decoded": d.move, "correct": bool(d.correct)},
        )


__all__ = ["SimulatedBCIExpert"]
