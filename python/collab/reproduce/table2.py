"""``collab reproduce table2``: each model alone and with the scripted expert every N policy
steps, on the same episodes; the paper's Table II (per task at one N, with an improvement
row) and its success-vs-N figure.

``build`` turns the evaluations into the result (pure arithmetic, no episode runs):

- a model's success in a mode is the mean over tasks of per-task success (the paper's
  average; with K episodes per task it equals the pooled rate), with the pooled Wilson 95%
  interval;
- ``improvement`` at N = success(collab:N) - success(policy alone);
- ``expert_share`` = expert steps / steps, pooled over the mode's episodes; the fixed
  schedule's share is ~1/(N+1), a little less where an episode ends mid-cycle;
- the trend check: success should not fall as N falls (`stats.monotone_within_intervals`).

Outputs under ``--out``: ``results.json`` (``collab.reproduce.table2.v1``), ``table.md``,
``success_vs_n.png``, and ``evals/<model>/<mode>.json`` (every evaluation, reused on a rerun).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .config import ReproduceError, Table2Config
from .evals import Evaluations, env_revisions, measured_span, run_as_command, summary_cell, write_outputs
from .stats import monotone_within_intervals

PNG = "success_vs_n.png"
SCHEMA = "collab.reproduce.table2.v1"

#: The paper's Table II (MT10, N=4: policy alone -> with the expert) and its MT50 averages.
PAPER = {
    "MT10": {"pi0": (0.754, 0.846), "OpenVLA": (0.854, 0.924), "Octo": (0.692, 0.716)},
    "MT50_gain": {4: 0.135, 1: 0.261},
}


def modes(ns: list[int]) -> list[str]:
    return ["policy", *(f"collab:{n}" for n in ns)]


def build(config: Mapping[str, Any], reports: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """``reports[label][mode]``: evaluation dicts (`EvalReport.to_dict`) with modes
    ``policy`` and ``collab:N`` for each N of ``config["ns"]``. Returns the result."""
    ns = [int(n) for n in config["ns"]]
    table_n = int(config["table_n"])
    models: dict[str, Any] = {}
    for label, by_mode in reports.items():
        missing = [m for m in modes(ns) if m not in by_mode]
        if missing:
            raise ReproduceError(f"model {label}: no evaluation for mode(s) {missing}")
        alone = summary_cell(by_mode["policy"])
        rows = {}
        for n in ns:
            cell = summary_cell(by_mode[f"collab:{n}"])
            cell["improvement"] = cell["success"] - alone["success"]
            cell["schedule_share"] = 1.0 / (n + 1)
            rows[str(n)] = cell
        base_tasks = by_mode["policy"]["per_task"]
        table_tasks = by_mode[f"collab:{table_n}"]["per_task"]
        per_task = {
            t: {"alone": base_tasks[t]["success_rate"], "collab": table_tasks[t]["success_rate"]} for t in base_tasks
        }
        # The policy alone is the N -> infinity end of the curve.
        points = [(n, rows[str(n)]["success"], *rows[str(n)]["ci95"]) for n in ns]
        trend = monotone_within_intervals([*points, (10**9, alone["success"], *alone["ci95"])])
        models[label] = {
            "policy": by_mode["policy"]["config"]["policy"],
            "policy_name": by_mode["policy"]["config"].get("policy_name"),
            "alone": alone,
            "n": rows,
            "per_task": per_task,
            "table": {
                "n": table_n,
                "mean_alone": alone["success"],
                "mean_collab": rows[str(table_n)]["success"],
                "improvement": rows[str(table_n)]["improvement"],
            },
            "trend": trend,
        }
    return {
        "schema": SCHEMA,
        "config": dict(config),
        "env_revisions": env_revisions(r for by_mode in reports.values() for r in by_mode.values()),
        "measured": measured_span(r for by_mode in reports.values() for r in by_mode.values()),
        "models": models,
        "paper": PAPER,
    }


def _pct(x: float) -> str:
    return f"{x:.1%}"


def _signed(x: float) -> str:
    return f"{x * 100:+.1f}"


def markdown(result: Mapping[str, Any]) -> str:
    """The two tables (success vs N; per task at ``table_n``) and the trend lines."""
    c, models = result["config"], result["models"]
    labels = list(models)
    ns = [str(n) for n in c["ns"]]
    k = c["episodes_per_task"]
    where = f"{c['suite']}{' (' + ', '.join(c['tasks']) + ')' if c.get('tasks') else ''}, seed set {c['seed_set']}"
    out = [
        f"**Success against N** — {where}, {k} episodes per task and mode, expert `{c['expert']}`; success is "
        "the mean over tasks, [95% Wilson interval], gain = points over the policy alone, share = expert steps / "
        "steps (the schedule's 1/(N+1) in brackets).",
        "",
    ]
    head = "| mode | " + " | ".join(f"{m} success | {m} gain | {m} share" for m in labels) + " |"
    out += [head, "|" + "---|" * (1 + 3 * len(labels))]
    row = "| policy alone | " + " | ".join(
        f"{_pct(models[m]['alone']['success'])} [{_pct(models[m]['alone']['ci95'][0])}, "
        f"{_pct(models[m]['alone']['ci95'][1])}] | — | 0.0%"
        for m in labels
    )
    out.append(row + " |")
    for n in ns:
        cells = []
        for m in labels:
            r = models[m]["n"][n]
            cells.append(
                f"{_pct(r['success'])} [{_pct(r['ci95'][0])}, {_pct(r['ci95'][1])}] | {_signed(r['improvement'])} | "
                f"{_pct(r['expert_share'])} ({_pct(r['schedule_share'])})"
            )
        out.append(f"| N={n} | " + " | ".join(cells) + " |")
    tn = c["table_n"]
    out += ["", f"**Table II** — per task, the policy alone and with the expert at N={tn} ({k} episodes each).", ""]
    out.append("| task | " + " | ".join(f"{m} alone | {m} N={tn}" for m in labels) + " |")
    out.append("|" + "---|" * (1 + 2 * len(labels)))
    tasks = list(next(iter(models.values()))["per_task"]) if models else []
    for t in tasks:
        cells = [f"{models[m]['per_task'][t]['alone']:.2f} | {models[m]['per_task'][t]['collab']:.2f}" for m in labels]
        out.append(f"| {t} | " + " | ".join(cells) + " |")
    out.append(
        "| **mean** | "
        + " | ".join(
            f"{models[m]['table']['mean_alone']:.3f} | {models[m]['table']['mean_collab']:.3f}" for m in labels
        )
        + " |"
    )
    out.append(
        "| **improvement** | " + " | ".join(f" | {models[m]['table']['improvement']:+.3f}" for m in labels) + " |"
    )
    paper = result.get("paper", PAPER)
    if c["suite"] == "MT50":
        gains = "; ".join(f"{g:+.3f} at N={n}" for n, g in paper["MT50_gain"].items())
        out += ["", f"Paper (MT50, average gain over the policy alone): {gains}; at N=32 almost none."]
    else:
        pairs = "; ".join(f"{name} {a:.3f} -> {b:.3f} ({b - a:+.3f})" for name, (a, b) in paper["MT10"].items())
        out += ["", f"Paper (MT10, N=4, alone -> with the expert): {pairs}."]
    out.append("")
    for m in labels:
        tr = models[m]["trend"]
        if tr["monotone_within_intervals"]:
            verdict = "holds: success does not fall as N falls (within the 95% intervals)"
        else:
            pairs = ", ".join(f"N={a} > N={b}" for a, b in tr["violations"])
            verdict = f"does NOT hold within the intervals: {pairs}"
        drops = len(tr["point_drops"])
        out.append(f"- {m}: the trend {verdict}; point estimates fall in {drops} of the ordered pairs.")
    return "\n".join(out) + "\n"


def plot(result: Mapping[str, Any], path: Path) -> Path:
    """Success against N per model (Wilson intervals; the policy alone dashed) and the expert
    share against N next to 1/(N+1)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    c, models = result["config"], result["models"]
    ns = [int(n) for n in c["ns"]]
    fig = Figure(figsize=(10, 4), dpi=110, layout="constrained")
    ax, ax2 = fig.subplots(1, 2)
    colors = ["#4C72B0", "#DD8452", "#55A868", "#C44E52", "#8172B3", "#937860"]
    for i, (label, m) in enumerate(models.items()):
        col = colors[i % len(colors)]
        ys = [m["n"][str(n)]["success"] for n in ns]
        lo = [y - m["n"][str(n)]["ci95"][0] for n, y in zip(ns, ys, strict=True)]
        hi = [m["n"][str(n)]["ci95"][1] - y for n, y in zip(ns, ys, strict=True)]
        # models side by side at each N (a small shift on the log axis), so their bars do not hide each other
        shift = 2 ** (0.06 * (i - (len(models) - 1) / 2))
        ax.errorbar(
            [n * shift for n in ns], ys, yerr=[lo, hi], color=col, marker="o", capsize=3, label=f"{label} + expert"
        )
        ax.axhline(m["alone"]["success"], color=col, ls="--", lw=1, label=f"{label} alone")
        ax2.plot(ns, [m["n"][str(n)]["expert_share"] for n in ns], color=col, marker="o", label=label)
    ax2.plot(ns, [1 / (n + 1) for n in ns], color="black", ls=":", label="1/(N+1)")
    for a in (ax, ax2):
        a.set_xscale("log", base=2)
        a.set_xticks(ns, [str(n) for n in ns])
        a.invert_xaxis()
        a.set_xlabel("N (policy steps per expert step)")
        a.grid(alpha=0.3)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success (mean over tasks)")
    ax.set_title(f"{c['suite']}: success against N ({c['episodes_per_task']} ep/task)", fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    ax2.set_ylabel("expert share of steps")
    ax2.set_title("expert share against N", fontsize=10)
    ax2.legend(fontsize=7)
    fig.savefig(path, format="png")
    return path


def run(config: Table2Config) -> dict[str, Any]:
    """Runs (or reuses) every evaluation, then writes results.json, table.md and the plot."""
    evals = Evaluations.under(config)
    reports: dict[str, dict[str, Any]] = {}
    for model in config.model_list:
        reports[model.label] = {}
        for mode in modes(config.ns):
            print(f"reproduce table2: {model.label} {mode}", file=sys.stderr)
            reports[model.label][mode] = evals.get(model, mode).to_dict()
    return write(config, reports)


def result_config(config: Table2Config) -> dict[str, Any]:
    return config.describe(ns=config.ns, table_n=config.table_n)


def write(config: Table2Config, reports: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    result = build(result_config(config), reports)
    write_outputs(str(config.out), result, markdown(result), plot, PNG)
    return result


def run_command(config) -> int:
    return run_as_command("table2", run, markdown, config, PNG)


__all__ = ["PAPER", "SCHEMA", "build", "markdown", "modes", "plot", "run", "run_command", "write"]
