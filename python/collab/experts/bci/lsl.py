"""A Lab Streaming Layer inlet for real headsets (``pylsl``, imported when an inlet opens).

Minimal so far: it finds an EEG stream, refuses one whose channel count or nominal rate
differs from the decoder's (`StreamMismatch`, naming both), and assembles decision windows
``(n_samples, channels)`` from pulled chunks. Tested against real LSL outlets on loopback;
not yet against a headset.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .config import DecoderConfig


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

    def window(self, timeout_s: float = 10.0) -> np.ndarray:
        """The newest ``(n_samples, channels)`` window: pulls chunks until enough samples
        have arrived since the last window (``TimeoutError`` after ``timeout_s`` s without)."""
        import time

        n = self.config.n_samples
        deadline = time.monotonic() + timeout_s
        while self._buf.shape[0] < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(
                    f"LSL stream {self.name!r}: {self._buf.shape[0]} of {n} samples after {timeout_s:g} s"
                )
            chunk, _stamps = self.inlet.pull_chunk(timeout=min(left, 1.0), max_samples=n)
            if chunk:
                c = np.asarray(chunk, dtype=np.float64)
                if c.ndim != 2 or c.shape[1] != self.config.channels:
                    raise StreamMismatch(f"LSL stream {self.name!r} sent a chunk of shape {c.shape}")
                self._buf = np.concatenate([self._buf, c])[-n:]
        out, self._buf = self._buf, np.zeros((0, self.config.channels))
        return out

    def close(self) -> None:
        self.inlet.close_stream()


__all__ = ["LSLInlet", "StreamMismatch", "check_stream"]
