"""Dataclass configs of the SSVEP BCI: the decoder, the simulated user, and
``collab bci evaluate`` (its flags are generated from these fields by `collab.dataclass_cli`).

Importing it loads numpy only (no scipy, no torch): ``collab.cli`` imports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ...dataclass_cli import option
from .ssvep import MOVES, check_sampling, frequencies


@dataclass
class DecoderConfig:
    """A CCA / FBCCA decoder: the targets, the EEG stream's rate and channels, the window.

    ``__post_init__`` checks the values and raises ``ValueError`` naming the parameter and
    the reason (too few samples for a period of the lowest target, a sampling rate too low
    for the harmonics, ...)."""

    targets: int = option(8, f"stimulus targets (2..{len(MOVES)}; frequencies evenly over 8..15 Hz)")
    fs: float = option(128.0, "EEG sampling rate (Hz)")
    window_s: float = option(2.0, "decision window (s) of EEG per decision", flag="window", metavar="SECONDS")
    harmonics: int = option(3, "harmonics in the sine/cosine references")
    channels: int = option(8, "EEG channels")
    fb_bands: int = option(5, "FBCCA sub-bands: band n passes [n*fb_step_hz - 2, upper edge] Hz")
    fb_step_hz: float = option(8.0, "FBCCA: spacing of the sub-bands' lower edges (Hz)")
    fb_a: float = option(1.25, "FBCCA sub-band weight w(n) = n^-a + b: a")
    fb_b: float = option(0.25, "FBCCA sub-band weight w(n) = n^-a + b: b")

    def __post_init__(self) -> None:
        freqs = frequencies(self.targets)  # checks targets
        if not self.fs > 0:
            raise ValueError(f"fs={self.fs}: the sampling rate must be > 0 Hz")
        check_sampling(freqs, self.fs, self.harmonics)
        if not self.window_s > 0:
            raise ValueError(f"window={self.window_s}: the window must be > 0 s")
        period = 1.0 / float(freqs.min())
        if self.window_s < period:
            raise ValueError(
                f"window={self.window_s:g} s is shorter than one period of the lowest target "
                f"({freqs.min():g} Hz: {period:g} s); CCA needs at least one period"
            )
        if self.n_samples < 2 * self.harmonics + 1:
            raise ValueError(
                f"window={self.window_s:g} s at fs={self.fs:g} Hz is {self.n_samples} samples: need more than "
                f"2 * harmonics = {2 * self.harmonics} reference columns"
            )
        if int(self.channels) != self.channels or self.channels < 1:
            raise ValueError(f"channels={self.channels}: need an integer >= 1")
        if int(self.fb_bands) != self.fb_bands or self.fb_bands < 1:
            raise ValueError(f"fb_bands={self.fb_bands}: need an integer >= 1")
        if not self.fb_step_hz > 2:
            raise ValueError(f"fb_step_hz={self.fb_step_hz}: the sub-band spacing must be > 2 Hz")
        edges = self.fb_edges()
        lo, hi = edges[-1][0], edges[-1][1]
        if lo >= hi:
            raise ValueError(
                f"fb_bands={self.fb_bands} with fb_step_hz={self.fb_step_hz:g}: sub-band {self.fb_bands} would "
                f"start at {lo:g} Hz, above its upper edge {hi:g} Hz (fs={self.fs:g} Hz); use fewer sub-bands"
            )

    @classmethod
    def with_window(cls, base: DecoderConfig | None, window_s: float | None) -> DecoderConfig:
        """``base`` (default: the defaults) with ``window_s`` when given: what the BCI experts'
        ``window_s`` / ``decoder`` arguments mean."""
        cfg = base if base is not None else cls()
        return cfg if window_s is None else replace(cfg, window_s=float(window_s))

    @property
    def n_samples(self) -> int:
        """Samples per window: ``round(window_s * fs)``."""
        return int(round(self.window_s * self.fs))

    def freqs(self):
        """The targets' stimulus frequencies (Hz)."""
        return frequencies(self.targets)

    def fb_edges(self) -> list[tuple[float, float, float, float]]:
        """FBCCA sub-band edges, one ``(pass_lo, pass_hi, stop_lo, stop_hi)`` (Hz) per band:
        band n (1-based) passes ``[n * fb_step_hz - 2, min(90, 0.8 * fs/2)]`` and stops
        below ``n * fb_step_hz - 4`` and above ``min(100, 0.9 * fs/2)`` (Chen et al. 2015's
        bands at fs >= 250 Hz: 6-90, 14-90, ... Hz; capped below Nyquist at lower rates)."""
        nyq = self.fs / 2
        pass_hi, stop_hi = min(90.0, 0.8 * nyq), min(100.0, 0.9 * nyq)
        out = []
        for n in range(1, int(self.fb_bands) + 1):
            lo = n * self.fb_step_hz - 2
            out.append((lo, pass_hi, max(lo - 2, 0.5), stop_hi))
        return out

    def fb_weights(self):
        """FBCCA weights ``w(n) = n**-fb_a + fb_b``, n = 1..fb_bands."""
        import numpy as np

        n = np.arange(1, int(self.fb_bands) + 1, dtype=np.float64)
        return n ** (-self.fb_a) + self.fb_b


@dataclass
class SimConfig:
    """The simulated SSVEP EEG and user (`collab.experts.bci.simulate`).

    SNR is signal power over noise power per channel, in dB: ``10 log10(P_s / P_n)`` with
    ``P_s`` the mean square of one channel's SSVEP component and ``P_n`` the variance of its
    Gaussian noise (over the whole band 0..fs/2; white unless ``noise_exponent`` > 0)."""

    snr_db: float = option(-10.0, "per-channel SNR (dB): SSVEP signal power over noise power in each channel")
    signal_harmonics: int = option(3, "harmonics in the simulated SSVEP (amplitude of harmonic h: decay^(h-1))")
    harmonic_decay: float = option(0.5, "amplitude ratio of consecutive harmonics in the simulated SSVEP")
    noise_exponent: float = option(
        0.0,
        "noise power spectrum 1/max(f, 1 Hz)^beta: 0 white, 1 pink (scaled to the SNR either way)",
        metavar="BETA",
    )
    gaze_shift_s: float = option(
        0.0,
        "gaze-shift time (s) before each window; decision time = window + gaze shift",
        flag="gaze-shift",
        metavar="SECONDS",
    )

    def __post_init__(self) -> None:
        if int(self.signal_harmonics) != self.signal_harmonics or self.signal_harmonics < 1:
            raise ValueError(f"signal_harmonics={self.signal_harmonics}: need an integer >= 1")
        if not 0 < self.harmonic_decay <= 1:
            raise ValueError(f"harmonic_decay={self.harmonic_decay}: need 0 < decay <= 1")
        if not self.gaze_shift_s >= 0:
            raise ValueError(f"gaze_shift={self.gaze_shift_s}: need >= 0 s")
        if not 0 <= self.noise_exponent <= 3:
            raise ValueError(f"noise_exponent={self.noise_exponent}: need 0 <= beta <= 3")
        if self.snr_db != self.snr_db:  # NaN
            raise ValueError("snr_db is NaN")


@dataclass
class BCIEvaluateConfig:
    """``collab bci evaluate``: CCA and FBCCA on the same simulated trials.

    ``trials`` windows in all; trial ``i`` attends target ``i % targets`` (balanced), with
    its own random phases and noise from ``seed``."""

    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    trials: int = option(160, "simulated trials in all (the attended target cycles through the targets)")
    seed: int = option(0, "seed of the simulated EEG (numpy Generator)")

    def __post_init__(self) -> None:
        if int(self.trials) != self.trials or self.trials < 1:
            raise ValueError(f"trials={self.trials}: need an integer >= 1")
        freqs = self.decoder.freqs()
        check_sampling(freqs, self.decoder.fs, self.sim.signal_harmonics, name="signal_harmonics")


@dataclass
class BCICompareConfig:
    """``collab bci compare``: pure BCI control against BCI + policy on the same episodes.

    Three arms on the same seed-set episodes: ``bci`` (the ``bci-sim`` expert alone, the
    expert-only schedule: the robot waits for every decision), ``bci+policy`` (the policy
    with the BCI on ``fixed-interval:N``, asynchronous: the policy acts while a decision is
    pending) and ``policy`` (the policy alone, for reference). ``control_hz`` paces every arm
    like a robot's control loop (a step takes at least 1/control_hz s of wall time); 0 runs
    the simulator as fast as it goes, which flatters the arms with a policy."""

    tasks: list[str] = option(default_factory=lambda: ["reach-v3"], help="MT10 tasks", metavar="TASK")
    episodes: int = option(2, "episodes per task (the seed set's first K variants)", metavar="K")
    seed_set: str = option("eval-v1", "named seed set (collab seeds lists them)")
    n: int = option(16, "BCI + policy: N policy steps, then one BCI decision is due (fixed-interval:N)")
    policy: str = option("noisy-scripted", "the policy: a registered name or ckpt:DIR")
    noise_std: float = option(0.5, "noisy-scripted: Gaussian action noise std")
    bci_window: float = option(2.0, "EEG window per decision (s): a decision arrives that late", metavar="SECONDS")
    bci_snr_db: float = option(-10.0, "simulated per-channel SNR (dB)")
    bci_decoder: str = option("fbcca", "decoder", choices=("fbcca", "cca"))
    control_hz: float = option(10.0, "control steps per second of wall time in every arm (0: unpaced)")
    max_steps: int = option(500, "steps per episode at most")
    workers: int = option(1, "worker processes per arm (a BCI decision waits on the clock, not the CPU)")
    out: str | None = option(None, "directory for the arms' recordings (default: do not record)")

    def __post_init__(self) -> None:
        if int(self.episodes) != self.episodes or self.episodes < 1:
            raise ValueError(f"episodes={self.episodes}: need an integer >= 1")
        if int(self.n) != self.n or self.n < 1:
            raise ValueError(f"n={self.n}: BCI + policy needs N >= 1 policy steps per decision")
        if not self.control_hz >= 0:
            raise ValueError(f"control_hz={self.control_hz}: need >= 0")
        if not self.tasks:
            raise ValueError("tasks: name at least one task")
        DecoderConfig(window_s=self.bci_window)  # checks the window
        SimConfig(snr_db=self.bci_snr_db)


__all__ = ["BCICompareConfig", "BCIEvaluateConfig", "DecoderConfig", "SimConfig"]
