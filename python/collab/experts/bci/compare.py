"""``collab bci compare``: the time efficiency of pure BCI control against BCI + policy.

The paper's comparison: a user who drives the arm by SSVEP decisions alone waits one decision
window per step; with a policy acting between decisions (the BCI taking one step every N
policy steps, asynchronously) the same episode takes a fraction of the wall time. Every arm
runs the same seed-set episodes (task, variant, seed) through the runner and reports success,
steps and wall time, decision latency included (`BCICompareConfig` says what each arm is).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from .config import BCICompareConfig

ARMS = ("bci", "bci+policy", "policy")
SCHEDULES = {"bci": "expert-only", "policy": "policy-only"}


def arm_config(cfg: BCICompareConfig, arm: str):
    """The `RunConfig` of one arm."""
    from ...runner import EnvConfig, RecordConfig, RunConfig

    schedule = SCHEDULES.get(arm, f"fixed-interval:{cfg.n}")
    uses_policy, uses_bci = arm != "bci", arm != "policy"
    record = RecordConfig()
    if cfg.out is not None:
        record = RecordConfig(out=str(Path(cfg.out) / arm.replace("+", "-")), session=arm.replace("+", "-"))
    return RunConfig(
        env=EnvConfig(render=False),
        record=record,
        seed_set=cfg.seed_set,
        tasks=list(cfg.tasks),
        episodes_per_task=cfg.episodes,
        schedule=schedule,
        policy=cfg.policy if uses_policy else None,
        policy_kwargs={"noise_std": cfg.noise_std} if uses_policy and cfg.policy == "noisy-scripted" else {},
        expert="bci-sim" if uses_bci else None,
        expert_kwargs=(
            {"window_s": cfg.bci_window, "snr_db": cfg.bci_snr_db, "method": cfg.bci_decoder} if uses_bci else {}
        ),
        max_steps=cfg.max_steps,
        control_period_s=1.0 / cfg.control_hz if cfg.control_hz > 0 else 0.0,
        workers=cfg.workers,
    )


def _mean(xs) -> float | None:
    xs = list(xs)
    return sum(xs) / len(xs) if xs else None


def summarize_arm(results) -> dict[str, Any]:
    """Success, steps and wall time (mean per episode; over successes only as well)."""
    ok = [r for r in results if r.success]
    return {
        "episodes": len(results),
        "successes": len(ok),
        "success_rate": len(ok) / len(results) if results else 0.0,
        "mean_steps": _mean(r.steps for r in results),
        "mean_expert_steps": _mean(r.expert_steps for r in results),
        "mean_wall_time_s": _mean(r.wall_time_s for r in results),
        "mean_wall_time_success_s": _mean(r.wall_time_s for r in ok),
        "mean_expert_wait_s": _mean(r.expert_wait_s for r in results),
        "mean_decision_latency_s": (
            sum(r.expert_latency_s for r in results) / max(1, sum(r.expert_steps for r in results))
            if any(r.expert_steps for r in results)
            else None
        ),
        "decisions_dropped": sum(r.expert_dropped for r in results),
    }


def compare(cfg: BCICompareConfig, *, progress: bool = False) -> dict[str, Any]:
    """Runs the three arms; ``{"arms": {arm: summary}, "episodes": [...], "paired": {...},
    "config": {...}}``. ``paired`` is over the episodes both BCI arms solved: their mean
    wall times and the ratio pure / with policy."""
    from ...runner import Runner, apply_policy_env

    reports = {}
    for arm in ARMS:
        rc = arm_config(cfg, arm)
        if rc.policy is not None:
            rc = apply_policy_env(rc)
        reports[arm] = Runner(rc).run(progress=progress)
    by_key = {arm: {(r.task, r.variant, r.seed): r for r in rep.results} for arm, rep in reports.items()}
    episodes = []
    for key in ((r.task, r.variant, r.seed) for r in reports["bci"].results):  # in episode order
        row: dict[str, Any] = {"task": key[0], "variant": key[1], "seed": key[2]}
        for arm in ARMS:
            r = by_key[arm].get(key)
            if r is not None:
                row[arm] = {
                    "success": r.success,
                    "steps": r.steps,
                    "expert_steps": r.expert_steps,
                    "wall_time_s": r.wall_time_s,
                    "expert_wait_s": r.expert_wait_s,
                    "decisions_dropped": r.expert_dropped,
                }
        episodes.append(row)
    both = [e for e in episodes if e["bci"]["success"] and e.get("bci+policy", {}).get("success")]
    pure, mixed = _mean(e["bci"]["wall_time_s"] for e in both), _mean(e["bci+policy"]["wall_time_s"] for e in both)
    per_task = {}
    for task in cfg.tasks:
        rows = [e for e in episodes if e["task"] == task]
        per_task[task] = {
            arm: {
                "success_rate": _mean(float(e[arm]["success"]) for e in rows),
                "mean_steps": _mean(e[arm]["steps"] for e in rows),
                "mean_wall_time_s": _mean(e[arm]["wall_time_s"] for e in rows),
            }
            for arm in ARMS
        }
    return {
        "arms": {arm: summarize_arm(rep.results) for arm, rep in reports.items()},
        "per_task": per_task,
        "paired": {
            "episodes_both_succeeded": len(both),
            "bci_mean_wall_time_s": pure,
            "bci_policy_mean_wall_time_s": mixed,
            "time_ratio": pure / mixed if pure and mixed else None,
        },
        "episodes": episodes,
        "recordings": {arm: rep.recordings for arm, rep in reports.items()},
        "config": {**dataclasses.asdict(cfg), "schedules": {a: arm_config(cfg, a).schedule for a in ARMS}},
    }


def table(result: dict[str, Any]) -> str:
    c = result["config"]
    lines = [
        f"{len(result['episodes'])} episodes ({', '.join(c['tasks'])}; {c['seed_set']}); BCI: {c['bci_window']:g} s "
        f"windows, {c['bci_snr_db']:g} dB, {c['bci_decoder']}; policy {c['policy']}; N={c['n']}; "
        + (f"{c['control_hz']:g} Hz control" if c["control_hz"] else "unpaced"),
        f"{'arm':<11} {'success':>8} {'mean steps':>11} {'expert steps':>13} {'wall s/ep':>10} {'wall s/success':>15} "
        f"{'dropped':>8}",
    ]
    for arm, s in result["arms"].items():
        ws = s["mean_wall_time_success_s"]
        lines.append(
            f"{arm:<11} {s['success_rate']:>8.0%} {s['mean_steps']:>11.1f} {s['mean_expert_steps']:>13.1f} "
            f"{s['mean_wall_time_s']:>10.2f} {('-' if ws is None else f'{ws:.2f}'):>15} {s['decisions_dropped']:>8}"
        )
    p = result["paired"]
    if p["time_ratio"] is not None:
        lines.append(
            f"both BCI arms solved {p['episodes_both_succeeded']} episodes: {p['bci_mean_wall_time_s']:.2f} s pure "
            f"BCI vs {p['bci_policy_mean_wall_time_s']:.2f} s with the policy ({p['time_ratio']:.1f}x less time)"
        )
    else:
        lines.append("no episode was solved by both BCI arms: no paired time ratio")
    return "\n".join(lines)


def run_command(cfg: BCICompareConfig, *, as_json: bool = False, progress: bool = False) -> int:
    result = compare(cfg, progress=progress)
    print(json.dumps(result, indent=2, default=str) if as_json else table(result))
    return 0


__all__ = ["ARMS", "arm_config", "compare", "run_command", "summarize_arm", "table"]
