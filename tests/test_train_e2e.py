"""`collab train` end to end, as processes: a dataset recorded by the real recorder and
ingested by the real collab-data binary; a run killed with SIGKILL after its first training
state resumes when rerun and ends with exactly the weights of an uninterrupted run of the
same seed (tensor for tensor, and so byte for byte: the same sha256).

Exact, not within a tolerance: the state holds the weights, AdamW's moments, every RNG
state and the sampler position, the batches come in the same order, and both runs use one
torch thread on the same machine, so the resumed run repeats the same float operations."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from collab.record import CameraSpec, Recorder
from conftest import collab_data, synthetic_frames

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")

SIZE = 32
STEPS = 200
EVERY = 20
TINY = ["--model-arg", "d_model=32", "encoder_widths=[8,16]", "encoder_pool=2", "encoder_out_dim=32",
        "head_hidden=32"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("train-e2e")
    rng = np.random.default_rng(11)
    rec_path, root = tmp / "r.mcap", tmp / "ds"
    with Recorder(rec_path, recording_uid="train-e2e") as rec:
        for task, n in (("reach-v3", 30), ("push-v3", 24)):
            rec.start_episode(task=task, instruction=f"please {task}", fps=10.0, state_dim=4, action_dim=4,
                              source="test/train-e2e", cameras=[CameraSpec("main", SIZE, SIZE, "png")])
            for k, img in enumerate(synthetic_frames(rng, n, size=SIZE)):
                actor = "expert" if k % 2 else "policy"
                s = rng.uniform(-1, 1, 4).astype(np.float32)
                rec.step(s, np.tanh(s[::-1]).astype(np.float32), actor=actor, images={"main": img},
                         expert_kind="scripted" if actor == "expert" else "")
            rec.end_episode(success=False, reason="max_steps")
    collab_data("ingest", rec_path, "--dataset", root, "--quiet", "--no-quarantine")
    return root


def cmd(dataset: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "collab", "train", "--dataset", str(dataset), "--model", "vla-flow",
            "--steps", str(STEPS), "--batch", "8", "--select", "actor=expert", "--out", str(out),
            "--checkpoint-every", str(EVERY), "--log-every", "10", "--chunk", "4", "--history", "2",
            "--seed", "7", "--no-progress", "--progress-json", *TINY, *extra]


def weights(out: Path) -> dict:
    from safetensors.torch import load_file

    return load_file(str(out / "checkpoint" / "model.safetensors"))


def events(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines() if line.strip()]


def test_sigkill_then_resume_ends_with_the_uninterrupted_weights(dataset, tmp_path, subprocess_env):
    full = subprocess.run(cmd(dataset, tmp_path / "full"), capture_output=True, text=True, env=subprocess_env)
    assert full.returncode == 0, full.stderr
    lines = events(full.stdout)
    assert lines[0]["event"] == "start" and not lines[0]["resumed"] and lines[-1]["event"] == "done"
    progress = [x for x in lines if x["event"] == "progress"]
    assert [x["step"] for x in progress] == list(range(10, STEPS + 1, 10))
    assert all({"step", "loss", "samples_per_s", "data_wait_share"} <= set(x) for x in progress)

    out = tmp_path / "killed"
    state = out / "train_state.pt"
    proc = subprocess.Popen(cmd(dataset, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=subprocess_env)
    deadline = time.monotonic() + 120
    while not state.exists():  # the first state save, not a fixed sleep
        assert proc.poll() is None, proc.communicate()[1].decode()
        assert time.monotonic() < deadline, "no training state after 120 s"
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    killed_at = torch.load(state, weights_only=True)["step"]
    assert killed_at % EVERY == 0 and EVERY <= killed_at < STEPS, killed_at
    assert not (out / "checkpoint").exists()

    resumed = subprocess.run(cmd(dataset, out), capture_output=True, text=True, env=subprocess_env)
    assert resumed.returncode == 0, resumed.stderr
    lines = events(resumed.stdout)
    assert lines[0] == {**lines[0], "event": "start", "resumed": True, "step": killed_at}
    a, b = weights(tmp_path / "full"), weights(out)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]
    sha = [(d / "checkpoint" / "model.sha256").read_text().split()[0] for d in (tmp_path / "full", out)]
    assert sha[0] == sha[1]
    la = json.loads((tmp_path / "full" / "checkpoint" / "lineage.json").read_text())
    lb = json.loads((out / "checkpoint" / "lineage.json").read_text())
    assert la["loss_curve"] == lb["loss_curve"] and len(la["loss_curve"]) == STEPS // 10
    assert lb["sessions"] == [0, killed_at] and la["sessions"] == [0]
    assert not list(out.glob(".train_state.pt.tmp-*"))


def test_bad_input_as_a_process(dataset, tmp_path, subprocess_env):
    p = subprocess.run(cmd(Path(f"{dataset}@5"), tmp_path / "o"), capture_output=True, text=True,
                       env=subprocess_env)
    assert p.returncode == 2 and "collab train: error: --dataset" in p.stderr and "no version 5" in p.stderr
    p = subprocess.run(cmd(dataset, tmp_path / "o", "--select", "success=true"), capture_output=True, text=True,
                       env=subprocess_env)
    assert p.returncode == 2 and "no frame matches" in p.stderr and p.stdout == ""
    p = subprocess.run(cmd(dataset, tmp_path / "o", "--select", "color=red"), capture_output=True, text=True,
                       env=subprocess_env)
    assert p.returncode == 2 and "unknown key 'color'" in p.stderr
