"""The asynchronous (BCI) expert in the runner: the policy acts while a decision is pending,
pending decisions at an episode's end are dropped and recorded, pure BCI control against
BCI + policy in wall time, and the recordings ingest (docs/bci.md, "Asynchronous experts").

Decisions take real wall time (0.2 s windows here; 2 s on the command line by default)."""

from __future__ import annotations

import json
import os
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

from collab import cli
from collab.experts import ExpertAnswer, ThreadedExpert, make_expert
from collab.experts.bci import BCICompareConfig
from collab.record import read_recording
from collab.runner import EnvConfig, RecordConfig, RunConfig
from collab.runner.async_expert import DECISION_TOPIC
from collab.types import Observation

REPO_ROOT = Path(__file__).resolve().parents[2]
COLLAB_DATA = Path(os.environ.get("COLLAB_DATA_BIN", REPO_ROOT / "target" / "release" / "collab-data"))
WINDOW = 0.2  # s: CCA reads 0.2 s at 10 dB per channel without error; FBCCA's filters need longer windows
BCI = {"window_s": WINDOW, "snr_db": 10.0, "method": "cca"}


def collab_data(*args) -> subprocess.CompletedProcess:
    if not COLLAB_DATA.exists():
        pytest.fail(f"{COLLAB_DATA} is missing: run scripts/setup.sh (it builds the workspace)")
    p = subprocess.run([str(COLLAB_DATA), *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return p


def decision_events(path) -> tuple[object, list]:
    rec = read_recording(path)
    assert not rec.truncated, rec.error
    (episode,) = rec.complete_episodes
    return episode, [d for d in rec.diagnostics if d.topic == DECISION_TOPIC]


# ------------------------------------------------------------------------ ThreadedExpert alone
class GatedExpert(ThreadedExpert):
    """Payload "gate": decides when the test opens ``gate``; "cancel": waits for nothing but
    a cancel."""

    kind = "gated"

    def __init__(self, *, fail: bool = False) -> None:
        super().__init__()
        self.gate, self.started, self.finished = threading.Event(), threading.Event(), threading.Event()
        self.fail = fail

    def decide(self, payload, cancelled):
        self.started.set()
        try:
            (self.gate if payload == "gate" else cancelled).wait()
            if self.fail:
                raise ValueError("the decoder broke")
            return ExpertAnswer(action=np.full(4, 0.5, dtype=np.float32), info={"payload": payload})
        finally:
            self.finished.set()


def test_a_threaded_decision_is_pending_until_it_arrives_and_reports_its_latency():
    e = GatedExpert()
    try:
        assert e.asynchronous and not e.pending and e.poll() is None
        e.request("gate")
        assert e.started.wait(5)
        assert e.pending and e.poll() is None  # the gate is shut: nothing has arrived
        with pytest.raises(RuntimeError, match="already pending"):
            e.request("gate")
        assert e.wait(timeout=0.01) is None and e.pending
        e.gate.set()
        ans = e.wait(timeout=5)
        assert ans is not None and ans.info == {"payload": "gate"} and np.all(ans.action == 0.5)
        assert ans.latency_s > 0
        assert not e.pending and e.poll() is None
    finally:
        e.gate.set()  # a decision waiting on the gate does not see a cancel
        e.close()


def test_cancel_drops_a_running_decision_and_returns_after_it_stopped():
    e = GatedExpert()
    try:
        e.request("cancel")
        assert e.started.wait(5)
        assert e.cancel() is True
        assert e.finished.is_set()  # cancel waited for the decision to stop
        assert not e.pending and e.poll() is None and e.wait(0) is None
        assert e.cancel() is False
        e.started.clear()
        e.request("gate")  # a new request after a cancel is fine
        assert e.started.wait(5) and e.pending
    finally:
        e.gate.set()  # a decision waiting on the gate does not see a cancel
        e.close()
    assert not e.pending


def test_a_failed_decision_raises_on_the_callers_thread_and_act_still_blocks():
    e = GatedExpert(fail=True)
    e.gate.set()
    try:
        e.request("gate")
        with pytest.raises(ValueError, match="the decoder broke"):
            e.wait(timeout=5)
        assert not e.pending
        e.fail = False
        ans = e.act("gate")  # the synchronous interface: request, then wait
        assert ans.latency_s > 0 and ans.info == {"payload": "gate"}
    finally:
        e.gate.set()  # a decision waiting on the gate does not see a cancel
        e.close()


def test_bci_sim_refuses_a_window_its_decoder_cannot_read():
    with pytest.raises(ValueError, match="does not decode with fbcca"):
        make_expert("bci-sim", window_s=WINDOW, method="fbcca")
    with pytest.raises(ValueError, match="shorter than one period"):
        make_expert("bci-sim", window_s=0.05)
    e = make_expert("bci-sim", **BCI)
    try:
        assert e.kind == "bci" and e.asynchronous and e.decision_time_s == WINDOW
        with pytest.raises(ValueError, match="sim_state"):
            e.request(Observation(state=np.zeros(4), task="reach-v3"))
        assert not e.pending
    finally:
        e.close()


def test_cli_builds_the_bci_expert_from_dataclass_flags():
    _, a = cli.parse(["run", "--expert", "bci-sim", "--bci-window", "1.5", "--bci-snr-db", "-12", "--n", "16"])
    cfg = a["config"]
    assert cfg.expert == "bci-sim" and cfg.schedule == "fixed-interval:16"
    assert cfg.expert_kwargs == {"window_s": 1.5, "snr_db": -12.0, "method": "fbcca"}
    _, a = cli.parse(["run", "--expert", "bci-sim"])
    assert a["config"].expert_kwargs == {"window_s": 2.0, "method": "fbcca"}  # the CLI default window
    _, a = cli.parse(["run", "--expert-latency", "0.1"])
    assert a["config"].expert_kwargs == {"latency_s": 0.1}
    for bad in (["run", "--bci-window", "1.0"], ["run", "--expert", "bci-sim", "--expert-latency", "1"]):
        with pytest.raises(SystemExit, match="2"):
            cli.parse(bad)
    _, a = cli.parse(["bci", "compare", "--tasks", "reach-v3", "push-v3", "--episodes", "3", "--n", "8", "--json"])
    assert a["bci"] == BCICompareConfig(tasks=["reach-v3", "push-v3"], episodes=3, n=8) and a["output"].json


# ------------------------------------------------------------------------ in the runner
@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    """One reach-v3 episode (eval-v1 variant 0) in each arm of `collab bci compare`: pure BCI
    (expert-only), BCI + policy (fixed-interval:4), policy alone; 50 Hz control, recorded."""
    from collab.experts.bci.compare import compare

    out = tmp_path_factory.mktemp("arms")
    cfg = BCICompareConfig(
        tasks=["reach-v3"],
        episodes=1,
        n=4,
        bci_window=WINDOW,
        bci_snr_db=10.0,
        bci_decoder="cca",
        control_hz=50.0,
        max_steps=300,
        out=str(out),
    )
    return compare(cfg)


def test_bci_plus_policy_finishes_in_less_wall_time_than_pure_bci_on_the_same_episode(arms):
    (ep,) = arms["episodes"]
    pure, mixed = ep["bci"], ep["bci+policy"]
    assert pure["success"] and mixed["success"]
    # Pure BCI: every step is a decision the robot waited a whole window for.
    assert pure["expert_steps"] == pure["steps"] > 0
    assert pure["wall_time_s"] >= pure["expert_wait_s"] >= pure["steps"] * WINDOW
    # With the policy: the BCI acts now and then, and the episode takes less wall time.
    assert 0 < mixed["expert_steps"] < mixed["steps"]
    assert mixed["expert_wait_s"] == 0.0  # the runner never stood still for a decision
    assert mixed["wall_time_s"] < pure["wall_time_s"]
    p = arms["paired"]
    assert p["episodes_both_succeeded"] == 1 and p["time_ratio"] == pytest.approx(
        pure["wall_time_s"] / mixed["wall_time_s"]
    )
    assert arms["arms"]["bci"]["mean_decision_latency_s"] >= WINDOW


def test_the_policy_acts_while_a_decision_is_pending(arms):
    episode, events = decision_events(arms["recordings"]["bci+policy"][0])
    requests = {e.payload["request"]: e for e in events if e.payload["event"] == "request"}
    decisions = [e for e in events if e.payload["event"] == "decision"]
    assert decisions and len(decisions) == episode.expert_steps
    by_index = {s.msg.step_index: s for s in episode.steps}
    for d in decisions:
        p = d.payload
        req = requests[p["request"]]
        assert req.payload["step"] == p["request_step"] < p["step"]
        applied = by_index[p["step"]]
        assert applied.actor == "expert" and applied.msg.expert_kind == "bci"
        assert applied.msg.expert_latency_s == pytest.approx(p["latency_s"], rel=1e-6)
        assert p["latency_s"] >= WINDOW
        # Applied no earlier than it was ready: request + latency (one clock, perf_counter).
        assert p["t_s"] - req.payload["t_s"] >= p["latency_s"]
        # The step timestamps (MCAP log_time, wall clock): the policy acted in between.
        between = [s for s in episode.steps if req.log_time < s.log_time < applied.log_time]
        assert len(between) >= 2 and all(s.actor == "policy" for s in between)
        assert [s.msg.step_index for s in between] == list(range(p["request_step"], p["step"]))


def test_the_bci_recordings_ingest_with_expert_kind_and_latencies(arms, tmp_path):
    root = tmp_path / "ds"
    paths = [arms["recordings"][a][0] for a in ("bci", "bci+policy")]
    collab_data("ingest", *paths, "--dataset", root, "--quiet")
    rows = json.loads(collab_data("episodes", root, "--json").stdout)
    assert sorted(r["schedule"] for r in rows) == ["expert-only", "fixed-interval:4"]
    for row in rows:
        assert row["expert_kind"] == "bci" and row["operator_id"] == "simulated-user"
        frames = json.loads(collab_data("show", root, row["episode_index"], "--json").stdout)["frames"]
        expert = [f for f in frames if f["actor"] == "expert"]
        assert len(expert) == row["expert_steps"] > 0
        assert all(f["expert_latency_s"] >= WINDOW for f in expert)
        assert all(f["expert_latency_s"] == 0.0 for f in frames if f["actor"] == "policy")


def test_a_decision_pending_at_the_episode_end_is_dropped_not_waited_for(tmp_path):
    from collab.envs import suite_for
    from collab.runner import EpisodeWorker, Runner

    window = 1.0
    cfg = RunConfig(
        env=EnvConfig(render=False),
        record=RecordConfig(out=str(tmp_path)),
        tasks=["reach-v3"],
        episodes_per_task=1,
        schedule="fixed-interval:2",
        policy="noisy-scripted",
        expert="bci-sim",
        expert_kwargs={**BCI, "window_s": window},
        max_steps=6,
        stop_on_success=False,
    )
    (spec,) = Runner(cfg).episodes()
    path = tmp_path / "dropped.mcap"
    w = EpisodeWorker(cfg, recording_path=str(path))
    try:
        r = w.run_episode(spec, suite_for(cfg.seed_set, "MT10").variant(spec.task, spec.variant))
        assert not w.expert.pending  # cancelled, not left running into the next episode
    finally:
        w.close()
    assert (r.steps, r.expert_steps, r.expert_requests, r.expert_dropped) == (6, 0, 1, 1)
    assert r.wall_time_s < window  # the episode ended without waiting for the window
    episode, events = decision_events(path)
    assert [e.payload["event"] for e in events] == ["request", "dropped"]
    req, dropped = (e.payload for e in events)
    assert req["step"] == 2 and dropped["request"] == req["request"] and dropped["request_step"] == 2
    assert dropped["reason"] == "max_steps" and 0 < dropped["pending_s"] < window
    assert episode.steps[-1].log_time < events[1].log_time < episode.end_log_time  # after the last step
    assert episode.end.steps == 6 and episode.end.expert_steps == 0
    root = tmp_path / "ds"
    collab_data("ingest", path, "--dataset", root, "--quiet")
    (row,) = json.loads(collab_data("episodes", root, "--json").stdout)
    assert (row["length"], row["expert_steps"], row["expert_kind"]) == (6, 0, "bci")
