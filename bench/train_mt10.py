"""MT10 from demonstrations: collect -> ingest -> train each VLA head -> evaluate alone and collab:4.

    .venv/bin/python bench/train_mt10.py [--out bench/out/train_mt10] [--demos-per-task 50]
        [--train-minutes 30] [--episodes-per-task 10] [--heads vla-discrete vla-continuous vla-flow]
        [--state proprio|full] [--tasks T ...] [--workers W] [--batch 64]

    # smoke run (a few minutes): every stage, scaled down
    .venv/bin/python bench/train_mt10.py --out /tmp/mt10-smoke --demos-per-task 2 --train-minutes 1 \\
        --episodes-per-task 1 --tasks reach-v3 push-v3

Stages, each a real command as a user runs it (a figure, not a test):

1. ``collab collect``: ``--demos-per-task`` scripted expert demonstrations per task on the
   ``train-v1`` seed set, camera frames at ``--image-size``, ``--state`` (4-d proprio by
   default, the issue's setting; ``full`` is the 39-d state, which holds object positions:
   the JSON and the table say which one a figure used);
2. ``target/release/collab-data ingest`` into one dataset (the version trained on is recorded);
3. ``collab train --model vla-discrete|vla-continuous|vla-flow`` per head within a wall-clock
   budget (``--train-minutes``, default 30): a short calibration run (its own folder) measures
   steps/s, then one run of the number of steps that fills the rest of the budget, with a
   cosine learning-rate schedule over those steps (``--lr-schedule``) after a short warm-up;
4. ``collab evaluate --policy ckpt:RUN/checkpoint`` on ``eval-v1`` with
   ``--episodes-per-task`` episodes per task (>= 10 for the issue's figure), ``--mode policy``
   and ``--mode collab:4 --expert scripted``.

Prints a per-task table for each head and mode, writes ``results.json`` (every stage's
config, timings, per-task and per-episode results) and ``results.png`` (success per head,
alone vs collab:4, Wilson 95% intervals) under ``--out``.

The full run (MT10, 50 demos per task, 3 heads x 30 min, 10 episodes x 10 tasks x 2 modes x
3 heads) takes about 2 h of CPU and is for a later session; the smoke run above checks every
stage end to end. Targets (issue 8): one head >= 0.69 mean policy-alone success on MT10 from
images + instruction + 4-d proprio, and collab:4 above policy-alone for every head.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
COLLAB_DATA = ROOT / "target" / "release" / "collab-data"
HEADS = ("vla-discrete", "vla-continuous", "vla-flow")
MODES = ("policy", "collab:4")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    rest = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "python"), *rest])
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("MUJOCO_GL", "egl")
    return env


def _run(cmd: list[str], *, log: Path, capture: bool = False) -> tuple[str, float]:
    """Runs ``cmd`` (stderr -> ``log``), returns (stdout, wall seconds); fails loudly."""
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    with open(log, "a") as err:
        p = subprocess.run(cmd, env=_env(), stdout=subprocess.PIPE, stderr=err, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.stderr.write(p.stdout[-4000:])
        sys.stderr.write(log.read_text()[-4000:])
        raise SystemExit(f"command failed ({p.returncode}): {' '.join(cmd)}  (log: {log})")
    if not capture and p.stdout.strip():
        print(p.stdout.rstrip(), flush=True)
    return p.stdout, wall


def _collab(*args: str) -> list[str]:
    return [sys.executable, "-m", "collab", *args]


def collect(a, out: Path) -> dict[str, Any]:
    rec = out / "recordings"
    if rec.exists():
        shutil.rmtree(rec)
    cmd = _collab("collect", "--suite", "MT10", "--seed-set", "train-v1", "--episodes-per-task", str(a.demos_per_task),
                  "--state", a.state, "--image-size", str(a.image_size), "--workers", str(a.workers),
                  "--out", str(rec), "--session", "demos", "--no-progress", "--json")
    if a.tasks:
        cmd += ["--tasks", *a.tasks]
    stdout, wall = _run(cmd, log=out / "collect.log", capture=True)
    rep = json.loads(stdout)
    t = rep["total"]
    print(f"collected {t['episodes']} demonstrations ({t['successes']} successful, {t['steps']} steps) "
          f"in {wall:.1f} s", flush=True)
    return {"wall_s": wall, "episodes": t["episodes"], "successes": t["successes"], "steps": t["steps"],
            "recordings": rep["recordings"]}


def ingest(out: Path, recordings: list[str]) -> dict[str, Any]:
    ds = out / "mt10-demos"
    if ds.exists() or ds.is_symlink():
        raise SystemExit(f"{ds} exists: use a fresh --out (or remove it)")
    stdout, wall = _run([str(COLLAB_DATA), "ingest", "--dataset", str(ds), "--json", "--quiet", *recordings],
                        log=out / "ingest.log", capture=True)
    report = json.loads(stdout)
    from collab import _core

    info = {"version": report.get("version"), **_short(_core.dataset_info(str(ds)))}
    print(f"ingested into {ds} in {wall:.1f} s: {json.dumps(info)}", flush=True)
    return {"dataset": str(ds), "wall_s": wall, "report": report, "info": info}


def _short(info: Any) -> Any:
    if not isinstance(info, dict):
        return info
    keep = ("version", "total_episodes", "total_frames", "fps", "robot_type", "head")
    return {k: info[k] for k in keep if k in info} or {k: v for k, v in info.items() if not isinstance(v, dict | list)}


def _train_once(a, dataset: str, head: str, run: Path, steps: int, *extra: str) -> tuple[dict[str, Any], float]:
    cmd = _collab("train", "--dataset", dataset, "--model", head, "--steps", str(steps), "--batch", str(a.batch),
                  "--seed", str(a.seed), "--out", str(run), "--checkpoint-every", str(max(10, min(200, steps))),
                  "--progress-json", "--no-progress", *extra)
    stdout, wall = _run(cmd, log=run.parent / f"{head}.train.log", capture=True)
    events = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    done = [e for e in events if e.get("event") == "done"]
    if not done:
        raise SystemExit(f"collab train {head}: no done event (log: {run.parent / f'{head}.train.log'})")
    return done[-1], wall


def train(a, dataset: str, head: str, out: Path) -> dict[str, Any]:
    """Trains ``head`` within ``--train-minutes`` of wall clock (process start-up included):
    a short calibration run (its own folder) measures steps/s, then one run sized to the rest
    of the budget, with a cosine learning-rate schedule over exactly those steps."""
    run = out / "runs" / head
    run.parent.mkdir(parents=True, exist_ok=True)
    budget = a.train_minutes * 60.0
    calib = max(5, a.calibration_steps)
    rounds = []
    done, wall = _train_once(a, dataset, head, out / "runs" / f"{head}.calibration", calib)
    used = wall
    rounds.append({"steps": calib, "wall_s": wall, "samples_per_s": done.get("samples_per_s"), "calibration": True})
    overhead = max(0.0, wall - (done.get("wall_time_s") or 0.0))  # start-up + checkpoint write
    rate = (done.get("samples_per_s") or 0.0) / a.batch  # steps/s
    steps = max(calib, int((budget - used - overhead) * rate * 0.95))
    warmup = min(500, steps // 20)
    done, wall = _train_once(a, dataset, head, run, steps, "--lr-schedule", a.lr_schedule,
                             "--warmup-steps", str(warmup))
    used += wall
    rounds.append({"steps": steps, "wall_s": wall, "samples_per_s": done.get("samples_per_s"),
                   "lr_schedule": a.lr_schedule, "warmup_steps": warmup})
    lineage = json.loads((run / "checkpoint" / "lineage.json").read_text())
    curve = lineage.get("loss_curve") or []
    ds = lineage.get("dataset") or {}
    loss = f", loss {curve[0]['loss']:.4f} -> {curve[-1]['loss']:.4f}" if curve else ""
    print(f"trained {head} on {ds.get('dir')}@{ds.get('version')}: {steps} steps x {a.batch} in {used:.0f} s "
          f"of {budget:.0f} s ({len(rounds)} sessions{loss})", flush=True)
    return {
        "checkpoint": str(run / "checkpoint"),
        "steps": steps,
        "batch": a.batch,
        "wall_s": used,
        "budget_s": budget,
        "rounds": rounds,
        "sha256": done.get("sha256"),
        "loss_first": curve[0]["loss"] if curve else None,
        "loss_last": curve[-1]["loss"] if curve else None,
        "samples_per_s": done.get("samples_per_s"),
        "data_wait_share": done.get("data_wait_share"),
        "dataset": lineage.get("dataset"),
    }


def evaluate(a, ckpt: str, head: str, mode: str, out: Path) -> dict[str, Any]:
    res = out / "eval" / f"{head}-{mode.replace(':', '')}.json"
    res.parent.mkdir(parents=True, exist_ok=True)
    cmd = _collab("evaluate", "--policy", f"ckpt:{ckpt}", "--suite", "MT10", "--seed-set", "eval-v1",
                  "--episodes-per-task", str(a.episodes_per_task), "--mode", mode, "--workers", str(a.workers),
                  "--out", str(res), "--no-progress")
    if a.tasks:
        cmd += ["--tasks", *a.tasks]
    if mode != "policy":
        cmd += ["--expert", "scripted"]
    _, wall = _run(cmd, log=out / "eval" / f"{head}-{mode.replace(':', '')}.log", capture=True)
    r = json.loads(res.read_text())
    return {"json": str(res), "wall_s": wall, "summary": r["summary"], "per_task": r["per_task"],
            "episodes": r["episodes"]}


def table(results: dict[str, Any], state: str) -> str:
    lines = []
    for head, by_mode in results.items():
        for mode, r in by_mode.items():
            lines.append(f"\n## {head}, --mode {mode}  (images + instruction + {state} state)")
            w = max(len("mean (pooled)"), *(len(t) for t in r["per_task"]))
            lines.append(
                f"{'task':<{w}}  {'episodes':>8}  {'success':>7}  {'95% CI (Wilson)':>16}  {'expert share':>12}"
            )
            rows = [*r["per_task"].items(), ("mean (pooled)", r["summary"])]
            for task, s in rows:
                lo, hi = s["ci95"]
                lines.append(f"{task:<{w}}  {s['episodes']:>8}  {s['success_rate']:>7.1%}  "
                             f"{f'[{lo:.2f}, {hi:.2f}]':>16}  {s['expert_share']:>12.1%}")
    return "\n".join(lines)


def chart(results: dict[str, Any], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    heads = list(results)
    tasks = list(next(iter(results.values()))["policy"]["per_task"])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(max(10, 2 + 0.9 * len(tasks) * len(heads)), 4.8),
                                 gridspec_kw={"width_ratios": [1, max(1.5, len(tasks) / 2)]})
    x = np.arange(len(heads))
    for k, mode in enumerate(MODES):
        s = [results[h][mode]["summary"] for h in heads]
        y = np.array([v["success_rate"] for v in s])
        err = np.array([[v["success_rate"] - v["ci95"][0] for v in s], [v["ci95"][1] - v["success_rate"] for v in s]])
        ax.bar(x + (k - 0.5) * 0.38, y, 0.38, yerr=err, capsize=3, label="alone" if mode == "policy" else mode)
    ax.axhline(0.69, color="gray", ls="--", lw=0.8, label="Octo baseline 0.69")
    ax.set_xticks(x, [h.removeprefix("vla-") for h in heads])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success (pooled, Wilson 95%)")
    ax.set_title("mean over tasks")
    ax.legend(fontsize=8)
    xt = np.arange(len(tasks))
    n = len(heads) * len(MODES)
    wid = 0.8 / n
    for i, h in enumerate(heads):
        for k, mode in enumerate(MODES):
            y = [results[h][mode]["per_task"][t]["success_rate"] for t in tasks]
            bx.bar(xt + (i * len(MODES) + k - (n - 1) / 2) * wid, y, wid, alpha=1.0 if mode == "policy" else 0.55,
                   color=f"C{i}", label=f"{h.removeprefix('vla-')} {'alone' if mode == 'policy' else mode}")
    bx.set_xticks(xt, [t.removesuffix("-v3") for t in tasks], rotation=30, ha="right", fontsize=8)
    bx.set_ylim(0, 1.05)
    bx.set_title("per task")
    bx.legend(fontsize=7, ncol=len(heads))
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "train_mt10"), help="fresh folder for everything")
    ap.add_argument("--demos-per-task", type=int, default=50)
    ap.add_argument("--train-minutes", type=float, default=30.0, help="wall-clock budget per head")
    ap.add_argument("--episodes-per-task", type=int, default=10, help="evaluation episodes per task and mode")
    ap.add_argument("--tasks", nargs="+", default=None, help="MT10 tasks (default: all 10)")
    ap.add_argument("--heads", nargs="+", default=list(HEADS), choices=HEADS)
    ap.add_argument("--state", choices=("proprio", "full"), default="proprio",
                    help="recorded (and trained-on) state: proprio 4-d (default) or full 39-d (holds object positions)")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lr-schedule", choices=("cosine", "constant"), default="cosine")
    ap.add_argument("--calibration-steps", type=int, default=20, help="first training run, to measure steps/s")
    ap.add_argument("--workers", type=int, default=max(1, min(8, os.cpu_count() or 1)))
    a = ap.parse_args(argv)
    if not COLLAB_DATA.is_file():
        raise SystemExit(f"{COLLAB_DATA} missing: cargo build --release (scripts/setup.sh)")
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    all_: dict[str, Any] = {"config": {**vars(a), "out": str(out), "suite": "MT10", "train_seed_set": "train-v1",
                                       "eval_seed_set": "eval-v1", "modes": list(MODES), "expert": "scripted"}}
    print(f"# train_mt10: {a.demos_per_task} demos/task, {a.train_minutes:g} min/head, {a.episodes_per_task} "
          f"eval episodes/task/mode, state {a.state}, heads {' '.join(a.heads)}, {a.workers} workers", flush=True)
    all_["collect"] = collect(a, out)
    all_["ingest"] = ingest(out, all_["collect"]["recordings"])
    dataset = all_["ingest"]["dataset"]
    all_["train"], results = {}, {}
    for head in a.heads:
        all_["train"][head] = train(a, dataset, head, out)
    for head in a.heads:
        results[head] = {mode: evaluate(a, all_["train"][head]["checkpoint"], head, mode, out) for mode in MODES}
        for mode in MODES:
            s = results[head][mode]["summary"]
            print(f"evaluated {head} --mode {mode}: {s['successes']}/{s['episodes']} = {s['success_rate']:.1%} "
                  f"(expert share {s['expert_share']:.1%}) in {results[head][mode]['wall_s']:.0f} s", flush=True)
    all_["evaluate"] = results
    all_["wall_s"] = time.perf_counter() - t0
    print(table(results, a.state))
    print("\n## summary (mean pooled success)")
    print(f"{'head':<16} {'alone':>7} {'collab:4':>9} {'train steps':>11} {'train s':>8} {'samples/s':>9} "
          f"{'data wait':>9}")
    for head in a.heads:
        tr = all_["train"][head]
        al, co = (results[head][m]["summary"]["success_rate"] for m in MODES)
        sps = tr["samples_per_s"] or 0.0
        wait = tr["data_wait_share"] or 0.0
        print(f"{head:<16} {al:>7.1%} {co:>9.1%} {tr['steps']:>11} {tr['wall_s']:>8.0f} {sps:>9.0f} {wait:>9.1%}")
    best = max(results[h]["policy"]["summary"]["success_rate"] for h in a.heads)
    above = all(results[h]["collab:4"]["summary"]["success_rate"] > results[h]["policy"]["summary"]["success_rate"]
                for h in a.heads)
    all_["targets"] = {"best_policy_alone": best, "best_policy_alone_ge_0.69": best >= 0.69,
                       "collab4_above_alone_every_head": above}
    print(f"\ntargets: best policy-alone {best:.1%} (>= 69%: {best >= 0.69}); collab:4 > alone for every head: {above}")
    (out / "results.json").write_text(json.dumps(all_, indent=2, default=str) + "\n")
    chart(results, out / "results.png",
          f"MT10 eval-v1, {a.episodes_per_task} ep/task; {a.demos_per_task} demos/task, {a.train_minutes:g} min/head, "
          f"images + instruction + {a.state} state")
    print(f"wrote {out / 'results.json'} and {out / 'results.png'} ({all_['wall_s']:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
