"""``collab flywheel``: the whole loop on the embedded default (local files + SQLite), as a
user would run it — `collabd` starts; scripted demonstrations are collected and uploaded; the
scheduler trains v1 from scratch, evaluates it and bootstraps it to production; a
collaboration round (N=4, scripted expert, the production policy asked from the deployment
query) is uploaded; the buffer fills; v2 is fine-tuned from v1, evaluated on the same seeds,
gated and promoted or rejected; a summary (versions, success with intervals, expert share,
time per stage) is printed and written with a chart."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..dataclass_cli import option
from .client import Client
from .daemon import Daemon

DEFAULT_TASKS = ["reach-v3", "drawer-open-v3", "drawer-close-v3", "button-press-topdown-v3", "window-open-v3"]


@dataclass
class FlywheelConfig:
    """One flywheel run (two rounds: bootstrap, then one collaboration round)."""

    dir: str = option("flywheel-run", "working folder: collabd's data (svc/), recordings, summary.json, summary.png")
    tasks: list[str] | None = option(None, f"MT10 tasks (default: {' '.join(DEFAULT_TASKS)})", metavar="TASK")
    demos_per_task: int = option(10, "scripted demonstrations per task (round 1's data)")
    collab_per_task: int = option(10, "collaboration episodes per task (round 2's data)")
    n: int = option(4, "collaboration schedule: N policy steps, then 1 expert step")
    image_size: int = option(64, "camera resolution")
    state: str = option("proprio", "observation.state: proprio (4-d, the paper's) or full (39-d, learns faster)")
    policy: str = option("vla-discrete", "the head trained from scratch in round 1")
    steps: int = option(2000, "round 1 training steps (from scratch)")
    finetune_steps: int = option(600, "round 2 fine-tuning steps (S), from the production checkpoint")
    batch: int = option(64, "samples per training step")
    eval_per_task: int = option(10, "evaluation episodes per task (candidate and incumbent on the same seeds)")
    workers: int = option(2, "worker processes for collection and evaluation")
    max_steps: int = option(500, "steps per episode at most")
    quick: bool = option(False, "a tiny configuration (2 tasks, 32 px, few steps): a few minutes, for a smoke test")
    keep_serving: bool = option(False, "leave collabd running at the end (the status page stays up) until Ctrl-C")

    def __post_init__(self) -> None:
        if self.quick:
            self.tasks = self.tasks or ["reach-v3", "drawer-close-v3"]
            self.demos_per_task, self.collab_per_task, self.eval_per_task = 6, 6, 3
            self.image_size, self.steps, self.finetune_steps, self.batch = 32, 600, 200, 32
            self.state = "full"
            self.max_steps = min(self.max_steps, 200)
        self.tasks = list(self.tasks or DEFAULT_TASKS)
        for name in ("demos_per_task", "collab_per_task", "n", "steps", "finetune_steps", "eval_per_task", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
        if self.demos_per_task < self.collab_per_task:
            raise ValueError("--demos-per-task must be >= --collab-per-task (both rounds fill the same buffer size)")


def models_toml(cfg: FlywheelConfig) -> str:
    episodes = len(cfg.tasks) * cfg.collab_per_task
    arch = ', "--model-arg", "d_model=32", "encoder_widths=[8,16]", "encoder_out_dim=32", "head_hidden=64"'
    return f"""
[[models]]
name = "flywheel"
dataset = "flywheel"
rules = "gate.toml"
[models.buffer]
expert_frames = 1
expert_episodes = {episodes}
[models.train]
policy = "{cfg.policy}"
steps = {cfg.steps}
finetune_steps = {cfg.finetune_steps}
args = ["--batch", "{cfg.batch}"]
scratch_args = ["--lr-schedule", "cosine"{arch if cfg.quick else ""}]
[models.evaluate]
suite = "MT10"
tasks = {json.dumps(cfg.tasks)}
seed_set = "eval-v1"
episodes_per_task = {cfg.eval_per_task}
mode = "policy"
workers = {cfg.workers}
args = ["--max-steps", "{cfg.max_steps}"]
"""


#: The gate of this demo: paired on the same seeds, no average loss and no task dropping by
#: more than half. Significance (McNemar, `alpha`) is switched off: at 50 paired episodes a
#: gain of a few points cannot reach it (docs/registry.md); a production gate keeps it.
GATE = 'mode = "policy"\nmin_episodes = 1\nmin_mean_gain = 0.0\nmax_task_drop = 0.5\nalpha = 1.0\n'


def _collab(args: list[str], capture: bool = False) -> str:
    p = subprocess.run([sys.executable, "-m", "collab", *args], stdout=subprocess.PIPE if capture else None, text=True)
    if p.returncode != 0:
        raise SystemExit(f"collab {' '.join(args[:1])} failed ({p.returncode})")
    return p.stdout or ""


def _upload_all(c: Client, folder: Path) -> list[dict]:
    out = []
    for f in sorted(folder.glob("*.mcap")):
        r = c.upload("flywheel", f)
        print(f"  uploaded {f.name}: {r['status']}, +{r['episodes_added']} episodes -> dataset version {r['version']}")
        out.append(r)
    return out


class JobProgress:
    """One line per job state change of ``model``, and a tqdm bar for the running job's
    progress (call it while waiting on the service)."""

    def __init__(self, c: Client, model: str = "flywheel"):
        from tqdm import tqdm

        self.c, self.model, self.tqdm, self.bar, self.seen = c, model, tqdm, None, {}

    def __call__(self) -> None:
        for j in self.c.jobs(self.model):
            st = j["status"] or {}
            if self.seen.get(j["id"]) != j["state"]:
                self.close()
                print(f"  job {j['id']}: {j['state']}" + (f" ({st['error']})" if st.get("error") else ""))
                self.seen[j["id"]] = j["state"]
            if j["state"] == "running" and st.get("fraction") is not None:
                if self.bar is None:
                    self.bar = self.tqdm(total=100, desc=j["id"], unit="%", leave=False, mininterval=1.0)
                pct = int(st["fraction"] * 100)
                if pct != self.bar.n:
                    self.bar.update(pct - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _success(c: Client, version: int) -> dict[str, Any] | None:
    evs = c.evaluations(f"flywheel@{version}")
    if not evs:
        return None
    eps = evs[-1]["episodes"]
    k, n = sum(e["success"] for e in eps), len(eps)
    from ..evaluate.stats import wilson_interval

    lo, hi = wilson_interval(k, n)
    return {"successes": k, "episodes": n, "rate": k / n if n else float("nan"), "lo": lo, "hi": hi}


def run(cfg: FlywheelConfig) -> dict[str, Any]:
    root = Path(cfg.dir)
    root.mkdir(parents=True, exist_ok=True)
    svc = root / "svc"
    svc.mkdir(exist_ok=True)
    (svc / "gate.toml").write_text(GATE)
    times: dict[str, float] = {}
    t_all = time.monotonic()
    settings = {"collab": [sys.executable, "-m", "collab"], "poll_s": 0.5}
    daemon = Daemon(svc, models_toml(cfg), settings)
    daemon.replace_models(models_toml(cfg), settings)
    daemon.start()
    try:
        c = daemon.client("ingest")
        admin = daemon.client("admin")
        page = f"{daemon.url}/?token={daemon.tokens['read']}"
        print(f"collabd: {daemon.url}  (status page: {page})")
        env = ["--suite", "MT10", "--tasks", *cfg.tasks, "--image-size", str(cfg.image_size), "--state", cfg.state,
               "--workers", str(cfg.workers), "--max-steps", str(cfg.max_steps)]

        print(f"1/5 collecting {cfg.demos_per_task} scripted demonstrations per task ({len(cfg.tasks)} tasks)")
        t0 = time.monotonic()
        _collab(["collect", *env, "--seed-set", "train-v1", "--episodes-per-task", str(cfg.demos_per_task),
                 "--out", str(root / "demos")])
        _upload_all(c, root / "demos")
        times["collect + upload demonstrations"] = time.monotonic() - t0

        print("2/5 round 1: the buffer is full; collabd trains v1 from scratch, evaluates it, gates it")
        t0 = time.monotonic()
        prog = JobProgress(admin)
        admin.wait_round("flywheel", 1, timeout=6 * 3600, on_tick=prog)
        prog.close()
        times["round 1 (train + evaluate + gate)"] = time.monotonic() - t0
        prod = admin.model("flywheel@production")
        print(f"  production is flywheel@{prod['version']} ({prod['sha256'][:12]})")

        print(f"3/5 collaboration: {cfg.collab_per_task} episodes per task, N={cfg.n}, the production policy")
        t0 = time.monotonic()
        report = json.loads(_collab(["run", *env, "--seed-set", "train-v1", "--salt", "1", "--episodes-per-task",
                                     str(cfg.collab_per_task), "--policy", f"ckpt:{prod['path']}", "--n", str(cfg.n),
                                     "--out", str(root / "collab"), "--json"], capture=True))
        total = report.get("total") or {}
        share = total["expert_steps"] / total["steps"] if total.get("steps") else None
        _upload_all(c, root / "collab")
        times["collaboration round + upload"] = time.monotonic() - t0
        ds = admin.dataset("flywheel")

        print("4/5 round 2: collabd fine-tunes v2 from production, evaluates it on the same seeds, gates it")
        t0 = time.monotonic()
        final = admin.wait_round("flywheel", 2, timeout=6 * 3600, on_tick=prog)
        prog.close()
        times["round 2 (fine-tune + evaluate + gate)"] = time.monotonic() - t0
        times["total"] = time.monotonic() - t_all

        print("5/5 summary")
        summary = _summary(admin, cfg, final, share, ds, times, page)
        _print_summary(summary)
        (root / "summary.json").write_text(json.dumps(summary, indent=2))
        _plot(summary, root / "summary.png")
        print(f"wrote {root / 'summary.json'} and {root / 'summary.png'}")
        if cfg.keep_serving:
            print(f"collabd keeps serving {page} — Ctrl-C to stop")
            try:
                daemon.proc.wait()
            except KeyboardInterrupt:
                pass
        else:
            print(f"status page (while collabd runs): {page}; serve again: "
                  f"{daemon.proc.args[0]} serve --config {daemon.config}")
        return summary
    finally:
        daemon.stop()


def _summary(c: Client, cfg, final, share, ds, times, page) -> dict[str, Any]:
    versions = []
    for v in c.model("flywheel")["versions"]:
        versions.append({"version": v["version"], "aliases": v["aliases"], "dataset": v["dataset"],
                         "parent": v["parent"], "success": _success(c, v["version"])})
    decisions = [c.decision(d) for d in {final["state"]["decision"]} if d is not None]
    return {
        "config": asdict(cfg),
        "versions": versions,
        "production": c.model("flywheel@production")["version"],
        "last_decision": decisions[0] if decisions else None,
        "dataset": {"version": ds.get("version"), "episodes": ds.get("total_episodes"),
                    "frames": ds.get("total_frames")},
        "collaboration_expert_share": share,
        "seconds": times,
        "status_page": page.split("?")[0],
    }


def _print_summary(s: dict[str, Any]) -> None:
    print(f"{'version':>8}  {'aliases':<14} {'dataset':<22} {'success':>8}  95% interval")
    for v in s["versions"]:
        sc = v["success"]
        ds = f"@{v['dataset']['version']}" if v.get("dataset") else ""
        line = f"{v['version']:>8}  {','.join(v['aliases']) or '-':<14} {'flywheel' + ds:<22} "
        line += f"{sc['rate']:>7.1%}  [{sc['lo']:.1%}, {sc['hi']:.1%}] of {sc['episodes']}" if sc else "       -"
        print(line)
    d = s["last_decision"]
    if d:
        print(f"gate (v{d['candidate']} vs v{d['incumbent']}): {d['outcome']}" +
              (f" — {'; '.join(d['reasons'])}" if d["reasons"] else ""))
    if s["collaboration_expert_share"] is not None:
        print(f"expert share of the collaboration round: {s['collaboration_expert_share']:.1%}")
    for k, v in s["seconds"].items():
        print(f"  {k:<40} {v:8.1f} s")


def _plot(s: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vs = [v for v in s["versions"] if v["success"]]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    xs = [v["version"] for v in vs]
    ys = [v["success"]["rate"] for v in vs]
    err = [
        [y - v["success"]["lo"] for y, v in zip(ys, vs, strict=True)],
        [v["success"]["hi"] - y for y, v in zip(ys, vs, strict=True)],
    ]
    colors = ["tab:green" if "production" in v["aliases"] else "tab:gray" for v in vs]
    ax.bar(xs, ys, color=colors)
    ax.errorbar(xs, ys, yerr=err, fmt="none", ecolor="black", capsize=4)
    ax.set_xticks(xs, [f"v{x}" for x in xs])
    ax.set_ylim(0, 1)
    ax.set_ylabel("success (policy alone), 95% Wilson")
    ax.set_title("flywheel: success per version (green = production)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
