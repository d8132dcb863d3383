"""Simulated SSVEP EEG and a simulated BCI user, for tests and benchmarks (docs/bci.md).

The EEG of one channel c while the user attends frequency f is

    x_c(t) = A * sum_{h=1..H} d^(h-1) * sin(2 pi h f t + phi_{c,h}) + n_c(t)

with ``phi_{c,h}`` uniform on [0, 2 pi) (independent per channel and harmonic: the latency
and the phase of the response differ across the scalp), ``d`` the harmonic decay and
``n_c`` stationary Gaussian noise, independent across channels: white by default, or with a
power spectrum ``1 / max(f, 1 Hz)^beta`` (``noise_exponent`` beta; 1 is pink, closer to
EEG's background) and no DC.

SNR is signal power over noise power per channel, in dB: ``SNR = 10 log10(P_s / P_n)``,
``P_s`` the mean square of the SSVEP component of one channel (over a random phase:
``A^2 * sum_h d^(2(h-1)) / 2``) and ``P_n`` the variance of that channel's noise over the
whole band 0..fs/2 (white or not). The generator keeps A = 1 and sets
``P_n = P_s * 10^(-SNR/10)``: every channel has the stated SNR.

Everything random comes from a ``numpy.random.Generator`` (seeded).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import DecoderConfig, SimConfig
from .decode import CCADecoder, make_decoder
from .ssvep import GRIPPER_OPEN, TargetSet, check_sampling


def signal_power(harmonics: int, decay: float) -> float:
    """``P_s`` of one channel at amplitude 1: ``sum_{h=1..H} decay^(2(h-1)) / 2``."""
    h = np.arange(harmonics, dtype=np.float64)
    return float(np.sum(decay ** (2 * h)) / 2)


def simulate_ssvep(
    freqs,
    *,
    fs: float,
    n_samples: int,
    channels: int,
    snr_db: float,
    rng: np.random.Generator,
    harmonics: int = 3,
    decay: float = 0.5,
    noise_exponent: float = 0.0,
) -> np.ndarray:
    """EEG windows ``(len(freqs), n_samples, channels)``, window i attending ``freqs[i]``
    at ``snr_db`` per channel (SNR = signal power over noise power per channel, in dB; see
    the module docstring). A scalar ``freqs`` gives one window ``(n_samples, channels)``."""
    scalar = np.ndim(freqs) == 0
    f = np.atleast_1d(np.asarray(freqs, dtype=np.float64))
    check_sampling(f, fs, harmonics)
    if int(channels) != channels or channels < 1:
        raise ValueError(f"channels={channels}: need an integer >= 1")
    if int(n_samples) < 1:
        raise ValueError(f"n_samples={n_samples}: need at least one sample")
    t = np.arange(int(n_samples), dtype=np.float64) / float(fs)
    h = np.arange(1, harmonics + 1, dtype=np.float64)
    amp = decay ** (h - 1)  # (H,)
    phi = rng.uniform(0.0, 2 * np.pi, size=(f.shape[0], 1, channels, harmonics))
    arg = 2 * np.pi * f[:, None, None, None] * h * t[None, :, None, None] + phi  # (T, n, C, H)
    s = np.sin(arg) @ amp  # (T, n, C)
    sigma = np.sqrt(signal_power(harmonics, decay) * 10 ** (-snr_db / 10))
    x = s + sigma * unit_noise(rng, s.shape, fs, noise_exponent)
    return x[0] if scalar else x


def unit_noise(rng: np.random.Generator, shape: tuple[int, int, int], fs: float, exponent: float = 0.0) -> np.ndarray:
    """Gaussian noise ``(trials, n_samples, channels)`` of variance 1, independent across
    trials and channels: white (``exponent`` 0), else with power spectrum
    ``1 / max(f, 1 Hz)^exponent`` and no DC, drawn in the frequency domain (the variance is
    1 in expectation, computed from the spectrum: ``(g_0^2 + 4 sum g_k^2 + g_{n/2}^2) / n^2``
    for ``irfft`` of coefficients ``g_k (a + ib)``, a, b standard normal)."""
    if exponent == 0:
        return rng.standard_normal(shape)
    t, n, c = shape
    f = np.fft.rfftfreq(n, 1.0 / fs)
    g = 1.0 / np.maximum(f, 1.0) ** (exponent / 2)
    g[0] = 0.0
    z = (rng.standard_normal((t, f.size, c)) + 1j * rng.standard_normal((t, f.size, c))) * g[None, :, None]
    x = np.fft.irfft(z, n=n, axis=1)
    inner = g[1 : (n + 1) // 2]  # the bins counted twice (all but DC and, for even n, Nyquist)
    var = (g[0] ** 2 + 4 * np.sum(inner**2) + (g[-1] ** 2 if n % 2 == 0 else 0.0)) / n**2
    return x / np.sqrt(var)


@dataclass
class BCIDecision:
    """One simulated BCI decision: what the user meant, what the decoder read, the action
    it selects, and its latency (gaze shift + window: the decision arrives that late)."""

    intended: int
    decoded: int
    move: str
    action: np.ndarray
    latency_s: float
    scores: np.ndarray = field(repr=False)

    @property
    def correct(self) -> bool:
        return self.intended == self.decoded


class SimulatedUser:
    """A BCI user who attends the target nearest the move a scripted expert would make
    (`TargetSet.nearest`: a gripper change when the expert's gripper command flips sign,
    else the translation axis of the largest component, with its sign) and whose EEG is
    `simulate_ssvep` at ``sim.snr_db``.

    The user keeps the gripper command last selected (it starts open, -1), so that the
    translation targets hold it and a gripper target is chosen only on a change."""

    def __init__(
        self,
        decoder_config: DecoderConfig | None = None,
        sim: SimConfig | None = None,
        *,
        seed: int | np.random.Generator = 0,
        targets: TargetSet | None = None,
    ) -> None:
        self.decoder_config = decoder_config if decoder_config is not None else DecoderConfig()
        self.sim = sim if sim is not None else SimConfig()
        self.targets = targets if targets is not None else TargetSet.default(self.decoder_config.targets)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.gripper = GRIPPER_OPEN
        check_sampling(self.targets.freqs, self.decoder_config.fs, self.sim.signal_harmonics, name="signal_harmonics")

    def reset(self) -> None:
        self.gripper = GRIPPER_OPEN

    def choose(self, action) -> int:
        """The target attended for the expert's ``action``."""
        return self.targets.nearest(action, self.gripper)

    def eeg(self, target: int) -> np.ndarray:
        """One window ``(n_samples, channels)`` while attending ``target``."""
        c = self.decoder_config
        return simulate_ssvep(
            self.targets.freqs[target],
            fs=c.fs,
            n_samples=c.n_samples,
            channels=c.channels,
            snr_db=self.sim.snr_db,
            rng=self.rng,
            harmonics=self.sim.signal_harmonics,
            decay=self.sim.harmonic_decay,
            noise_exponent=self.sim.noise_exponent,
        )

    def selected(self, target: int) -> np.ndarray:
        """The action of the target the decoder selected (the gripper targets update the
        held gripper command)."""
        a = self.targets.action(target, self.gripper)
        self.gripper = float(a[3])
        return a


class SimulatedBCI:
    """A simulated user and a decoder: ``decide(expert_action)`` -> `BCIDecision`."""

    def __init__(
        self,
        decoder_config: DecoderConfig | None = None,
        sim: SimConfig | None = None,
        *,
        method: str = "fbcca",
        seed: int | np.random.Generator = 0,
    ) -> None:
        self.decoder: CCADecoder = make_decoder(method, decoder_config)
        self.user = SimulatedUser(self.decoder.config, sim, seed=seed, targets=self.decoder.targets)

    @property
    def decision_time_s(self) -> float:
        return self.user.sim.gaze_shift_s + self.decoder.config.window_s

    def reset(self) -> None:
        self.user.reset()

    def decide(self, expert_action) -> BCIDecision:
        intended = self.user.choose(expert_action)
        d = self.decoder.decide(self.user.eeg(intended))
        action = self.user.selected(d.index)
        return BCIDecision(intended, d.index, d.move, action, self.decision_time_s, d.scores)


__all__ = ["BCIDecision", "SimulatedBCI", "SimulatedUser", "signal_power", "simulate_ssvep", "unit_noise"]
