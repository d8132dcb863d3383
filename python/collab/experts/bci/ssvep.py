"""The SSVEP target set (stimulus frequencies -> discrete moves) and the sine/cosine
references that CCA correlates an EEG window with (docs/bci.md).

Numpy only: importing it loads neither scipy nor torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The eight moves, in target order (target k flickers at ``frequencies(8)[k]``). A
#: MetaWorld action is ``[dx, dy, dz, gripper]`` in [-1, 1]; gripper +1 closes, -1 opens.
MOVES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z", "open", "close")

#: The stimulus band (Hz): the targets are spread evenly over it.
F_MIN_HZ = 8.0
F_MAX_HZ = 15.0

#: Gripper commands of the two gripper targets.
GRIPPER_OPEN = -1.0
GRIPPER_CLOSE = 1.0


def frequencies(n_targets: int = 8, f_min: float = F_MIN_HZ, f_max: float = F_MAX_HZ) -> np.ndarray:
    """``n_targets`` stimulus frequencies spread evenly over ``[f_min, f_max]`` Hz (8 targets:
    8, 9, ..., 15 Hz)."""
    if not 2 <= n_targets <= len(MOVES):
        raise ValueError(f"targets={n_targets}: the target set has 2 to {len(MOVES)} targets (one per move)")
    if not 0 < f_min < f_max:
        raise ValueError(f"stimulus band [{f_min}, {f_max}] Hz: need 0 < f_min < f_max")
    return np.linspace(f_min, f_max, n_targets)


@dataclass(frozen=True)
class TargetSet:
    """Stimulus frequencies and the move each one selects.

    Target ``k`` flickers at ``freqs[k]`` and selects ``MOVES[k]``: a translation of
    ``step`` (action units; MetaWorld moves the hand ``step`` cm per step at its
    ``action_scale`` of 1/100) along one axis with the gripper held, or a gripper command
    (open -1 / close +1) with no translation."""

    freqs: tuple[float, ...]
    moves: tuple[str, ...]
    step: float = 1.0

    @classmethod
    def default(cls, n_targets: int = 8, *, step: float = 1.0) -> TargetSet:
        """The first ``n_targets`` moves on `frequencies` (8: all of `MOVES` on 8..15 Hz)."""
        if not 0 < step <= 1:
            raise ValueError(f"step={step}: the move step is in (0, 1] action units")
        f = frequencies(n_targets)
        return cls(freqs=tuple(float(x) for x in f), moves=MOVES[:n_targets], step=float(step))

    def __post_init__(self) -> None:
        if len(self.freqs) != len(self.moves):
            raise ValueError(f"{len(self.freqs)} frequencies for {len(self.moves)} moves")
        unknown = [m for m in self.moves if m not in MOVES]
        if unknown:
            raise ValueError(f"unknown moves {unknown}: expected some of {MOVES}")
        if len(set(self.freqs)) != len(self.freqs):
            raise ValueError(f"frequencies {self.freqs} repeat")

    def __len__(self) -> int:
        return len(self.freqs)

    def action(self, index: int, gripper: float = GRIPPER_OPEN) -> np.ndarray:
        """The 4-d action of target ``index``; ``gripper`` is the current gripper command,
        held by the translation targets."""
        move = self.moves[index]
        a = np.zeros(4, dtype=np.float32)
        if move == "open":
            a[3] = GRIPPER_OPEN
        elif move == "close":
            a[3] = GRIPPER_CLOSE
        else:
            a["xyz".index(move[1])] = self.step if move[0] == "+" else -self.step
            a[3] = gripper
        return a

    def nearest(self, action: np.ndarray, gripper: float = GRIPPER_OPEN) -> int:
        """The target a user attends to produce ``action`` (the move a scripted expert
        chose), given the current gripper command ``gripper``:

        1. if the action's gripper command has the other sign than ``gripper`` (the expert
           opens or closes the hand) and that gripper target is in the set: that target;
        2. else the translation target nearest in direction: the largest dot product of its
           unit axis with ``(dx, dy, dz)``, i.e. the axis of the largest ``|component|`` with
           that component's sign (ties, and a zero translation: the first in target order);
        3. a set without translation targets: the gripper target matching the action's sign.
        """
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape[0] < 3:
            raise ValueError(f"action of {a.shape[0]} values: expected [dx, dy, dz(, gripper)]")
        grip = a[3] if a.shape[0] >= 4 else 0.0
        if grip != 0 and np.sign(grip) != np.sign(gripper):
            want = "close" if grip > 0 else "open"
            if want in self.moves:
                return self.moves.index(want)
        best, best_dot = None, -np.inf
        for k, move in enumerate(self.moves):
            if move in ("open", "close"):
                continue
            dot = (1.0 if move[0] == "+" else -1.0) * a["xyz".index(move[1])]
            if dot > best_dot:
                best, best_dot = k, dot
        if best is None:
            want = "close" if grip > 0 else "open"
            return self.moves.index(want) if want in self.moves else 0
        return best


def references(freqs, fs: float, n_samples: int, harmonics: int) -> np.ndarray:
    """Sine/cosine reference signals, shape ``(len(freqs), n_samples, 2 * harmonics)``:
    for target ``k``, column ``2(h-1)`` is ``sin(2 pi h f_k t)`` and column ``2h-1`` is
    ``cos(2 pi h f_k t)`` for ``h = 1..harmonics``, at ``t = i / fs``, ``i = 0..n_samples-1``.

    Raises ``ValueError`` when the highest harmonic reaches the Nyquist frequency
    (``harmonics * max(freqs) >= fs / 2``), or when ``n_samples`` is not positive."""
    f = np.atleast_1d(np.asarray(freqs, dtype=np.float64))
    check_sampling(f, fs, harmonics)
    if int(n_samples) < 1:
        raise ValueError(f"n_samples={n_samples}: need at least one sample")
    t = np.arange(int(n_samples), dtype=np.float64) / float(fs)
    h = np.arange(1, harmonics + 1, dtype=np.float64)
    phase = 2 * np.pi * f[:, None, None] * h[None, None, :] * t[None, :, None]  # (K, n, H)
    out = np.empty((f.shape[0], t.shape[0], 2 * harmonics))
    out[:, :, 0::2] = np.sin(phase)
    out[:, :, 1::2] = np.cos(phase)
    return out


def check_sampling(freqs, fs: float, harmonics: int, *, name: str = "harmonics") -> None:
    """``ValueError`` naming the parameter unless ``harmonics >= 1``, ``fs > 0`` and every
    harmonic lies below the Nyquist frequency ``fs / 2`` (``name``: the harmonics
    parameter's name in the message)."""
    f = np.atleast_1d(np.asarray(freqs, dtype=np.float64))
    if int(harmonics) != harmonics or harmonics < 1:
        raise ValueError(f"{name}={harmonics}: need an integer >= 1")
    if not fs > 0:
        raise ValueError(f"fs={fs}: the sampling rate must be > 0 Hz")
    if f.size == 0 or np.any(f <= 0):
        raise ValueError(f"frequencies {f.tolist()}: need at least one, all > 0 Hz")
    top = harmonics * float(f.max())
    if top >= fs / 2:
        raise ValueError(
            f"fs={fs:g} Hz is too low for {name}={harmonics}: harmonic {harmonics} of {f.max():g} Hz is "
            f"{top:g} Hz, at or above the Nyquist frequency fs/2 = {fs / 2:g} Hz (need fs > {2 * top:g} Hz "
            "or fewer harmonics)"
        )


__all__ = [
    "F_MAX_HZ",
    "F_MIN_HZ",
    "GRIPPER_CLOSE",
    "GRIPPER_OPEN",
    "MOVES",
    "TargetSet",
    "check_sampling",
    "frequencies",
    "references",
]
