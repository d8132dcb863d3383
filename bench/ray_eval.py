"""MT10 evaluation episodes/s on Ray against local worker processes, the same episodes.

    PYTHONPATH=python .venv/bin/python bench/ray_eval.py                 # default size (a few minutes)
    PYTHONPATH=python .venv/bin/python bench/ray_eval.py --quick         # small
    PYTHONPATH=python .venv/bin/python bench/ray_eval.py --address HOST:PORT   # an existing cluster

Runs one `collab evaluate` config (noisy-scripted, policy alone, no camera: the simulator is
the work) two ways, alternately, ``--repeats`` times each: ``--workers W`` (local worker
processes) and ``--ray ADDRESS`` on a one-node cluster started here (`LocalCluster`: loopback,
``--cpus`` CPUs, one task per episode). Each figure is episodes / wall time of the run
(workers' start-up included on both sides: process spawn + imports locally; Ray's connection,
task submission and its workers' imports), best of the repeats. Checks that both give the same
per-episode outcomes. Prints both, the ratio Ray / local (below 1: Ray's overhead on one
machine), and, as arithmetic only (not measured), what N such machines would give if the
episodes spread evenly: N x the one-machine Ray figure, and the wall time of a full MT10
``eval-v1`` evaluation (50 episodes per task) at that rate and this run's mean steps.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))


def one(config) -> tuple[float, dict]:
    from collab.evaluate.core import evaluate

    t0 = time.perf_counter()
    rep = evaluate(config).to_dict()
    return time.perf_counter() - t0, rep


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=None, metavar="TASK", help="default: every MT10 task")
    ap.add_argument("--episodes-per-task", type=int, default=10)
    ap.add_argument("--max-steps", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    ap.add_argument("--cpus", type=int, default=2, help="CPUs of the Ray cluster started here (default 2)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--address", default=None, help="use this Ray cluster instead of starting one")
    ap.add_argument("--quick", action="store_true", help="3 tasks x 2 episodes x 100 steps, 1 repeat")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    from collab.envs.suites import suite_task_names
    from collab.evaluate import EvalConfig
    from collab.ray.cluster import LocalCluster

    a.tasks = a.tasks or list(suite_task_names("MT10"))
    if a.quick:
        a.tasks, a.episodes_per_task, a.max_steps, a.repeats = a.tasks[:3], 2, 100, 1

    cluster = None
    address = a.address
    if address is None:
        t0 = time.perf_counter()
        cluster = LocalCluster(num_cpus=a.cpus).start()
        address = cluster.address
        print(f"Ray cluster {address} ({a.cpus} CPUs) started in {time.perf_counter() - t0:.1f} s", flush=True)
    base = dict(policy="noisy-scripted", suite="MT10", tasks=list(a.tasks), seed_set="eval-v1",
                episodes_per_task=a.episodes_per_task, mode="policy", max_steps=a.max_steps)
    runs: dict[str, list[float]] = {"local": [], "ray": []}
    reports: dict[str, dict] = {}
    try:
        for k in range(a.repeats):
            ways = (("local", EvalConfig(**base, workers=a.workers)), ("ray", EvalConfig(**base, ray=address)))
            for name, cfg in ways:
                wall, rep = one(cfg)
                runs[name].append(wall)
                reports.setdefault(name, rep)
                n = len(rep["episodes"])
                print(f"  {name:<5} run {k + 1}: {n} episodes in {wall:.1f} s = {n / wall:.2f} episodes/s", flush=True)
    finally:
        if cluster is not None:
            cluster.stop()
    same = reports["local"]["episodes"] == reports["ray"]["episodes"]
    episodes = len(reports["local"]["episodes"])
    steps = reports["local"]["summary"]["steps"]
    eps = {name: episodes / min(w) for name, w in runs.items()}
    ratio = eps["ray"] / eps["local"]
    mean_steps = steps / episodes
    full = 10 * 50  # MT10 eval-v1, 50 episodes per task
    projection = {str(n): {"episodes_per_s": n * eps["ray"], "full_mt10_eval_s": full / (n * eps["ray"])}
                  for n in (1, 2, 4, 8, 16)}
    print()
    print(f"{episodes} episodes ({len(a.tasks)} tasks x {a.episodes_per_task}, max {a.max_steps} steps, "
          f"mean {mean_steps:.0f} steps), best of {a.repeats}:")
    print(f"  local worker processes ({a.workers}):  {eps['local']:.2f} episodes/s")
    print(f"  Ray, one node ({a.cpus} CPUs):        {eps['ray']:.2f} episodes/s")
    print(f"  ratio Ray / local: {ratio:.2f} (Ray's overhead on one machine: {(1 - ratio) * 100:.0f}%)")
    print(f"  same per-episode outcomes: {same}")
    print(f"arithmetic, not measured: N machines of {a.cpus} CPUs, episodes spread evenly "
          f"(full MT10 eval-v1 = {full} episodes at {mean_steps:.0f} steps each):")
    for n, p in projection.items():
        print(f"  N={n:>2}: {p['episodes_per_s']:7.2f} episodes/s, full evaluation {p['full_mt10_eval_s']:7.1f} s")
    out = {
        "benchmark": "ray_eval",
        "settings": {**base, "workers": a.workers, "ray_cpus": a.cpus, "repeats": a.repeats,
                     "address": "local cluster" if cluster is not None else address},
        "episodes": episodes,
        "steps": steps,
        "wall_s": runs,
        "episodes_per_s": eps,
        "ratio_ray_over_local": ratio,
        "same_outcomes": same,
        "projection": projection,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "load_avg": os.getloadavg()},
    }
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
