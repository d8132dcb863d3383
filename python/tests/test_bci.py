"""The SSVEP BCI's signal processing (collab.experts.bci, docs/bci.md): targets and
references, CCA / FBCCA on simulated EEG, agreement with scikit-learn's CCA, the simulator's
SNR, Wolpaw's ITR, bad input, and ``collab bci evaluate``.

The stated operating point: 8 targets (8..15 Hz), 8 channels at 128 Hz, 2 s windows,
3 reference harmonics, simulated SSVEP of 3 harmonics (amplitude ratio 0.5) in white
Gaussian noise at -10 dB per channel (signal power over noise power in each channel).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from collab import cli
from collab.experts.bci import (
    BCIEvaluateConfig,
    CCADecoder,
    DecoderConfig,
    FBCCADecoder,
    SimConfig,
    SimulatedBCI,
    TargetSet,
    canonical_correlations,
    frequencies,
    itr_bits_per_min,
    references,
    signal_power,
    simulate_ssvep,
    wolpaw_bits,
)
from collab.experts.bci.evaluate import evaluate

SNR_DB = -10.0  # the stated SNR of the accuracy tests


def _trials(n: int, snr_db: float, seed: int, cfg: DecoderConfig | None = None, **kw) -> tuple[np.ndarray, np.ndarray]:
    cfg = cfg or DecoderConfig()
    y = np.arange(n) % cfg.targets
    x = simulate_ssvep(
        cfg.freqs()[y],
        fs=cfg.fs,
        n_samples=cfg.n_samples,
        channels=cfg.channels,
        snr_db=snr_db,
        rng=np.random.default_rng(seed),
        **kw,
    )
    return x, y


# --- targets and references ---------------------------------------------------------------


def test_eight_targets_between_8_and_15_hz_map_to_the_eight_moves():
    ts = TargetSet.default()
    assert ts.freqs == (8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0)
    assert ts.moves == ("+x", "-x", "+y", "-y", "+z", "-z", "open", "close")
    np.testing.assert_array_equal(ts.action(0, gripper=1.0), [1, 0, 0, 1])  # +x, gripper held closed
    np.testing.assert_array_equal(ts.action(3, gripper=-1.0), [0, -1, 0, -1])
    np.testing.assert_array_equal(ts.action(6, gripper=1.0), [0, 0, 0, -1])  # open: no translation
    np.testing.assert_array_equal(ts.action(7), [0, 0, 0, 1])
    np.testing.assert_allclose(TargetSet.default(step=0.5).action(5), [0, 0, -0.5, -1])
    np.testing.assert_allclose(frequencies(4), [8, 8 + 7 / 3, 8 + 14 / 3, 15])


def test_the_nearest_target_of_an_experts_move():
    ts = TargetSet.default()
    m = lambda a, g=-1.0: ts.moves[ts.nearest(np.array(a), g)]
    assert m([0.3, -0.8, 0.1, -1.0]) == "-y"  # largest component, its sign; gripper unchanged
    assert m([0.2, 0.1, -0.5, -1.0]) == "-z"
    assert m([0.9, 0.0, 0.0, 1.0]) == "close"  # the expert closes an open hand
    assert m([0.9, 0.0, 0.0, 1.0], g=1.0) == "+x"  # already closed: the move
    assert m([0.0, 0.0, 0.0, -1.0], g=1.0) == "open"
    assert m([0.0, 0.0, 0.0, -1.0]) == "+x"  # nothing to do: the first translation target
    assert TargetSet.default(4).moves[TargetSet.default(4).nearest(np.array([0, 0, -1.0, 1.0]))] == "+x"  # no z


def test_references_are_sines_and_cosines_of_each_harmonic():
    r = references([8.0, 10.0], fs=128.0, n_samples=256, harmonics=3)
    assert r.shape == (2, 256, 6)
    t = np.arange(256) / 128.0
    np.testing.assert_allclose(r[1, :, 2], np.sin(2 * np.pi * 20.0 * t), atol=1e-12)
    np.testing.assert_allclose(r[1, :, 3], np.cos(2 * np.pi * 20.0 * t), atol=1e-12)
    np.testing.assert_allclose(r[0, :, 4], np.sin(2 * np.pi * 24.0 * t), atol=1e-12)
    # Whole periods in 2 s: the columns are orthogonal.
    g = r[0].T @ r[0] / 128.0
    np.testing.assert_allclose(g, np.eye(6), atol=1e-9)


# --- CCA and FBCCA on simulated EEG ----------------------------------------------------------


def test_cca_and_fbcca_decode_simulated_ssvep_at_the_stated_snr():
    """2 s windows, 8 targets, 8 channels, -10 dB per channel: CCA >= 90% (measured 100%),
    FBCCA within 3 points of it; ITR from the accuracy and the 2 s decision time."""
    r = evaluate(BCIEvaluateConfig(sim=SimConfig(snr_db=SNR_DB), trials=160, seed=0))
    cca, fb = r["cca"], r["fbcca"]
    assert cca["accuracy"] >= 0.90, r
    assert fb["accuracy"] >= cca["accuracy"] - 0.03, r
    for m in (cca, fb):
        assert m["itr_bits_min"] == pytest.approx(itr_bits_per_min(m["accuracy"], 8, 2.0))
    assert r["config"]["snr_db"] == SNR_DB and r["config"]["n_samples"] == 256


def test_accuracy_falls_to_chance_without_signal():
    """Control: the decoders read the EEG, not the labels; at -35 dB they are near chance (1/8)."""
    x, y = _trials(160, -35.0, seed=5)
    for dec in (CCADecoder(), FBCCADecoder()):
        assert np.mean(dec.predict(x) == y) < 0.3


def test_fbcca_beats_cca_in_one_over_f_noise():
    """In 1/f^1.5 background noise (EEG-like: most noise under the fundamental, little at the
    harmonics) the filter bank's harmonic sub-bands pay: at -18 dB FBCCA beats CCA."""
    r = evaluate(BCIEvaluateConfig(sim=SimConfig(snr_db=-18.0, noise_exponent=1.5), trials=160, seed=0))
    assert r["fbcca"]["accuracy"] >= r["cca"]["accuracy"] + 0.05, r


def test_fbcca_weights_and_sub_bands_are_chen_et_al():
    d = FBCCADecoder()
    np.testing.assert_allclose(d.weights, [n**-1.25 + 0.25 for n in range(1, 6)])
    assert [e[0] for e in d.config.fb_edges()] == [6.0, 14.0, 22.0, 30.0, 38.0]
    assert all(e[1] < 64 for e in d.config.fb_edges())  # below Nyquist at 128 Hz
    x, _ = _trials(3, SNR_DB, seed=1)
    rho = d.band_correlations(x)
    np.testing.assert_allclose(d.scores(x), np.einsum("n,tnk->tk", d.weights, rho**2))


@pytest.mark.parametrize("snr_db", [SNR_DB, -16.0])
def test_cca_matches_scikit_learns_cca(snr_db):
    """The first canonical correlation of every (window, target) pair agrees with
    scikit-learn's iterative (NIPALS) CCA, and so do the decisions."""
    from sklearn.cross_decomposition import CCA

    cfg = DecoderConfig()
    x, _ = _trials(24, snr_db, seed=3, cfg=cfg)
    refs = references(cfg.freqs(), cfg.fs, cfg.n_samples, cfg.harmonics)
    ours = CCADecoder(cfg).scores(x)
    theirs = np.empty_like(ours)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a NIPALS run that did not converge fails the test
        for i in range(x.shape[0]):
            for k in range(refs.shape[0]):
                u, v = CCA(n_components=1, max_iter=5000, tol=1e-12).fit_transform(x[i], refs[k])
                theirs[i, k] = abs(np.corrcoef(u[:, 0], v[:, 0])[0, 1])
    assert np.max(np.abs(ours - theirs)) < 1e-3
    assert np.mean(ours.argmax(1) == theirs.argmax(1)) >= 0.95


def test_canonical_correlations_of_known_cases():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((200, 3))
    # y spans x's columns (plus an offset): every canonical correlation is 1.
    y = x @ rng.standard_normal((3, 3)) + 5.0
    np.testing.assert_allclose(canonical_correlations(x, y), [1, 1, 1], atol=1e-10)
    # One shared direction.
    z = np.column_stack([x[:, 0] + 0.0 * x[:, 1], rng.standard_normal(200)])
    s = canonical_correlations(x, z)
    assert s[0] == pytest.approx(1.0, abs=1e-10) and s[1] < 0.3


def test_a_flat_or_duplicated_channel_adds_no_spurious_correlation():
    x, _ = _trials(4, SNR_DB, seed=2, cfg=DecoderConfig(channels=6))
    bad = np.concatenate([x, np.zeros_like(x[..., :1]), x[..., :1]], axis=-1)  # flat + a copy of channel 0
    a = CCADecoder(DecoderConfig(channels=6)).scores(x)
    b = CCADecoder(DecoderConfig(channels=8)).scores(bad)
    np.testing.assert_allclose(a, b, atol=1e-9)


# --- the simulator and the simulated user --------------------------------------------------


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_the_simulated_snr_is_signal_power_over_noise_power_per_channel(beta):
    kw = dict(fs=128.0, n_samples=256, channels=8, harmonics=3, decay=0.5, noise_exponent=beta)
    f = np.full(200, 11.0)
    clean = simulate_ssvep(f, snr_db=math.inf, rng=np.random.default_rng(7), **kw)
    noisy = simulate_ssvep(f, snr_db=-10.0, rng=np.random.default_rng(7), **kw)  # same phases, then noise
    noise = noisy - clean
    assert np.mean(clean**2) == pytest.approx(signal_power(3, 0.5), rel=0.01)  # (1 + 1/4 + 1/16) / 2
    ps, pn = np.mean(clean**2, axis=(0, 1)), np.mean(noise**2, axis=(0, 1))
    np.testing.assert_allclose(10 * np.log10(ps / pn), -10.0, atol=0.15)  # each channel


def test_the_simulated_bci_attends_the_experts_move_and_answers_a_window_late():
    bci = SimulatedBCI(DecoderConfig(), SimConfig(snr_db=SNR_DB, gaze_shift_s=0.5), method="cca", seed=0)
    script = [[0.2, 0.9, 0, -1], [0, 0, -1, -1], [0, 0, 0, 1], [0.1, 0, 0.8, 1], [0, 0, 0, -1], [-1, 0.3, 0, -1]]
    got = [bci.decide(np.array(a, dtype=np.float32)) for a in script]
    assert [d.move for d in got] == ["+y", "-z", "close", "+z", "open", "-x"]
    assert all(d.correct and d.latency_s == 2.5 for d in got)
    np.testing.assert_array_equal(got[3].action, [0, 0, 1, 1])  # +z holds the closed gripper
    assert bci.decision_time_s == 2.5


# --- metrics -------------------------------------------------------------------------------


def test_wolpaw_itr_against_a_hand_computation():
    # N = 8, P = 0.9, T = 2 s: B = log2 8 + 0.9 log2 0.9 + 0.1 log2(0.1 / 7)
    #   = 3 - 0.136803 - 0.612928 = 2.250269 bits; ITR = B * 60 / 2 = 67.508 bits/min.
    assert wolpaw_bits(0.9, 8) == pytest.approx(2.250269, abs=1e-6)
    assert itr_bits_per_min(0.9, 8, 2.0) == pytest.approx(67.508, abs=1e-3)
    assert itr_bits_per_min(0.9, 8, 2.5) == pytest.approx(54.006, abs=1e-3)  # + 0.5 s gaze shift
    assert itr_bits_per_min(1.0, 8, 2.0) == 90.0  # log2 8 * 30
    assert wolpaw_bits(1 / 8, 8) == 0.0 and wolpaw_bits(0.05, 8) == 0.0  # at or below chance
    with pytest.raises(ValueError, match="decision time"):
        itr_bits_per_min(0.9, 8, 0.0)


# --- bad input -----------------------------------------------------------------------------


def test_bad_input_names_the_parameter_and_the_reason():
    dec = CCADecoder()
    with pytest.raises(ValueError, match=r"4 channels but the decoder has channels=8"):
        dec.scores(np.zeros((256, 4)))
    with pytest.raises(ValueError, match=r"100 samples but window=2 s at fs=128 Hz is 256 samples"):
        dec.scores(np.zeros((100, 8)))
    with pytest.raises(ValueError, match=r"NaN"):
        dec.scores(np.full((256, 8), np.nan))
    with pytest.raises(ValueError, match=r"window=0.1 s is shorter than one period of the lowest target \(8 Hz"):
        DecoderConfig(window_s=0.1)
    with pytest.raises(ValueError, match=r"fs=80 Hz is too low for harmonics=3: .* 45 Hz, at or above the Nyquist"):
        DecoderConfig(fs=80.0)
    with pytest.raises(ValueError, match=r"targets=9: the target set has 2 to 8 targets"):
        DecoderConfig(targets=9)
    with pytest.raises(ValueError, match=r"fs=64 Hz is too low for signal_harmonics=3"):
        BCIEvaluateConfig(decoder=DecoderConfig(fs=64.0, harmonics=1, fb_bands=2))
    with pytest.raises(ValueError, match=r"fb_bands=8 .* sub-band 8 would start at 62 Hz"):
        DecoderConfig(fb_bands=8)


def test_the_cli_refuses_bad_values_with_the_reason(capsys):
    with pytest.raises(SystemExit, match="2"):  # argparse's usage error
        cli.parse(["bci", "evaluate", "--fs", "60"])
    assert "collab bci evaluate: error: fs=60 Hz is too low for harmonics=3" in capsys.readouterr().err


# --- collab bci evaluate -------------------------------------------------------------------


def test_the_cli_flags_build_the_config():
    name, a = cli.parse(
        "bci evaluate --targets 6 --window 1.5 --snr-db -12 --trials 30 --fs 256 --channels 4 "
        "--harmonics 2 --seed 9 --json".split()
    )
    assert name == "bci evaluate" and a["output"].json
    assert a["bci"] == BCIEvaluateConfig(
        decoder=DecoderConfig(targets=6, window_s=1.5, fs=256.0, channels=4, harmonics=2),
        sim=SimConfig(snr_db=-12.0),
        trials=30,
        seed=9,
    )
    assert cli.parse(["bci", "evaluate"])[1]["bci"] == BCIEvaluateConfig()


def test_collab_bci_evaluate_json(subprocess_env):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "collab",
            "bci",
            "evaluate",
            "--targets",
            "8",
            "--window",
            "2.0",
            "--snr-db",
            "-10",
            "--trials",
            "16",
            "--json",
        ],
        env=subprocess_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert set(r) == {"cca", "fbcca", "config"}
    for m in ("cca", "fbcca"):
        assert {"accuracy", "itr_bits_min"} <= set(r[m]) and 0 <= r[m]["accuracy"] <= 1
    assert r["config"]["targets"] == 8 and r["config"]["window_s"] == 2.0 and r["config"]["trials"] == 16
    assert r["config"]["freqs_hz"] == [8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0]


def test_importing_the_cli_loads_neither_scipy_nor_torch(subprocess_env):
    code = "import sys, collab.cli, collab.experts.bci; print(sorted({m.split('.')[0] for m in sys.modules}))"
    out = subprocess.run([sys.executable, "-c", code], env=subprocess_env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    top = out.stdout
    assert "'scipy'" not in top and "'torch'" not in top and "'sklearn'" not in top


# --- the LSL inlet, against real LSL outlets on this machine (pylsl ships liblsl) ---------


def _outlet(name: str, channels: int, rate: float):
    pylsl = pytest.importorskip("pylsl")
    info = pylsl.StreamInfo(name, "EEG", channels, rate, "float32", f"{name}-{os.getpid()}")
    return pylsl.StreamOutlet(info)


def test_an_lsl_stream_of_the_wrong_channel_count_or_rate_is_refused():
    from collab.experts.bci.lsl import LSLInlet, StreamMismatch

    tag = f"collab-test-{os.getpid()}"
    cases = [
        (4, 128.0, r"has 4 channels but the decoder has channels=8"),
        (8, 256.0, r"samples at 256 Hz but the decoder has fs=128 Hz"),
        (8, 0.0, r"irregular sampling rate"),
    ]
    for k, (channels, rate, msg) in enumerate(cases):
        out = _outlet(f"{tag}-{k}", channels, rate)
        with pytest.raises(StreamMismatch, match=msg):
            LSLInlet(DecoderConfig(), name=f"{tag}-{k}", timeout_s=5.0)
        del out
    with pytest.raises(TimeoutError, match=r"no LSL stream with name='nobody-streams-this'"):
        LSLInlet(DecoderConfig(), name="nobody-streams-this", timeout_s=0.2)


def test_the_lsl_inlet_assembles_decodable_windows():
    from collab.experts.bci.lsl import LSLInlet

    name = f"collab-test-eeg-{os.getpid()}"
    out = _outlet(name, 8, 128.0)
    inlet = LSLInlet(DecoderConfig(), name=name, timeout_s=5.0)
    inlet.inlet.open_stream(timeout=5.0)
    x, _ = _trials(2, SNR_DB, seed=4)  # targets 0 and 1: 2 x 256 samples
    for trial in x:
        out.push_chunk(trial.astype(np.float32).tolist())
    first = inlet.window(timeout_s=10.0)
    assert first.shape == (256, 8)
    # Float32 on the wire: the window is the pushed samples, rounded.
    np.testing.assert_allclose(first, x[0].astype(np.float32), rtol=0, atol=0)
    assert CCADecoder().decide(first).move == "+x"  # target 0 (8 Hz)
    second = inlet.window(timeout_s=10.0)
    assert CCADecoder().decide(second).move == "-x"  # target 1 (9 Hz): only samples after the first window
    with pytest.raises(TimeoutError, match=r"0 of 256 samples after 0.2 s"):
        inlet.window(timeout_s=0.2)  # nothing more was pushed
    inlet.close()


def test_the_lsl_expert_decides_from_the_samples_after_its_request():
    """`bci-lsl` against a real outlet streaming in real time: samples from before a request
    are flushed; the window pulled after it is decoded into that target's move; a cancel
    ends a pending decision; flags build it from the CLI, and bci-sim-only flags are refused."""
    import threading
    import time

    from collab import cli
    from collab.experts import make_expert
    from collab.experts.bci.ssvep import TargetSet
    from collab.types import Observation

    name = f"collab-test-lsl-expert-{os.getpid()}"
    out = _outlet(name, 8, 128.0)
    attended = {"target": 6}  # "open" first: the samples the expert must not see
    x, _ = _trials(8, SNR_DB, seed=9)  # one 2 s window per target
    stop = threading.Event()

    def stream() -> None:
        # Real time, in 1/8 s chunks: 16 samples of the attended target's trial, cycling.
        k = 0
        while not stop.is_set():
            trial = x[attended["target"]]
            i = (k * 16) % trial.shape[0]
            out.push_chunk(trial[i : i + 16].astype(np.float32).tolist())
            k += 1
            time.sleep(16 / 128.0)

    expert = make_expert("bci-lsl", window_s=2.0, stream=name, method="cca", timeout_s=5.0)
    assert expert.kind == "bci" and expert.asynchronous
    pusher = threading.Thread(target=stream, daemon=True)
    pusher.start()
    try:
        expert.inlet.inlet.open_stream(timeout=5.0)
        t0 = time.monotonic()
        while expert.inlet.inlet.samples_available() < 48:  # "open" samples queue up first
            assert time.monotonic() - t0 < 10, "no samples from the outlet"
            time.sleep(0.02)
        attended["target"] = 2  # then the user attends +y
        obs = Observation(state=np.zeros(4, np.float32), images={}, task="reach-v3", instruction="", sim_state=None)
        expert.request(obs)
        answer = expert.wait(timeout=15.0)
        assert answer is not None and answer.info["decoded"] == "+y", answer
        np.testing.assert_array_equal(answer.action, TargetSet.default().action(2))
        assert answer.latency_s >= 1.9  # a 2 s window pulled after the request
        expert.request(obs)
        assert expert.pending and expert.cancel() and not expert.pending
    finally:
        stop.set()
        pusher.join()
        expert.close()
    _, a = cli.parse(["run", "--expert", "bci-lsl", "--bci-stream", "cap-1", "--bci-window", "1.5"])
    assert a["config"].expert_kwargs == {"window_s": 1.5, "method": "fbcca", "stream": "cap-1"}
    for bad in (
        ["run", "--expert", "bci-lsl", "--bci-snr-db", "-5"],
        ["run", "--expert", "bci-sim", "--bci-stream", "x"],
    ):
        with pytest.raises(SystemExit, match="2"):
            cli.parse(bad)
