"""``collab reproduce adaptive``: the paper's fixed schedule (``collab:N``) against the adaptive
hand-off (``adaptive:SHARE``, the expert takes the steps where the policy is least sure, its
threshold tuned online to SHARE; docs/schedules.md) at the same expert share, on the same
episodes, with the policy alone for reference.

Per model: success (mean over tasks, pooled Wilson interval), the realised expert share,
successes per expert step (successes / expert steps: what an expert's effort buys) and the
paired difference adaptive - fixed over the episodes both ran (Newcombe's interval, McNemar's
exact p; `stats.paired_difference`), reported whichever way it goes.

Outputs under ``--out``: ``results.json`` (``collab.reproduce.adaptive.v1``), ``table.md``,
``adaptive_vs_fixed.png`` and ``evals/``.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .config import AdaptiveConfig, ReproduceError
from .evals import Evaluations, env_revisions, measured_span, run_as_command, summary_cell, write_outputs
from .stats import paired_difference

PNG = "adaptive_vs_fixed.png"
SCHEMA = "collab.reproduce.adaptive.v1"


def modes(n: int, share: float) -> dict[str, str]:
    return {"alone": "policy", "fixed": f"collab:{n}", "adaptive": f"adaptive:{share:g}"}


def _arm(report: Mapping[str, Any]) -> dict[str, Any]:
    cell = summary_cell(report)
    cell["successes_per_expert_step"] = cell["successes"] / cell["expert_steps"] if cell["expert_steps"] else None
    cell["per_task"] = {t: v["success_rate"] for t, v in report["per_task"].items()}
    cell["uncertainty"] = _uncertainty(report["episodes"])
    return cell


def _uncertainty(episodes) -> dict[str, float | None]:
    """The policy's mean uncertainty at the expert's and at its own steps, weighted by steps
    (adaptive runs only: the episodes carry it where the schedule asked)."""
    out: dict[str, float | None] = {}
    for who, key, n in (
        ("expert", "uncertainty_expert_mean", "expert_steps"),
        ("policy", "uncertainty_policy_mean", "policy_steps"),
    ):
        got = [(e[key], e[n]) for e in episodes if e.get(key) is not None]
        steps = sum(w for _, w in got)
        out[who] = sum(u * w for u, w in got) / steps if steps else None
    return out


def build(config: Mapping[str, Any], reports: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """``reports[label]["alone" | "fixed" | "adaptive"]``: evaluation dicts."""
    models = {}
    for label, arms in reports.items():
        missing = [a for a in ("alone", "fixed", "adaptive") if a not in arms]
        if missing:
            raise ReproduceError(f"model {label}: no evaluation for {missing}")
        out = {k: _arm(arms[k]) for k in ("alone", "fixed", "adaptive")}
        out["adaptive_minus_fixed"] = paired_difference(arms["adaptive"]["episodes"], arms["fixed"]["episodes"])
        out["share_gap"] = out["adaptive"]["expert_share"] - out["fixed"]["expert_share"]
        models[label] = out
    return {
        "schema": SCHEMA,
        "config": dict(config),
        "env_revisions": env_revisions(r for arms in reports.values() for r in arms.values()),
        "measured": measured_span(r for arms in reports.values() for r in arms.values()),
        "models": models,
    }


def markdown(result: Mapping[str, Any]) -> str:
    c = result["config"]
    out = [
        f"**Adaptive hand-off against the fixed schedule** — {c['suite']}, seed set {c['seed_set']}, "
        f"{c['episodes_per_task']} episodes per task and arm, expert `{c['expert']}`; fixed = `collab:{c['n']}`, "
        f"adaptive = `adaptive:{c['share']:g}` (target share {c['share']:.1%}). Success: mean over tasks [95% "
        "Wilson]; difference: adaptive - fixed on the same episodes [Newcombe 95%], McNemar exact p.",
        "",
        "| model | alone | fixed | adaptive | share fixed | share adaptive | successes / expert step fixed | "
        "adaptive | adaptive - fixed | p |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(a: Mapping[str, Any]) -> str:
        return f"{a['success']:.1%} [{a['ci95'][0]:.1%}, {a['ci95'][1]:.1%}]"

    def per(a: Mapping[str, Any]) -> str:
        v = a["successes_per_expert_step"]
        return "—" if v is None else f"{v:.4f}"

    for label, m in result["models"].items():
        d = m["adaptive_minus_fixed"]
        out.append(
            f"| {label} | {cell(m['alone'])} | {cell(m['fixed'])} | {cell(m['adaptive'])} | "
            f"{m['fixed']['expert_share']:.1%} | {m['adaptive']['expert_share']:.1%} | {per(m['fixed'])} | "
            f"{per(m['adaptive'])} | {d['difference'] * 100:+.1f} [{d['ci95'][0] * 100:+.1f}, "
            f"{d['ci95'][1] * 100:+.1f}] ({d['first_only']} vs {d['second_only']} discordant) | "
            f"{d['p_mcnemar']:.3f} |"
        )
    notes = []
    for label, m in result["models"].items():
        u = m["adaptive"].get("uncertainty") or {}
        if u.get("expert") is not None and u.get("policy"):
            notes.append(
                f"- {label}: the policy's mean uncertainty at the adaptive arm's expert steps "
                f"{u['expert']:.4g} vs {u['policy']:.4g} at its own ({u['expert'] / u['policy']:.2f}x)"
            )
    if notes:
        out += ["", *notes]
    return "\n".join(out) + "\n"


def plot(result: Mapping[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    models = result["models"]
    labels = list(models)
    fig = Figure(figsize=(9, 3.8), dpi=110, layout="constrained")
    ax, ax2 = fig.subplots(1, 2)
    arms = [("alone", "#8C8C8C"), ("fixed", "#4C72B0"), ("adaptive", "#DD8452")]
    w = 0.26
    for j, (arm, col) in enumerate(arms):
        xs = [i + (j - 1) * w for i in range(len(labels))]
        ys = [models[m][arm]["success"] for m in labels]
        err = [
            [y - models[m][arm]["ci95"][0] for m, y in zip(labels, ys, strict=True)],
            [models[m][arm]["ci95"][1] - y for m, y in zip(labels, ys, strict=True)],
        ]
        ax.bar(xs, ys, width=w, color=col, label=arm)
        ax.errorbar(xs, ys, yerr=err, fmt="none", ecolor="black", capsize=3, lw=1)
        if arm != "alone":
            ax2.bar(
                xs, [models[m][arm]["successes_per_expert_step"] or 0.0 for m in labels], width=w, color=col, label=arm
            )
    for a in (ax, ax2):
        a.set_xticks(range(len(labels)), labels, fontsize=8)
        a.grid(axis="y", alpha=0.3)
        a.legend(fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("success (95% Wilson)")
    ax.set_title(f"success at expert share {result['config']['share']:.0%}", fontsize=10)
    ax2.set_ylabel("successes per expert step")
    ax2.set_title("what an expert step buys", fontsize=10)
    fig.savefig(path, format="png")
    return path


def result_config(config: AdaptiveConfig) -> dict[str, Any]:
    return config.describe(n=config.n, share=config.share)


def run(config: AdaptiveConfig) -> dict[str, Any]:
    evals = Evaluations.under(config)
    reports: dict[str, dict[str, Any]] = {}
    for model in config.model_list:
        reports[model.label] = {}
        for arm, mode in modes(config.n, float(config.share)).items():
            print(f"reproduce adaptive: {model.label} {mode}", file=sys.stderr)
            reports[model.label][arm] = evals.get(model, mode).to_dict()
    result = build(result_config(config), reports)
    write_outputs(str(config.out), result, markdown(result), plot, PNG)
    return result


def run_command(config) -> int:
    return run_as_command("adaptive", run, markdown, config, PNG)


__all__ = ["SCHEMA", "build", "markdown", "modes", "plot", "run", "run_command"]
