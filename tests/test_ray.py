"""Ray for evaluation and for collabd's jobs, on a real one-node cluster (loopback, 2 CPUs;
the `ray_cluster` fixture, tests/ray_cluster.py).

- ``collab evaluate --ray``: the same report (every field but ``timing``) as local workers on
  the same seeds; a Ray worker killed (SIGKILL) in the middle: its episode runs again, and
  the report still has every episode once and equals the local one.
- collabd with ``[runner] kind = "ray"``: a small round (a tiny training from scratch, a
  2-worker evaluation) runs both jobs as Ray tasks through the ``collab.ray.job`` driver and
  ends in a promotion decision.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import ROOT

pytest.importorskip("ray", reason="the Ray tests need the `ray` package (pip install 'ray>=2.9')")
pytest.importorskip("metaworld")

pytest_plugins = ["ray_cluster"]

TASKS = ["reach-v3", "button-press-topdown-v3"]
# noisy-scripted with the scripted expert every 4th step: some successes, some not, and
# expert steps to compare.
EVAL = ["evaluate", "--policy", "noisy-scripted", "--suite", "MT10", "--tasks", *TASKS, "--seed-set", "eval-v1",
        "--episodes-per-task", "2", "--mode", "collab:4", "--max-steps", "80"]
os.environ.setdefault("COLLABD_BIN", str(ROOT / "target" / "release" / "collabd"))


def collab(args, env, timeout: float = 300) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "collab", *map(str, args)], capture_output=True, text=True, env=env,
                       timeout=timeout)
    assert p.returncode == 0, f"collab {' '.join(map(str, args))}:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    return p


def deterministic(report: dict) -> dict:
    return {k: v for k, v in report.items() if k != "timing"}


@pytest.fixture(scope="module")
def local_report(tmp_path_factory, subprocess_env) -> dict:
    out = tmp_path_factory.mktemp("local") / "local.json"
    collab([*EVAL, "--workers", "2", "--out", out, "--no-progress"], subprocess_env)
    return json.loads(out.read_text())


def test_a_ray_evaluation_equals_local_workers_on_the_same_seeds(ray_cluster, local_report, tmp_path,
                                                                subprocess_env):
    out = tmp_path / "ray.json"
    p = collab([*EVAL, "--ray", ray_cluster.address, "--out", out], subprocess_env)
    ray_report = json.loads(out.read_text())
    eps = ray_report["episodes"]
    assert [(e["task"], e["variant"]) for e in eps] == [(t, v) for t in TASKS for v in (0, 1)]
    # Not a trivial comparison: the episodes differ among themselves.
    assert len({e["trajectory_sha256"] for e in eps}) == 4
    assert sum(e["expert_steps"] for e in eps) > 0
    assert deterministic(ray_report) == deterministic(local_report)
    assert ray_report["timing"]["ray"] == ray_cluster.address
    # The progress bar, as the local path shows it.
    assert "(ray)" in p.stderr and "4/4" in p.stderr, p.stderr[-2000:]


def test_a_killed_ray_worker_has_its_episode_run_again(ray_cluster, local_report, tmp_path, subprocess_env):
    pids = tmp_path / "pids"
    pids.mkdir()
    out = tmp_path / "ray.json"
    env = {**subprocess_env, "COLLAB_RAY_TEST_PID_DIR": str(pids)}
    proc = subprocess.Popen([sys.executable, "-m", "collab", *map(str, EVAL), "--ray", ray_cluster.address,
                             "--out", str(out), "--no-progress"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        # A task names itself (<episode>-<worker pid>) before it builds its worker's env and
        # policy: the worker is killed in the middle of that task.
        deadline = time.monotonic() + 120
        while not (started := sorted(pids.iterdir())):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no episode task started"
            time.sleep(0.01)
        index, pid = map(int, started[0].name.split("-"))
        title = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
        assert title.startswith("ray::"), f"{pid} is not a Ray worker: {title!r}"
        os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr[-4000:]
    report = json.loads(out.read_text())
    # The episode ran again in another worker...
    again = {int(p.name.split("-")[1]) for p in pids.iterdir() if int(p.name.split("-")[0]) == index}
    assert pid in again and len(again) >= 2, sorted(p.name for p in pids.iterdir())
    # ...and the report has every episode once, as the local run has them.
    assert sorted(e["index"] for e in report["episodes"]) == [0, 1, 2, 3]
    assert deterministic(report) == deterministic(local_report)


def test_a_bad_address_or_a_missing_ray_fails_clearly(ray_cluster, tmp_path, subprocess_env):
    def fails(*extra: str, env=subprocess_env) -> str:
        p = subprocess.run([sys.executable, "-m", "collab", *EVAL, *extra, "--no-progress"], capture_output=True,
                           text=True, env=env, timeout=120)
        assert p.returncode == 2, p.stderr[-2000:]
        return p.stderr

    assert "--ray: Ray address 'nohost': expected HOST:PORT" in fails("--ray", "nohost")
    # Port 1 on loopback: nobody listens there (an error at once, not Ray's minutes of retries).
    assert "--ray: no Ray cluster answers at 127.0.0.1:1" in fails("--ray", "127.0.0.1:1")
    # A Python where `ray` does not import (shadowed by a package that raises ImportError).
    shadow = tmp_path / "shadow" / "ray"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('raise ImportError("no ray in this test")\n')
    env = {**subprocess_env, "PYTHONPATH": os.pathsep.join([str(shadow.parent), subprocess_env["PYTHONPATH"]])}
    err = fails("--ray", ray_cluster.address, env=env)
    assert "--ray needs the `ray` package, which is not installed here (no ray in this test)" in err, err


ARCH = '"--chunk", "1", "--model-arg", "d_model=32", "encoder_widths=[8,16]", "encoder_pool=2", ' \
       '"encoder_out_dim=32", "head_hidden=64"'


def models_toml(address: str) -> str:
    return f"""
[runner]
kind = "ray"
address = "{address}"

[[models]]
name = "m"
dataset = "mt"
rules = "gate.toml"
[models.buffer]
expert_frames = 40
expert_episodes = 4
[models.train]
policy = "vla-continuous"
steps = 6
finetune_steps = 4
args = ["--batch", "8", "--checkpoint-every", "3"]
scratch_args = [{ARCH}]
retries = 0
[models.evaluate]
suite = "MT10"
tasks = {json.dumps(TASKS)}
seed_set = "eval-v1"
episodes_per_task = 2
workers = 2
args = ["--max-steps", "30"]
retries = 0
"""


def test_collabd_runs_a_rounds_jobs_on_ray(ray_cluster, tmp_path, subprocess_env):
    pytest.importorskip("torch")
    from collab.service import Daemon

    svc = tmp_path / "svc"
    svc.mkdir()
    (svc / "gate.toml").write_text('mode = "policy"\nmin_episodes = 4\n')
    demos = tmp_path / "demos"
    collab(["collect", "--suite", "MT10", "--tasks", *TASKS, "--seed-set", "train-v1", "--episodes-per-task", "2",
            "--state", "full", "--image-size", "32", "--workers", "1", "--out", demos, "--no-progress"],
           subprocess_env)
    d = Daemon(svc, models_toml(ray_cluster.address), {"collab": [sys.executable, "-m", "collab"], "poll_s": 0.2})
    d.start()
    try:
        c = d.client("admin")
        for f in sorted(Path(demos).glob("*.mcap")):
            c.upload("mt", f)
        r = c.wait_round("m", 1, timeout=240)
        decision = c.decision(r["state"]["decision"])
        jobs = {j["id"]: j for j in c.jobs("m")}
        logs = {job: c.job_log(job, stream="stderr") for job in jobs}
    finally:
        d.stop()
    assert decision["candidate"] == 1 and decision["outcome"] == "pass", decision
    assert sorted(jobs) == ["m-r1-eval-v1", "m-r1-train"]
    assert all(j["state"] == "succeeded" for j in jobs.values()), {k: j["state"] for k, j in jobs.items()}
    for job, log in logs.items():
        # The driver's line: the task ran on the cluster's node (its id as the task saw it).
        line = next((x for x in log.splitlines() if x.startswith("collab.ray.job: running on Ray node ")), None)
        assert line is not None, f"{job} did not run through Ray:\n{log[-2000:]}"
        assert "(127.0.0.1, host " in line and f"of the cluster at {ray_cluster.address}" in line, line
        node = line.split("Ray node ", 1)[1].split()[0]
        assert len(node) == 56 and int(node, 16) >= 0, line
    assert " train " in next(x for x in logs["m-r1-train"].splitlines() if "running on Ray node" in x)
    assert "--workers 2" in next(x for x in logs["m-r1-eval-v1"].splitlines() if "running on Ray node" in x)
