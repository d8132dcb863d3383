"""The evaluations an experiment is made of, saved one JSON per (model, mode) and reused.

``OUT/evals/<label>/<mode>.json`` is a `collab.evaluation.v1` result (`EvalReport`). A file
is reused only when its config matches what would run now (`fingerprint`: the policy and its
checkpoint's weights, the suite, tasks, seed set, episodes, mode, expert, steps, and the
environment's revision, `collab.envs.spec.ENV_REVISION`); otherwise
the evaluation runs again and replaces it. A file is written whole (temp + rename), so a run
stopped at any moment leaves complete results or none."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import ExperimentConfig, Model


def mode_file(mode: str) -> str:
    """``collab:4`` -> ``collab4``; ``adaptive:0.2`` -> ``adaptive0.2``; ``policy`` -> ``policy``."""
    return mode.replace(":", "")


#: The config keys of an `EvalReport` that fix its outcomes.
FINGERPRINT_KEYS = ("policy", "suite", "tasks", "seed_set", "episodes_per_task", "mode", "expert", "max_steps")


def fingerprint(config: dict[str, Any]) -> dict[str, Any]:
    out = {k: config.get(k) for k in FINGERPRINT_KEYS}
    out["policy_kwargs"] = config.get("policy_kwargs") or {}
    ckpt = config.get("checkpoint") or {}
    out["model_sha256"] = ckpt.get("model_sha256")
    out["env_revision"] = (config.get("env") or {}).get("revision")
    return out


@dataclass
class Evaluations:
    """Runs (or reuses) the evaluations of one experiment."""

    config: ExperimentConfig
    root: Path

    @classmethod
    def under(cls, config: ExperimentConfig) -> Evaluations:
        return cls(config, Path(config.evals) if config.evals else Path(str(config.out)) / "evals")

    def path(self, model: Model, mode: str) -> Path:
        return self.root / model.label / f"{mode_file(mode)}.json"

    def eval_config(self, model: Model, mode: str, **overrides: Any):
        from ..evaluate import EvalConfig

        c = self.config
        kwargs: dict[str, Any] = {
            "policy": model.spec,
            "suite": c.suite,
            "tasks": list(c.tasks) if c.tasks else None,
            "seed_set": c.seed_set,
            "episodes_per_task": c.episodes_per_task,
            "mode": mode,
            "expert": c.expert,
            "workers": c.workers,
            "max_steps": c.max_steps,
        }
        if c.noise_std is not None and model.spec == "noisy-scripted":
            kwargs["noise_std"] = c.noise_std
        kwargs.update(overrides)
        return EvalConfig(**kwargs)

    def get(self, model: Model, mode: str, **overrides: Any):
        """The `EvalReport` of ``model`` in ``mode``: the saved one if it was made with these
        settings, else a new run (saved before it is returned)."""
        from ..evaluate.core import evaluate
        from ..evaluate.policies import resolve_policy
        from ..evaluate.report import EvalReport

        cfg = self.eval_config(model, mode, **overrides)
        path = self.path(model, mode)
        if path.is_file():
            try:
                old = EvalReport.load(path)
            except (ValueError, KeyError, json.JSONDecodeError):
                old = None  # a damaged file: run again
            if old is not None and fingerprint(old.config) == self._expected(cfg, resolve_policy):
                return old
        report = evaluate(cfg, progress=self.config.progress)
        report.write(path, chart=False)
        return report

    def _expected(self, cfg, resolve_policy) -> dict[str, Any]:
        """What a fresh run's fingerprint would be (without running it)."""
        from ..envs.spec import ENV_REVISION
        from ..envs.suites import suite_task_names

        resolved = resolve_policy(cfg.policy, cfg.policy_kwargs())
        tasks = list(cfg.tasks) if cfg.tasks else suite_task_names(cfg.suite)
        return fingerprint(
            {
                "policy": cfg.policy,
                "suite": cfg.suite,
                "tasks": tasks,
                "seed_set": cfg.seed_set,
                "episodes_per_task": cfg.episodes_per_task,
                "mode": cfg.mode,
                "expert": cfg.expert if cfg.schedule.uses_expert else None,
                "max_steps": cfg.max_steps,
                "policy_kwargs": resolved.kwargs,
                "checkpoint": resolved.checkpoint,
                "env": {"revision": ENV_REVISION},
            }
        )


def env_revisions(reports: Iterable[Mapping[str, Any]]) -> list[int]:
    """The environment revisions the evaluations were made with (1: before evaluations
    recorded it)."""
    return sorted({int((r["config"].get("env") or {}).get("revision") or 1) for r in reports})


def measured_span(reports: Iterable[Mapping[str, Any]]) -> list[str]:
    """When the first and the last of the evaluations started (their ``timing.started_at``)."""
    times = sorted(str(r["timing"]["started_at"]) for r in reports if (r.get("timing") or {}).get("started_at"))
    return [times[0], times[-1]] if times else []


def summary_cell(report: Mapping[str, Any]) -> dict[str, Any]:
    """What a results table shows of one evaluation: success as the mean over tasks (the
    paper's average), the pooled Wilson interval, the steps and the expert's share."""
    s = report["summary"]
    return {
        "mode": report["config"]["mode"],
        "success": s["mean_task_success"],
        "pooled_success": s["success_rate"],
        "ci95": list(s["ci95"]),
        "episodes": s["episodes"],
        "successes": s["successes"],
        "steps": s["steps"],
        "expert_steps": s["expert_steps"],
        "expert_share": s["expert_share"],
    }


def machine() -> dict[str, Any]:
    """Where and when a result was made (docs/results.md prints it)."""
    import datetime as dt
    import os
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {
        "written_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
    }


def write_outputs(out: str | Path, result: dict[str, Any], markdown: str, plot, png: str) -> list[Path]:
    """``results.json`` (with `machine`), ``table.md`` and the plot ``png`` under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "results.json", out / "table.md", out / png]
    result.setdefault("machine", machine())
    paths[0].write_text(json.dumps(result, indent=2) + "\n")
    paths[1].write_text(markdown)
    plot(result, paths[2])
    return paths


def run_as_command(name: str, run, markdown, config: ExperimentConfig, png: str) -> int:
    """The body of ``collab reproduce NAME``: run, print the table, say what was written;
    exit 2 with ``collab reproduce NAME: error: ...`` on bad input."""
    import sys

    from ..evaluate.config import EvaluationError
    from .config import ReproduceError

    try:
        result = run(config)
    except (ReproduceError, EvaluationError) as e:
        print(f"collab reproduce {name}: error: {e}", file=sys.stderr)
        return 2
    print(markdown(result))
    out = Path(str(config.out))
    print(f"wrote {out / 'results.json'}, {out / 'table.md'} and {out / png}")
    return 0


__all__ = [
    "FINGERPRINT_KEYS",
    "Evaluations",
    "env_revisions",
    "fingerprint",
    "measured_span",
    "mode_file",
    "run_as_command",
    "summary_cell",
    "write_outputs",
]
