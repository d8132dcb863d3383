"""The flywheel end to end on real parts: `collabd` with a scheduled model, real MetaWorld
demonstrations and collaboration episodes uploaded over HTTP, real `collab train` /
`collab evaluate` jobs, the registry's gate, and crashes (kill -9) of the service in the
middle of training and of evaluation.

Tiny configuration: reach-v3 and button-press-topdown-v3 from the 39-d state at 32x32, a
small vla-continuous, 4 evaluation episodes per task (a random policy solves neither).

- Round 1 (bootstrap): the buffer fills with demonstrations; v1 is trained from scratch
  (800 steps), evaluated, and takes `production` (no holder: the gate's floors only).
- Round 2: the fine-tune recipe is changed to a destructive one (learning rate 1.0) and
  collabd restarted; collaboration episodes (N=4, scripted expert, the production policy
  from the deployment query) fill the buffer again; v2 is fine-tuned from v1 — collabd is
  killed with SIGKILL while it trains and again while it evaluates — and gated against v1
  on the same seeds, reusing v1's evaluation: rejected, production stays at v1.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from collab.service import CollabdError, Daemon
from conftest import ROOT, collab_data, collab_data_json

pytest.importorskip("torch")
pytest.importorskip("metaworld")

# The `chromium` fixture (tests/browser.py); its helpers are imported inside the test.
pytest_plugins = ["browser"]

TASKS = ["reach-v3", "button-press-topdown-v3"]
ARCH = '"--chunk", "1", "--model-arg", "d_model=32", "encoder_widths=[8,16]", "encoder_pool=2", ' \
       '"encoder_out_dim=32", "head_hidden=64"'
SETTINGS = {"collab": [sys.executable, "-m", "collab"], "poll_s": 0.2}
os.environ.setdefault("COLLABD_BIN", str(ROOT / "target" / "release" / "collabd"))


def model_toml(lr: float = 3e-4) -> str:
    return f"""
[[models]]
name = "m"
dataset = "mt"
rules = "gate.toml"
[models.buffer]
expert_frames = 40
expert_episodes = 10
[models.train]
policy = "vla-continuous"
steps = 800
finetune_steps = 200
args = ["--batch", "32", "--checkpoint-every", "20", "--lr", "{lr}"]
scratch_args = [{ARCH}]
retries = 0
[models.evaluate]
suite = "MT10"
tasks = {json.dumps(TASKS)}
seed_set = "eval-v1"
episodes_per_task = 4
args = ["--max-steps", "200"]
retries = 0
"""


def collab(*args: str | os.PathLike) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "collab", *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, f"collab {' '.join(map(str, args))}:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    return p


def recordings(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.mcap"))


def job(c, job_id: str) -> dict | None:
    return next((j for j in c.jobs("m") if j["id"] == job_id), None)


@pytest.fixture(scope="module")
def flywheel(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("flywheel")
    svc = tmp / "svc"
    svc.mkdir()
    # Paired on the same seeds: no average loss allowed (significance is out of reach at 8).
    (svc / "gate.toml").write_text(
        'mode = "policy"\nmin_episodes = 8\nmin_mean_gain = 0.0\nmax_task_drop = 1.0\nalpha = 1.0\n'
    )
    d = Daemon(svc, model_toml(), SETTINGS)
    d.start()
    c = d.client("ingest")
    admin = d.client("admin")
    uploaded: list[dict] = []

    # -- round 1: demonstrations -> v1 from scratch -> production -------------------------------
    collab("collect", "--suite", "MT10", "--tasks", *TASKS, "--seed-set", "train-v1", "--episodes-per-task", "8",
           "--state", "full", "--image-size", "32", "--workers", "1", "--out", tmp / "demos", "--no-progress")
    for f in recordings(tmp / "demos"):
        uploaded.append(c.upload("mt", f))
    r1 = admin.wait_round("m", 1, timeout=300)
    prod = admin.model("m@production")
    assert prod["version"] == 1

    # -- round 2: a destructive recipe; collaboration data; kill -9 in training and evaluation ---
    d.stop()
    d.replace_models(model_toml(lr=1.0), SETTINGS)
    d.start()
    admin, c = d.client("admin"), d.client("ingest")
    collab("run", "--suite", "MT10", "--tasks", *TASKS, "--seed-set", "train-v1", "--salt", "1",
           "--episodes-per-task", "6", "--state", "full", "--image-size", "32", "--policy", f"ckpt:{prod['path']}",
           "--schedule", "fixed-interval:4", "--max-steps", "60", "--out", tmp / "collab", "--no-progress")
    for f in recordings(tmp / "collab"):
        uploaded.append(c.upload("mt", f))
    admin.wait_for("round 2 training to report progress",
                   lambda: (j := job(admin, "m-r2-train")) and ((j["status"] or {}).get("fraction") or 0) > 0.1, 300)
    d.kill()
    d.start()
    admin = d.client("admin")
    admin.wait_for("round 2's candidate evaluation to start",
                   lambda: (j := job(admin, "m-r2-eval-v2")) and j["state"] == "running", 300)
    d.kill()
    d.start()
    admin = d.client("admin")
    r2 = admin.wait_round("m", 2, timeout=300)
    out = {"tmp": tmp, "svc": svc, "daemon": d, "uploaded": uploaded, "rounds": [r1, r2],
           "jobs": admin.jobs("m"), "versions": admin.model("m")["versions"], "client": admin}
    yield out
    d.stop()


def test_the_bootstrap_is_promoted_and_the_worse_candidate_rejected(flywheel):
    c = flywheel["client"]
    states = [r["state"] for r in flywheel["rounds"]]
    decisions = [c.decision(s["decision"]) for s in states]
    assert [(d["candidate"], d["incumbent"]) for d in decisions] == [(1, None), (2, 1)]
    assert [d["outcome"] for d in decisions] == ["pass", "fail"], decisions
    assert any("mean gain" in r for r in decisions[1]["reasons"]), decisions[1]["reasons"]
    pairs = decisions[1]["evidence"]["pairs"]
    assert len(pairs) == 8, "candidate and incumbent paired on the same 8 seeds"
    assert c.model("m@production")["version"] == 1, "the rejected v2 did not move production"
    hist = c.request("GET", "/v1/models/m/history")
    assert [(e["kind"], e["from"], e["to"]) for e in hist] == [("promote", None, 1)]
    vs = {v["version"]: v for v in flywheel["versions"]}
    assert vs[2]["parent"]["version"] == 1, "v2 was fine-tuned from production"
    assert [vs[k]["dataset"]["version"] for k in (1, 2)] == [s["since_version"] for s in states] == [1, 2]


def test_every_job_completed_once_and_the_incumbent_evaluation_was_reused(flywheel):
    jobs = {j["id"]: j for j in flywheel["jobs"]}
    # v1's evaluation from round 1 was the incumbent's in round 2: no m-r2-eval-v1.
    assert sorted(jobs) == ["m-r1-eval-v1", "m-r1-train", "m-r2-eval-v2", "m-r2-train"]
    assert all(j["state"] == "succeeded" for j in jobs.values()), {k: j["state"] for k, j in jobs.items()}
    c = flywheel["client"]
    assert [len(c.evaluations(f"m@{v}")) for v in (1, 2)] == [1, 1], "each version evaluated once"
    with pytest.raises(CollabdError, match="409 conflict") as e:
        c.request("POST", "/v1/jobs/m-r1-train/cancel")
    assert e.value.status == 409 and "not running" in e.value.message
    log = c.job_log("m-r1-train", stream="stdout")
    assert '"event": "progress"' in log and log.rstrip().endswith("}"), log[-500:]
    assert len(flywheel["versions"]) == 2, "each round registered one version"
    # The killed training resumed from its training state rather than starting over, and
    # every attempt's log is kept.
    train_dir = flywheel["svc"] / "jobs" / "m-r2-train"
    logs = sorted(train_dir.glob("*.stdout.log"))
    assert len(logs) >= 2, logs
    lines = [line for log in logs for line in log.read_text().splitlines()]
    starts = [json.loads(line) for line in lines if line.startswith("{") and '"start"' in line]
    assert starts[0]["resumed"] is False and any(s["resumed"] for s in starts[1:]), starts
    assert len(sorted((flywheel["svc"] / "jobs" / "m-r2-eval-v2").glob("*.stdout.log"))) >= 2
    # No process of a killed service outlived the restarts.
    left = subprocess.run(["pgrep", "-f", str(flywheel["svc"] / "jobs")], capture_output=True, text=True).stdout
    assert left.strip() == "", f"stray job processes: {left}"


def test_every_uploaded_episode_is_in_the_dataset_once_and_lineage_reaches_them(flywheel):
    ds = flywheel["svc"] / "datasets" / "mt"
    added = sum(u["episodes_added"] for u in flywheel["uploaded"])
    info = collab_data_json("info", ds)
    assert info["total_episodes"] == added == 16 + 12
    collab_data("verify", ds)
    eps = collab_data_json("episodes", ds)
    assert len({(e["recording_uid"], e["episode_uid"]) for e in eps}) == len(eps) == added
    lin = collab_data_json("registry", "--registry", flywheel["svc"] / "registry", "lineage", "m@production")
    assert lin["dataset"]["commit_matches"] is True and lin["dataset"]["pin"]["version"] == 1
    want = [e["episode_index"] for e in collab_data_json("episodes", f"{ds}@1") if e["expert_steps"]]
    assert [e["episode_index"] for e in lin["dataset"]["episodes"]] == want and len(want) == 16


def test_the_status_page_shows_the_rounds_in_chromium(flywheel, chromium, tmp_path):
    from playwright.sync_api import expect

    from browser import browser_page, page_screenshot_check

    d = flywheel["daemon"]
    # A browser trades ?token= for a cookie and is sent back to / (the token leaves the URL).
    with browser_page(chromium, f"{d.url}/?token={d.tokens['read']}&refresh=0") as run:
        page = run.page
        assert page.url == f"{d.url}/?refresh=0"
        model = page.locator("#model-m")
        expect(model.locator(".phase.phase-collecting")).to_be_visible()
        expect(page.locator("#versions-m tbody tr.version")).to_have_count(2)
        expect(page.locator("#versions-m tr.version.production")).to_have_attribute("data-version", "1")
        expect(page.locator('#versions-m tr.version[data-version="2"]')).to_contain_text("fail")
        expect(page.locator("#chart-m circle.point")).to_have_count(2)
        expect(page.locator("#jobs-m tbody tr.job")).to_have_count(4)
        expect(page.locator("#datasets tr.dataset")).to_have_count(1)
        page_screenshot_check(page, tmp_path / "status.png")
        page.reload()  # the cookie alone authenticates now
        expect(page.locator("#model-m")).to_be_visible()
    run.assert_no_errors()
    with browser_page(chromium, f"{d.url}/?refresh=0") as anon:
        expect(anon.page.locator("body")).to_contain_text("unauthorized")
