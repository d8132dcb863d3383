"""``collab bci evaluate``: CCA and FBCCA on the same simulated trials; accuracy and ITR."""

from __future__ import annotations

import dataclasses
import json
import time
from typing import Any

import numpy as np

from .config import BCIEvaluateConfig
from .decode import make_decoder
from .metrics import accuracy, itr_bits_per_min
from .simulate import simulate_ssvep

METHODS = ("cca", "fbcca")


def simulate_trials(cfg: BCIEvaluateConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(windows (trials, n_samples, channels), intended (trials,))``: trial ``i`` attends
    target ``i % targets``; phases and noise from ``cfg.seed``."""
    d, s = cfg.decoder, cfg.sim
    intended = np.arange(cfg.trials) % d.targets
    rng = np.random.default_rng(cfg.seed)
    windows = simulate_ssvep(
        d.freqs()[intended],
        fs=d.fs,
        n_samples=d.n_samples,
        channels=d.channels,
        snr_db=s.snr_db,
        rng=rng,
        harmonics=s.signal_harmonics,
        decay=s.harmonic_decay,
        noise_exponent=s.noise_exponent,
    )
    return windows, intended


def evaluate(cfg: BCIEvaluateConfig) -> dict[str, Any]:
    """``{"cca": {...}, "fbcca": {...}, "config": {...}}``: per method the accuracy, the ITR
    (bits/min, decision time = window + gaze shift), correct / trials and the decoding time."""
    windows, intended = simulate_trials(cfg)
    decision_time = cfg.decoder.window_s + cfg.sim.gaze_shift_s
    out: dict[str, Any] = {}
    for method in METHODS:
        dec = make_decoder(method, cfg.decoder)
        t0 = time.perf_counter()
        pred = dec.predict(windows)
        elapsed = time.perf_counter() - t0
        acc = accuracy(pred, intended)
        out[method] = {
            "accuracy": acc,
            "itr_bits_min": itr_bits_per_min(acc, cfg.decoder.targets, decision_time),
            "correct": int(np.sum(pred == intended)),
            "trials": int(cfg.trials),
            "decode_ms_per_trial": 1000.0 * elapsed / cfg.trials,
        }
    out["config"] = {
        **dataclasses.asdict(cfg.decoder),
        **dataclasses.asdict(cfg.sim),
        "trials": cfg.trials,
        "seed": cfg.seed,
        "n_samples": cfg.decoder.n_samples,
        "freqs_hz": [float(f) for f in cfg.decoder.freqs()],
        "moves": list(make_decoder("cca", cfg.decoder).targets.moves),
        "decision_time_s": decision_time,
        "snr_definition": "signal power over noise power per channel, in dB",
    }
    return out


def table(result: dict[str, Any]) -> str:
    c = result["config"]
    lines = [
        f"SSVEP, {c['targets']} targets ({', '.join(f'{f:g}' for f in c['freqs_hz'])} Hz), {c['channels']} channels "
        f"at {c['fs']:g} Hz, {c['window_s']:g} s windows, {c['harmonics']} harmonics; simulated SNR "
        f"{c['snr_db']:g} dB per channel, {c['trials']} trials, seed {c['seed']}",
        f"{'method':<8} {'accuracy':>9} {'correct':>9} {'ITR (bits/min)':>15} {'ms/trial':>9}",
    ]
    for m in METHODS:
        r = result[m]
        lines.append(
            f"{m:<8} {r['accuracy']:>9.3f} {r['correct']:>4}/{r['trials']:<4} {r['itr_bits_min']:>15.2f} "
            f"{r['decode_ms_per_trial']:>9.2f}"
        )
    lines.append(f"decision time {c['decision_time_s']:g} s (window + gaze shift); ITR: Wolpaw (docs/bci.md)")
    return "\n".join(lines)


def run_command(cfg: BCIEvaluateConfig, *, as_json: bool = False) -> int:
    result = evaluate(cfg)
    print(json.dumps(result, indent=2) if as_json else table(result))
    return 0


__all__ = ["METHODS", "evaluate", "run_command", "simulate_trials", "table"]
