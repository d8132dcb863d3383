"""The ``collab`` command line (console script ``collab = collab.cli:main``).

    collab collect --suite MT10 --episodes-per-task 50 --out recordings/
    collab run --suite MT10 --policy noisy-scripted --expert scripted --n 4 \\
               --seed-set eval-v1 --out recordings/ [--workers 2] [--image-size 64] [--episodes-per-task K]
    collab seeds [--suite MT10] [--seed-set eval-v1]       # list a seed set's episodes
    collab inspect recordings/x.mcap                       # summary of a recording
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence


def _add_common(p: argparse.ArgumentParser, *, default_seed_set: str) -> None:
    p.add_argument("--suite", default="MT10", choices=["MT10", "MT50"])
    p.add_argument("--seed-set", default=default_seed_set, help=f"named seed set (default {default_seed_set})")
    p.add_argument("--tasks", nargs="+", default=None, metavar="TASK", help="restrict to these tasks")
    p.add_argument("--episodes-per-task", type=int, default=None, metavar="K", help="first K variants per task (default: all 50)")
    p.add_argument("--out", default=None, help="directory for the MCAP recordings (default: do not record)")
    p.add_argument("--session", default=None, help="recording file stem (default: suite-seedset-schedule-time-uid)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (each writes its own session file)")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--image-format", default="png", choices=["png", "jpeg"])
    p.add_argument("--state", default="full", choices=["full", "proprio"])
    p.add_argument("--no-images", action="store_true", help="do not render or record camera frames")
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--salt", type=int, default=0, help="changes policy/expert noise seeds, not the task variants")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (instead of the table)")
    p.add_argument("--no-progress", action="store_true")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="collab", description="VLA-expert collaboration: collect, run, inspect.")
    sub = ap.add_subparsers(dest="cmd", required=True)

    c = sub.add_parser("collect", help="scripted expert demonstrations (expert only, N=0)")
    _add_common(c, default_seed_set="train-v1")
    c.add_argument("--expert", default="scripted")

    r = sub.add_parser("run", help="policy + expert collaboration on a fixed schedule")
    _add_common(r, default_seed_set="eval-v1")
    r.add_argument("--policy", default="noisy-scripted")
    r.add_argument("--expert", default="scripted")
    r.add_argument("--n", type=int, default=4, help="FixedInterval(N): N policy steps, then 1 expert step")
    r.add_argument("--schedule", default=None, help="overrides --n: fixed-interval:N | policy-only | expert-only")
    r.add_argument("--noise-std", type=float, default=None, help="noisy-scripted: Gaussian action noise std")
    r.add_argument("--dropout", type=float, default=None, help="noisy-scripted: probability of a zero action")
    r.add_argument("--expert-latency", type=float, default=None, help="scripted expert: reported latency (s)")

    s = sub.add_parser("seeds", help="list the episodes of a seed set")
    s.add_argument("--suite", default="MT10", choices=["MT10", "MT50"])
    s.add_argument("--seed-set", default="eval-v1")
    s.add_argument("--episodes-per-task", type=int, default=None)
    s.add_argument("--fingerprint", action="store_true", help="also build the suite and print its fingerprint")

    i = sub.add_parser("inspect", help="summarize a collab.v1 recording")
    i.add_argument("paths", nargs="+")
    i.add_argument("--json", action="store_true")
    return ap


def _run_config(a: argparse.Namespace, *, collect: bool):
    from .runner import EnvConfig, RecordConfig, RunConfig

    if collect:
        schedule, policy, pkw, ekw = "expert-only", None, {}, {}
    else:
        schedule = a.schedule or f"fixed-interval:{a.n}"
        policy = a.policy
        pkw = {}
        if a.noise_std is not None:
            pkw["noise_std"] = a.noise_std
        if a.dropout is not None:
            pkw["dropout"] = a.dropout
        ekw = {} if a.expert_latency is None else {"latency_s": a.expert_latency}
    return RunConfig(
        env=EnvConfig(suite=a.suite, image_size=a.image_size, state=a.state, render=not a.no_images),
        record=RecordConfig(out=a.out, session=a.session, image_format=a.image_format),
        seed_set=a.seed_set,
        tasks=a.tasks,
        episodes_per_task=a.episodes_per_task,
        salt=a.salt,
        schedule=schedule,
        policy=policy,
        policy_kwargs=pkw,
        expert=a.expert,
        expert_kwargs=ekw,
        max_steps=a.max_steps,
        workers=a.workers,
    )


def _cmd_run(a: argparse.Namespace, *, collect: bool) -> int:
    from .runner import Runner

    cfg = _run_config(a, collect=collect)
    report = Runner(cfg).run(progress=not a.no_progress)
    if a.json:
        d = report.to_dict()
        print(json.dumps(d, indent=2, default=str))
    else:
        print(report.table())
        t = report.total
        print(
            f"\n{t.episodes} episodes, {t.steps} steps ({t.expert_steps} expert) in {report.wall_time_s:.1f} s "
            f"({t.steps / max(report.wall_time_s, 1e-9):.0f} steps/s); expert waiting {t.expert_wait_s:.2f} s"
        )
        for p in report.recordings:
            print(f"recorded: {p}")
    return 0


def _cmd_seeds(a: argparse.Namespace) -> int:
    from .envs import episodes, get_seed_set, suite_for

    ss = get_seed_set(a.seed_set)
    eps = episodes(ss, a.suite, episodes_per_task=a.episodes_per_task)
    print(f"# seed set {ss.name}: {a.suite}(seed={ss.benchmark_seed}), {len(eps)} episodes  ({ss.description})")
    for e in eps:
        print(f"{e.index}\t{e.task}\t{e.variant}\t{e.seed}")
    if a.fingerprint:
        suite = suite_for(ss, a.suite)
        print("# fingerprint", suite.fingerprint([(e.task, e.variant) for e in eps]))
    return 0


def _cmd_inspect(a: argparse.Namespace) -> int:
    from .record import read_recording

    out = []
    for p in a.paths:
        r = read_recording(p)
        eps = [
            {
                "uid": e.uid,
                "task": e.start.task,
                "schedule": e.start.schedule,
                "steps": len(e.steps),
                "expert_steps": e.expert_steps,
                "complete": e.complete,
                "success": bool(e.end.success) if e.end else None,
                "reason": e.end.reason if e.end else None,
            }
            for e in r.episodes
        ]
        out.append(
            {
                "path": p,
                "profile": r.profile,
                "recording_uid": r.recording_uid,
                "truncated": r.truncated,
                "error": r.error,
                "episodes": eps,
            }
        )
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for f in out:
            print(f"{f['path']}: profile {f['profile']}, uid {f['recording_uid']}, {len(f['episodes'])} episodes"
                  + (f", TRUNCATED ({f['error']})" if f["truncated"] else ""))
            for e in f["episodes"]:
                state = ("success" if e["success"] else e["reason"]) if e["complete"] else "CUT"
                print(f"  {e['uid'][:8]}  {e['task']:<28} {e['steps']:>4} steps  {e['expert_steps']:>4} expert  {state}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    if a.cmd == "collect":
        return _cmd_run(a, collect=True)
    if a.cmd == "run":
        return _cmd_run(a, collect=False)
    if a.cmd == "seeds":
        return _cmd_seeds(a)
    if a.cmd == "inspect":
        return _cmd_inspect(a)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
