"""A Lab Streaming Layer inlet for real headsets (``pylsl``, imported when an inlet opens).

It finds an EEG stream, refuses one whose channel count or nominal rate differs from the
decoder's (`StreamMismatch`, naming both), and assembles decision windows ``(n_samples,
channels)`` from pulled chunks; `LSLBCIExpert` (``bci-lsl``) decides from them. Tested
against real LSL outlets on loopback; not yet against a headset.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from ...types import Observation
from ..base import ExpertAnswer
from ..threaded import ThreadedExpert
from .config import DecoderConfig
from .decode import make_decoder
from .ssvep import GRIPPER_OPEN


class StreamMismatch(ValueError):
    """An LSL stream whose channel count or sampling rate is not the decoder's."""


def check_stream(channels: int, nominal_srate: float, config: DecoderConfig, *, name: str = "") -> None:
    """``StreamMismatch`` unless the stream has ``config.channels`` channels at ``config.fs``
    Hz (a nominal rate of 0 is LSL's irregular rate: refused, the decoder needs a fixed one)."""
    label = f"LSL stream {name!r}" if name else "LSL stream"
    if int(channels) != config.channels:
        raise StreamMismatch(f"{label} has {int(channels)} channels but the decoder has channels={config.channels}")
    rate = float(nominal_srate)
    if rate <= 0:
        raise StreamMismatch(
            f"{label} has an irregular sampling rate (nominal 0 Hz); the decoder needs fs={config.fs:g} Hz"
        )
    if abs(rate - config.fs) > 1e-6 * config.fs:
        raise StreamMismatch(f"{label} samples at {rate:g} Hz but the decoder has fs={config.fs:g} Hz")


def _pylsl() -> Any:
    try:
        import pylsl
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("the LSL inlet needs pylsl (pip install pylsl), which is not installed") from e
    return pylsl


class LSLInlet:
    """The first LSL stream of type ``stream_type`` (and ``name``, when given), checked
    against ``config``; `window` returns the latest ``config.n_samples`` samples."""

    def __init__(
        self,
        config: DecoderConfig | None = None,
        *,
        stream_type: str = "EEG",
        name: str | None = None,
        timeout_s: float = 5.0,
    ) -> None:
        self.config = config if config is not None else DecoderConfig()
        pylsl = _pylsl()
        prop, value = ("name", name) if name else ("type", stream_type)
        streams = pylsl.resolve_byprop(prop, value, timeout=timeout_s)
        if not streams:
            raise TimeoutError(f"no LSL stream with {prop}={value!r} found within {timeout_s:g} s")
        info = streams[0]
        check_stream(info.channel_count(), info.nominal_srate(), self.config, name=info.name())
        self.name = info.name()
        self.inlet = pylsl.StreamInlet(info, max_buflen=max(1, int(np.ceil(2 * self.config.window_s))))
        self._buf = np.zeros((0, self.config.channels))

    def flush(self) -> None:
        """Drops every sample received so far: the next window starts now."""
        self.inlet.flush()
        self._buf = np.zeros((0, self.config.channels))

    def window(self, timeout_s: float = 10.0, cancelled: threading.Event | None = None) -> np.ndarray | None:
        """The newest ``(n_samples, channels)`` window: pulls chunks until enough samples
        have arrived since the last window (``TimeoutError`` after ``timeout_s`` s without);
        None as soon as ``cancelled`` is set."""
        import time

        n = self.config.n_samples
        deadline = time.monotonic() + timeout_s
        while self._buf.shape[0] < n:
            if cancelled is not None and cancelled.is_set():
                return None
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(
                    f"LSL stream {self.name!r}: {self._buf.shape[0]} of {n} samples after {timeout_s:g} s"
                )
            # Short pulls, so a cancel is seen within a fraction of a second.
            chunk, _stamps = self.inlet.pull_chunk(timeout=min(left, 0.1), max_samples=n)
            if chunk:
                c = np.asarray(chunk, dtype=np.float64)
                if c.ndim != 2 or c.shape[1] != self.config.channels:
                    raise StreamMismatch(f"LSL stream {self.name!r} sent a chunk of shape {c.shape}")
                self._buf = np.concatenate([self._buf, c])[-n:]
        out, self._buf = self._buf, np.zeros((0, self.config.channels))
        return out

    def close(self) -> None:
        self.inlet.close_stream()


class LSLBCIExpert(ThreadedExpert):
    """A headset on Lab Streaming Layer as an asynchronous expert (``bci-lsl``, kind
    ``"bci"``): at each request the inlet is flushed (samples from before the request are
    not the user's answer to it), the next ``window_s`` of EEG is pulled and decoded (FBCCA
    or CCA), and the decoded target's move is the action (`TargetSet.action`, the gripper
    command held by translations). The latency is the window plus the decoding, measured."""

    kind = "bci"

    def __init__(
        self,
        window_s: float | None = None,
        *,
        stream: str | None = None,
        stream_type: str = "EEG",
        method: str = "fbcca",
        decoder: DecoderConfig | None = None,
        timeout_s: float = 5.0,
        operator_id: str = "",
    ) -> None:
        super().__init__()
        decoder = DecoderConfig.with_window(decoder, window_s)
        self.operator_id = operator_id or (stream or stream_type)
        self.decoder = make_decoder(method, decoder)
        self.inlet = LSLInlet(decoder, stream_type=stream_type, name=stream, timeout_s=timeout_s)
        self.window_timeout_s = max(10.0, 4 * decoder.window_s)
        self.gripper = GRIPPER_OPEN

    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        self.cancel()
        self.gripper = GRIPPER_OPEN

    def prepare(self, observation: Observation) -> None:
        self.inlet.flush()

    def decide(self, payload: None, cancelled: threading.Event) -> ExpertAnswer | None:
        w = self.inlet.window(self.window_timeout_s, cancelled)
        if w is None:
            return None
        d = self.decoder.decide(w)
        action = self.decoder.targets.action(d.index, self.gripper)
        if d.move in ("open", "close"):
            self.gripper = float(action[3])
        return ExpertAnswer(action=action, info={"decoded": d.move, "stream": self.inlet.name})

    def close(self) -> None:
        super().close()
        self.inlet.close()


__all__ = ["LSLBCIExpert", "LSLInlet", "StreamMismatch", "check_stream"]
