"""SSVEP decoders: CCA and filter-bank CCA (FBCCA) against sine/cosine references
(docs/bci.md).

An EEG window is an array of shape ``(n_samples, channels)`` (time along the rows, as an LSL
chunk arrives), or a batch ``(trials, n_samples, channels)``. Neither decoder is trained.

- CCA (Lin et al. 2006): for each target k, the largest canonical correlation
  ``rho_k`` between the window X and the target's references Y_k; the decision is
  ``argmax_k rho_k``. Computed in closed form (Bjorck & Golub 1973): center X and Y_k, take
  orthonormal bases Q_X, Q_Y by QR, and the canonical correlations are the singular values of
  ``Q_X^T Q_Y``.
- FBCCA (Chen et al. 2015): band-pass the window into sub-bands n = 1..N (Chebyshev type I,
  zero-phase), ``rho_{n,k}`` the CCA correlation of sub-band n with Y_k, and
  ``score_k = sum_n w(n) rho_{n,k}^2`` with ``w(n) = n^-a + b`` (a = 1.25, b = 0.25).

numpy at import; scipy (filter design and filtering) only when an FBCCA decoder is built.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import DecoderConfig
from .ssvep import TargetSet, references


def _orthonormal_basis(a: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the (already centered) columns of ``a`` (``(..., n, p)``),
    by QR. A rank-deficient matrix (a flat channel, a channel that copies another) gets an
    SVD basis of its column space instead, padded with zero columns, so that a degenerate
    direction cannot add a spurious correlation."""
    q, r = np.linalg.qr(a)
    d = np.abs(np.diagonal(r, axis1=-2, axis2=-1))
    scale = d.max(axis=-1, keepdims=True)
    tol = max(a.shape[-2:]) * np.finfo(np.float64).eps * np.where(scale > 0, scale, 1.0)
    bad = np.any(d <= tol, axis=-1)
    if np.any(bad):
        q = q.copy()
        for idx in zip(*np.nonzero(bad), strict=True) if bad.ndim else [()]:
            u, s, _ = np.linalg.svd(a[idx], full_matrices=False)
            keep = s > max(a.shape[-2:]) * np.finfo(np.float64).eps * (s[0] if s.size and s[0] > 0 else 1.0)
            basis = np.zeros_like(u)
            basis[:, : int(keep.sum())] = u[:, keep]
            q[idx] = basis
    return q


def _centered(a: np.ndarray) -> np.ndarray:
    return a - a.mean(axis=-2, keepdims=True)


def canonical_correlations(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """All canonical correlations of ``x`` ``(..., n, p)`` and ``y`` ``(..., n, q)``
    (leading dimensions broadcast), descending, ``min(p, q)`` of them, in [0, 1]:
    the singular values of ``Q_x^T Q_y`` for orthonormal bases of the centered columns."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape[-2] != y.shape[-2]:
        raise ValueError(f"x has {x.shape[-2]} samples, y has {y.shape[-2]}: need the same rows")
    qx = _orthonormal_basis(_centered(x))
    qy = _orthonormal_basis(_centered(y))
    s = np.linalg.svd(np.swapaxes(qx, -1, -2) @ qy, compute_uv=False)
    return np.clip(s, 0.0, 1.0)


@dataclass
class Decision:
    """One decoded window: the target index, its move, and every target's score."""

    index: int
    move: str
    scores: np.ndarray


class CCADecoder:
    """Standard CCA: ``score_k = rho_1(X, Y_k)``, decision ``argmax_k``."""

    method = "cca"

    def __init__(self, config: DecoderConfig | None = None, targets: TargetSet | None = None) -> None:
        self.config = config if config is not None else DecoderConfig()
        self.targets = targets if targets is not None else TargetSet.default(self.config.targets)
        if len(self.targets) != self.config.targets:
            raise ValueError(f"targets={self.config.targets} but the target set has {len(self.targets)}")
        self.n_samples = self.config.n_samples
        refs = references(self.targets.freqs, self.config.fs, self.n_samples, self.config.harmonics)
        self._qy = _orthonormal_basis(_centered(refs))  # (K, n, 2H), computed once

    def check_windows(self, windows) -> np.ndarray:
        """``windows`` as a float64 ``(trials, n_samples, channels)`` array, or ``ValueError``
        naming the parameter the shape disagrees with."""
        w = np.asarray(windows, dtype=np.float64)
        if w.ndim == 2:
            w = w[None]
        if w.ndim != 3:
            raise ValueError(
                f"EEG of shape {np.shape(windows)}: expected (n_samples, channels) or (trials, n_samples, channels)"
            )
        c = self.config
        if w.shape[2] != c.channels:
            raise ValueError(
                f"EEG window has {w.shape[2]} channels but the decoder has channels={c.channels} "
                f"(windows are (n_samples, channels): {w.shape[1]} x {w.shape[2]})"
            )
        if w.shape[1] != self.n_samples:
            raise ValueError(
                f"EEG window has {w.shape[1]} samples but window={c.window_s:g} s at fs={c.fs:g} Hz is "
                f"{self.n_samples} samples"
            )
        if not np.all(np.isfinite(w)):
            raise ValueError("EEG window has NaN or infinite samples")
        return w

    def _rho(self, w: np.ndarray) -> np.ndarray:
        """``(trials, K)`` first canonical correlations of already checked windows."""
        qx = _orthonormal_basis(_centered(w))  # (T, n, C)
        m = np.swapaxes(qx, -1, -2)[:, None] @ self._qy[None]  # (T, K, C, 2H)
        return np.clip(np.linalg.svd(m, compute_uv=False)[..., 0], 0.0, 1.0)

    def scores(self, windows) -> np.ndarray:
        """``(trials, K)`` target scores (CCA: the first canonical correlation)."""
        return self._rho(self.check_windows(windows))

    def predict(self, windows) -> np.ndarray:
        """``(trials,)`` decoded target indices."""
        return np.argmax(self.scores(windows), axis=-1)

    def decide(self, window) -> Decision:
        """One window ``(n_samples, channels)`` -> its `Decision`."""
        s = self.scores(window)[0]
        k = int(np.argmax(s))
        return Decision(index=k, move=self.targets.moves[k], scores=s)


class FBCCADecoder(CCADecoder):
    """Filter-bank CCA: ``score_k = sum_n w(n) * rho_1(X_n, Y_k)^2`` over the sub-bands X_n
    of the window (`DecoderConfig.fb_edges`, Chebyshev type I designed by ``cheb1ord``:
    at most 3 dB ripple in the pass band, 40 dB in the stop band, 0.5 dB ripple, applied
    forward and backward by ``sosfiltfilt``: zero phase)."""

    method = "fbcca"

    def __init__(self, config: DecoderConfig | None = None, targets: TargetSet | None = None) -> None:
        super().__init__(config, targets)
        from scipy import signal

        self._signal = signal
        c = self.config
        self.weights = c.fb_weights()
        self.sos = []
        for pass_lo, pass_hi, stop_lo, stop_hi in c.fb_edges():
            order, wn = signal.cheb1ord([pass_lo, pass_hi], [stop_lo, stop_hi], gpass=3, gstop=40, fs=c.fs)
            self.sos.append(signal.cheby1(order, 0.5, wn, btype="bandpass", output="sos", fs=c.fs))

    def subbands(self, windows) -> np.ndarray:
        """``(bands, trials, n_samples, channels)``: the checked windows, band-passed."""
        w = self.check_windows(windows)
        return np.stack([self._signal.sosfiltfilt(sos, w, axis=1) for sos in self.sos])

    def band_correlations(self, windows) -> np.ndarray:
        """``(trials, bands, K)``: ``rho_{n,k}``, each sub-band's first canonical correlation."""
        return np.stack([self._rho(b) for b in self.subbands(windows)], axis=1)

    def scores(self, windows) -> np.ndarray:
        rho = self.band_correlations(windows)
        return np.einsum("n,tnk->tk", self.weights, rho**2)


DECODERS = {"cca": CCADecoder, "fbcca": FBCCADecoder}


def make_decoder(method: str, config: DecoderConfig | None = None, targets: TargetSet | None = None) -> CCADecoder:
    """``"cca"`` or ``"fbcca"`` -> the decoder."""
    try:
        cls = DECODERS[method]
    except KeyError:
        raise ValueError(f"method={method!r}: expected one of {sorted(DECODERS)}") from None
    return cls(config, targets)


__all__ = ["CCADecoder", "DECODERS", "Decision", "FBCCADecoder", "canonical_correlations", "make_decoder"]
