"""The evaluation result: per-episode outcomes, per-task success with Wilson intervals, the
expert's share of steps; its JSON, its table and its bar chart.

JSON (``schema: collab.evaluation.v1``)::

    schema      "collab.evaluation.v1"
    config      policy, policy_name, checkpoint, suite, tasks, seed_set, benchmark_seed,
                episodes_per_task, mode, schedule, expert, max_steps, stop_on_success, env,
                confidence, interval, suite_fingerprint, versions
    summary     episodes, successes, success_rate, ci95 [low, high], mean_task_success,
                steps, expert_steps, expert_share, mean_steps
    per_task    task -> the same fields for that task (suite order)
    episodes    [{index, task, variant, seed, success, steps, expert_steps, policy_steps,
                  reason, trajectory_sha256[, uncertainty_expert_mean, uncertainty_policy_mean]}]
                (episode order: task-major, then variant; the uncertainty means only where an
                adaptive schedule asked the policy)
    timing      wall_time_s, steps_per_s, workers, started_at, episode_wall_time_s [..]

Everything but ``timing`` depends only on the config (and the installed versions): two runs
give byte-identical ``config`` / ``summary`` / ``per_task`` / ``episodes``. An episode is
identified by ``(task, variant, seed)`` (the seed set fixes both), so two evaluations of the
same seed set pair up episode by episode (`pair_episodes`).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .stats import wilson_interval

SCHEMA = "collab.evaluation.v1"
CONFIDENCE = 0.95
EPISODE_KEYS = (
    "index",
    "task",
    "variant",
    "seed",
    "success",
    "steps",
    "expert_steps",
    "policy_steps",
    "reason",
    "trajectory_sha256",
)


def _stats(episodes: Sequence[Mapping[str, Any]], confidence: float = CONFIDENCE) -> dict[str, Any]:
    n = len(episodes)
    k = sum(bool(e["success"]) for e in episodes)
    steps = sum(int(e["steps"]) for e in episodes)
    expert = sum(int(e["expert_steps"]) for e in episodes)
    lo, hi = wilson_interval(k, n, confidence)
    return {
        "episodes": n,
        "successes": k,
        "success_rate": k / n if n else 0.0,
        "ci95": [lo, hi],
        "steps": steps,
        "expert_steps": expert,
        "expert_share": expert / steps if steps else 0.0,
        "mean_steps": steps / n if n else 0.0,
    }


def summarize_episodes(
    episodes: Sequence[Mapping[str, Any]], confidence: float = CONFIDENCE
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """``(per_task, summary)``: per-task statistics (in the episodes' task order) and the
    pooled ones. ``summary.success_rate`` pools every episode (equal to the mean over tasks
    when every task has K episodes); ``mean_task_success`` is the plain mean over tasks."""
    by: dict[str, list[Mapping[str, Any]]] = {}
    for e in episodes:
        by.setdefault(e["task"], []).append(e)
    per_task = {t: {"task": t, **_stats(eps, confidence)} for t, eps in by.items()}
    summary = _stats(list(episodes), confidence)
    rates = [s["success_rate"] for s in per_task.values()]
    summary["tasks"] = len(per_task)
    summary["mean_task_success"] = sum(rates) / len(rates) if rates else 0.0
    return per_task, summary


@dataclass
class EvalReport:
    config: dict[str, Any]
    episodes: list[dict[str, Any]]
    timing: dict[str, Any]

    def __post_init__(self) -> None:
        self.per_task, self.summary = summarize_episodes(self.episodes, self.config.get("confidence", CONFIDENCE))

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "config": self.config,
            "summary": self.summary,
            "per_task": self.per_task,
            "episodes": self.episodes,
            "timing": self.timing,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EvalReport:
        if d.get("schema") != SCHEMA:
            raise ValueError(f"not a {SCHEMA} result (schema: {d.get('schema')!r})")
        return cls(config=dict(d["config"]), episodes=[dict(e) for e in d["episodes"]], timing=dict(d["timing"]))

    @classmethod
    def load(cls, path: str | Path) -> EvalReport:
        return cls.from_dict(json.loads(Path(path).read_text()))

    # ------------------------------------------------------------------ outputs
    def table(self) -> str:
        rows = [*self.per_task.values(), {"task": "all", **self.summary}]
        w = max(len("task"), *(len(r["task"]) for r in rows))
        head = (
            f"{'task':<{w}}  {'episodes':>8}  {'success':>7}  {'95% CI (Wilson)':>16}  {'mean steps':>10}  "
            f"{'expert share':>12}"
        )
        lines = [head, "-" * len(head)]
        for r in rows:
            if r is rows[-1]:
                lines.append("-" * len(head))
            lo, hi = r["ci95"]
            ci = f"[{lo:5.1%}, {hi:5.1%}]"
            lines.append(
                f"{r['task']:<{w}}  {r['episodes']:>8d}  {r['success_rate']:>7.1%}  {ci:>16}  "
                f"{r['mean_steps']:>10.1f}  {r['expert_share']:>12.1%}"
            )
        return "\n".join(lines)

    def headline(self) -> str:
        c, s, t = self.config, self.summary, self.timing
        lo, hi = s["ci95"]
        return (
            f"{c['policy_name']} ({c['mode']}) on {c['suite']} {c['seed_set']}: success {s['success_rate']:.1%} "
            f"[{lo:.1%}, {hi:.1%}] over {s['episodes']} episodes ({s['tasks']} tasks; mean over tasks "
            f"{s['mean_task_success']:.1%}), expert share {s['expert_share']:.1%}; "
            f"{t['wall_time_s']:.1f} s, {t['steps_per_s']:.0f} steps/s"
        )

    def write(self, out: str | Path, *, chart: bool = True) -> tuple[Path, Path | None]:
        """Writes the JSON to ``out`` and the chart next to it (``out`` with ``.png``); the
        chart is skipped, with a warning, where matplotlib is not installed."""
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(self.to_json() + "\n")
        tmp.replace(out)
        if not chart:
            return out, None
        try:
            import matplotlib  # noqa: F401
        except ModuleNotFoundError:
            warnings.warn("no chart: matplotlib is not installed (pip install matplotlib)", stacklevel=2)
            return out, None
        return out, self.chart(chart_path(out))

    def chart(self, path: str | Path) -> Path:
        """A bar chart of per-task success with its Wilson interval as error bars, the pooled
        mean as a line over its interval's band."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.figure import Figure

        tasks = list(self.per_task)
        rates = [self.per_task[t]["success_rate"] for t in tasks]
        lo = [r - self.per_task[t]["ci95"][0] for t, r in zip(tasks, rates, strict=True)]
        hi = [self.per_task[t]["ci95"][1] - r for t, r in zip(tasks, rates, strict=True)]
        fig = Figure(figsize=(max(6.0, 0.45 * len(tasks) + 2.0), 4.5), dpi=100, layout="constrained")
        ax = fig.subplots()
        x = list(range(len(tasks)))
        ax.bar(x, rates, color="#4C72B0", width=0.7, label="success")
        ax.errorbar(x, rates, yerr=[lo, hi], fmt="none", ecolor="black", capsize=3, lw=1, label="95% Wilson CI")
        s = self.summary
        ax.axhspan(s["ci95"][0], s["ci95"][1], color="#DD8452", alpha=0.15, lw=0)
        ax.axhline(s["success_rate"], color="#DD8452", ls="--", lw=1.2, label=f"all: {s['success_rate']:.0%}")
        ax.set_xticks(x, [t.removesuffix("-v3") for t in tasks], rotation=45, ha="right", fontsize=8)
        ax.set_ylim(0, 1.2)  # room for the legend above the bars
        ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
        ax.set_ylabel("success rate")
        c = self.config
        share = f", expert share {s['expert_share']:.0%}" if s["expert_steps"] else ""
        ax.set_title(
            f"{c['policy_name']} · {c['mode']} · {c['suite']} {c['seed_set']} · "
            f"{c['episodes_per_task']} ep/task{share}",
            fontsize=9,
        )
        ax.legend(fontsize=8, loc="upper center", ncol=3, frameon=False)
        ax.grid(axis="y", alpha=0.3)
        path = Path(path)
        fig.savefig(path, format="png")
        return path


def chart_path(out: str | Path) -> Path:
    """The chart written next to the results JSON: ``results.json`` -> ``results.png``."""
    return Path(out).with_suffix(".png")


def pair_episodes(a: EvalReport, b: EvalReport) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """The episodes two evaluations share, paired by ``(task, variant, seed)`` (for a gate's
    paired comparison); an error when they were run on different suites or seed sets."""
    for k in ("suite", "seed_set"):
        if a.config[k] != b.config[k]:
            raise ValueError(f"evaluations differ in {k}: {a.config[k]!r} vs {b.config[k]!r}")
    other = {episode_key(e): e for e in b.episodes}
    return [(e, other[episode_key(e)]) for e in a.episodes if episode_key(e) in other]


def episode_key(e: Mapping[str, Any]) -> tuple:
    """What pairs an episode across evaluations of one seed set: ``(task, variant, seed)``."""
    return (e["task"], e["variant"], e["seed"])


#: Kept only where set: an adaptive schedule's mean policy uncertainty at the expert's and the
#: policy's steps (what shows whether the hand-offs went where the policy was unsure).
OPTIONAL_EPISODE_KEYS = ("uncertainty_expert_mean", "uncertainty_policy_mean")


def episode_record(result: Any, keys: Iterable[str] = EPISODE_KEYS) -> dict[str, Any]:
    """The deterministic part of a runner `EpisodeResult`."""
    d = result.to_dict() if hasattr(result, "to_dict") else dict(result)
    out = {k: d[k] for k in keys}
    out.update({k: d[k] for k in OPTIONAL_EPISODE_KEYS if d.get(k) is not None})
    return out


__all__ = ["SCHEMA", "EvalReport", "chart_path", "episode_key", "episode_record", "pair_episodes", "summarize_episodes"]
