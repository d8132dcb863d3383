"""``collab reproduce learning``: each model re-tuned on its own collaboration data by collabd's
scheduler (the product's loop, not a side script), then evaluated again.

Per model (a trained checkpoint ``ckpt:DIR``):

1. before: ``collab evaluate`` alone and at ``collab:N`` (eval seeds);
2. collaboration: ``collab run --policy ckpt:DIR --n N --seed-set train-v1`` records
   ``--collab-per-task`` episodes per task, failed and successful alike;
3. collabd (one service under ``OUT/svc``, one scheduler model per checkpoint): the checkpoint
   is registered and made ``production`` by hand (forced, audited), its dataset starts with
   ``--demos`` when given (one commit, the data it was trained on), the collaboration
   recordings are uploaded; the buffer fills, the scheduler fine-tunes the holder for
   ``--finetune-steps`` on the dataset's ``--select`` frames (``actor=expert``: the expert's
   state-action pairs, D = D_e-f + D_e-s, plus the demonstrations when given), registers the
   candidate, evaluates candidate and incumbent on the same seeds and gates the promotion;
4. after: the re-tuned candidate (promoted or not) evaluated alone and at ``collab:N`` on the
   same episodes as before.

The result pairs each after with its before (`stats.paired_difference`). Outputs under
``--out``: ``results.json`` (``collab.reproduce.learning.v1``), ``table.md``,
``learning.png``, ``evals/``, ``collab/<model>/`` (the recordings) and ``svc/`` (collabd's
data folder: datasets, registry, jobs and their logs).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..service.flywheel import GATE
from .config import LearningConfig, Model, ReproduceError
from .evals import Evaluations, env_revisions, measured_span, run_as_command, summary_cell, write_outputs
from .stats import paired_difference

PNG = "learning.png"
SCHEMA = "collab.reproduce.learning.v1"


def models_toml(config: LearningConfig, tasks: list[str], present: dict[str, int] | None = None) -> str:
    """One scheduler model per checkpoint: its own dataset, a buffer of its collaboration
    episodes, fine-tuning from the holder, the gate's evaluation on the reproduction's seeds.
    ``present[label]``: episodes the dataset holds already (the demonstrations), which the
    buffer counts too (the holder was trained on another folder), so the round waits for the
    collaboration episodes on top of them."""
    out = []
    for m in config.model_list:
        episodes = len(tasks) * config.collab_per_task + (present or {}).get(m.label, 0)
        out.append(f"""
[[models]]
name = "{m.label}"
dataset = "{m.label}"
rules = "gate.toml"
[models.buffer]
expert_frames = 1
expert_episodes = {episodes}
[models.train]
policy = "vla-discrete"
steps = 1
finetune_steps = {config.finetune_steps}
select = {json.dumps(list(config.select))}
args = {json.dumps(finetune_args(config))}
[models.evaluate]
suite = "{config.suite}"
tasks = {json.dumps(tasks)}
seed_set = "{config.seed_set}"
episodes_per_task = {config.episodes_per_task}
mode = "policy"
workers = {config.workers}
args = ["--max-steps", "{config.max_steps}"]
""")
    return "".join(out)


def finetune_args(config: LearningConfig) -> list[str]:
    """The fine-tuning round's flags: batch, a low peak LR with a cosine decay and a warm-up."""
    warmup = max(1, config.finetune_steps // 10)
    return ["--batch", str(config.batch), "--lr", f"{config.lr:g}", "--lr-schedule", "cosine",
            "--warmup-steps", str(warmup)]


def _collab(args: list[str]) -> str:
    p = subprocess.run([sys.executable, "-m", "collab", *args], stdout=subprocess.PIPE, text=True)
    if p.returncode != 0:
        raise ReproduceError(f"collab {' '.join(args[:1])} failed (exit {p.returncode})")
    return p.stdout


def collect(config: LearningConfig, model: Model, tasks: list[str], folder: Path) -> dict[str, Any]:
    """The model's collaboration episodes (train seeds), recorded once: ``done.json`` marks a
    finished collection, so a rerun reuses it."""
    done = folder / "done.json"
    if done.is_file():
        return json.loads(done.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob("*.mcap"):
        stale.unlink()  # an interrupted collection: start it again
    report = json.loads(
        _collab(
            [
                "run",
                "--suite",
                config.suite,
                "--tasks",
                *tasks,
                "--seed-set",
                "train-v1",
                "--salt",
                "1",
                "--episodes-per-task",
                str(config.collab_per_task),
                "--policy",
                model.spec,
                "--expert",
                config.expert,
                "--n",
                str(config.n),
                "--workers",
                str(config.workers),
                "--max-steps",
                str(config.max_steps),
                "--out",
                str(folder),
                "--json",
                "--no-progress",
            ]
        )
    )
    total = report.get("total") or {}
    summary = {k: total.get(k) for k in ("episodes", "successes", "steps", "expert_steps")}
    done.write_text(json.dumps(summary) + "\n")
    return summary


def _ingest_demos(demos: str, dataset: Path) -> int:
    """The demonstrations as the dataset's first commit (what the checkpoint was trained on);
    returns the episodes the dataset holds before any upload."""
    from ..service.daemon import collabd_binary

    info = dataset / "meta" / "info.json"
    if info.exists():
        return int(json.loads(info.read_text())["total_episodes"])
    paths = sorted(Path(demos).glob("*.mcap")) if Path(demos).is_dir() else [Path(demos)]
    if not paths:
        raise ReproduceError(f"--demos {demos}: no .mcap recordings there")
    binary = collabd_binary().with_name("collab-data")
    dataset.parent.mkdir(parents=True, exist_ok=True)
    p = subprocess.run(
        [str(binary), "ingest", *map(str, paths), "--dataset", str(dataset)], capture_output=True, text=True
    )
    if p.returncode != 0:
        raise ReproduceError(f"--demos {demos}: collab-data ingest failed: {p.stderr.strip()[-400:]}")
    return int(json.loads(info.read_text())["total_episodes"])


def _bootstrap(svc: Path, model: Model) -> None:
    """Registers the checkpoint as version 1 and makes it production (once)."""
    from .. import registry

    reg = registry.open(svc / "registry", create=True)
    if any(v["version"] == 1 for v in _versions(reg, model.label)):
        return
    reg.register(model.label, model.spec[len("ckpt:") :])
    reg.promote(f"{model.label}@1", "production", force=True, reason="reproduce learning: the model under study")


def _versions(reg, name: str) -> list[dict]:
    try:
        return list(reg.versions(name))
    except Exception:  # no such model yet
        return []


def run(config: LearningConfig) -> dict[str, Any]:
    from ..envs.suites import suite_task_names
    from ..service.daemon import Daemon
    from ..service.flywheel import JobProgress

    root = Path(str(config.out))
    tasks = list(config.tasks) if config.tasks else suite_task_names(config.suite)
    evals = Evaluations.under(config)
    n_mode = f"collab:{config.n}"
    times: dict[str, float] = {}
    before: dict[str, dict[str, Any]] = {}
    collected: dict[str, Any] = {}
    for m in config.model_list:
        t0 = time.monotonic()
        print(f"reproduce learning: {m.label}: before (alone, {n_mode})", file=sys.stderr)
        before[m.label] = {"alone": evals.get(m, "policy").to_dict(), "collab": evals.get(m, n_mode).to_dict()}
        print(f"reproduce learning: {m.label}: collaboration data ({config.collab_per_task}/task)", file=sys.stderr)
        collected[m.label] = collect(config, m, tasks, root / "collab" / m.label)
        times[f"{m.label}: before + collaboration"] = time.monotonic() - t0

    svc = root / "svc"
    svc.mkdir(parents=True, exist_ok=True)
    (svc / "gate.toml").write_text(GATE)  # the flywheel demo's: paired, no average loss
    settings = {"collab": [sys.executable, "-m", "collab"], "poll_s": 0.5}
    daemon = Daemon(svc, "", settings)
    present = {}
    for m in config.model_list:
        if config.demos:
            present[m.label] = _ingest_demos(config.demos, svc / "datasets" / m.label)
        _bootstrap(svc, m)
    daemon.replace_models(models_toml(config, tasks, present), settings)
    rounds: dict[str, Any] = {}
    daemon.start()
    try:
        c = daemon.client("admin")
        ingest = daemon.client("ingest")
        for m in config.model_list:
            t0 = time.monotonic()
            state = c.scheduler(m.label)
            if state.get("state", {}).get("rounds", 0) < 1:
                for f in sorted((root / "collab" / m.label).glob("*.mcap")):
                    ingest.upload(m.label, f)
            print(f"reproduce learning: {m.label}: collabd fine-tunes, evaluates and gates", file=sys.stderr)
            prog = JobProgress(c, m.label) if config.progress else None
            final = c.wait_round(m.label, 1, timeout=12 * 3600, on_tick=prog)
            if prog is not None:
                prog.close()
            times[f"{m.label}: collabd round"] = time.monotonic() - t0
            decision = final["state"].get("decision")
            versions = c.model(m.label)["versions"]
            cand = max(v["version"] for v in versions)
            if cand < 2:
                raise ReproduceError(f"{m.label}: the round registered no candidate ({final['state']})")
            ds = c.dataset(m.label)
            rounds[m.label] = {
                "candidate": cand,
                "candidate_path": c.model(f"{m.label}@{cand}")["path"],
                "candidate_sha256": c.model(f"{m.label}@{cand}")["sha256"],
                "production": c.model(f"{m.label}@production")["version"],
                "decision": c.decision(decision) if decision is not None else None,
                "dataset": {
                    "version": ds.get("version"),
                    "episodes": ds.get("total_episodes"),
                    "frames": ds.get("total_frames"),
                },
            }
    finally:
        daemon.stop()

    after: dict[str, dict[str, Any]] = {}
    for m in config.model_list:
        t0 = time.monotonic()
        # named by its weights: another run's re-tuned model keeps its own evaluations
        sha = rounds[m.label]["candidate_sha256"][:8]
        retuned = Model(f"{m.label}-retuned-{sha}", f"ckpt:{rounds[m.label]['candidate_path']}")
        print(f"reproduce learning: {m.label}: after (alone, {n_mode})", file=sys.stderr)
        after[m.label] = {
            "alone": evals.get(retuned, "policy").to_dict(),
            "collab": evals.get(retuned, n_mode).to_dict(),
        }
        times[f"{m.label}: after"] = time.monotonic() - t0
    result = build(result_config(config, tasks), before, after, rounds, collected)
    result["seconds"] = times
    write_outputs(root, result, markdown(result), plot, PNG)
    return result


def result_config(config: LearningConfig, tasks: list[str]) -> dict[str, Any]:
    return config.describe(
        tasks=tasks, n=config.n, collab_per_task=config.collab_per_task, finetune_steps=config.finetune_steps,
        batch=config.batch, lr=config.lr, select=list(config.select), demos=config.demos,
    )


def build(
    config: Mapping[str, Any],
    before: Mapping[str, Mapping[str, Any]],
    after: Mapping[str, Mapping[str, Any]],
    rounds: Mapping[str, Any],
    collected: Mapping[str, Any],
) -> dict[str, Any]:
    """Before and after per model and mode, with the paired change (after - before)."""
    models = {}
    for label in before:
        out: dict[str, Any] = {"round": rounds.get(label), "collaboration": collected.get(label)}
        for arm in ("alone", "collab"):
            b, a = summary_cell(before[label][arm]), summary_cell(after[label][arm])
            out[arm] = {
                "before": b,
                "after": a,
                "change": paired_difference(after[label][arm]["episodes"], before[label][arm]["episodes"]),
            }
        models[label] = out
    every = [r for side in (before, after) for arms in side.values() for r in arms.values()]
    return {
        "schema": SCHEMA,
        "config": dict(config),
        "env_revisions": env_revisions(every),
        "measured": measured_span(every),
        "models": models,
        "paper": {"Octo MT10 alone": (0.692, 0.730), "Octo MT10 with the expert": (0.716, 0.852)},
    }


def _lr(c: Mapping[str, Any]) -> str:
    # results made before --lr existed fine-tuned at `collab train`'s default: 3e-4, constant
    return f"peak lr {c['lr']:g}, cosine" if "lr" in c else "lr 3e-4, constant"


def markdown(result: Mapping[str, Any]) -> str:
    c = result["config"]
    out = [
        f"**Re-tuning on collaboration data** — {c['suite']} ({len(c['tasks'])} tasks), seed set {c['seed_set']}, "
        f"{c['episodes_per_task']} evaluation episodes per task; collaboration data: {c['collab_per_task']} "
        f"episodes per task at N={c['n']} on train-v1 seeds; collabd's scheduler fine-tuned {c['finetune_steps']} "
        f"steps (batch {c['batch']}, {_lr(c)}) on `{' '.join(c['select'])}`"
        + (" of the demonstrations + collaboration data" if c.get("demos") else " of the collaboration data")
        + ". Change: after - before on the same episodes [Newcombe 95%].",
        "",
        "| model | alone before | alone after | change | with expert before | with expert after | change | gate |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def pct(x: Mapping[str, Any]) -> str:
        return f"{x['success']:.1%} [{x['ci95'][0]:.1%}, {x['ci95'][1]:.1%}]"

    def chg(d: Mapping[str, Any]) -> str:
        return f"{d['difference'] * 100:+.1f} [{d['ci95'][0] * 100:+.1f}, {d['ci95'][1] * 100:+.1f}]"

    for label, m in result["models"].items():
        dec = (m.get("round") or {}).get("decision") or {}
        gate = f"{dec.get('outcome', '—')} (v{dec.get('candidate')} vs v{dec.get('incumbent')})" if dec else "—"
        out.append(
            f"| {label} | {pct(m['alone']['before'])} | {pct(m['alone']['after'])} | {chg(m['alone']['change'])} "
            f"| {pct(m['collab']['before'])} | {pct(m['collab']['after'])} | {chg(m['collab']['change'])} | "
            f"{gate} |"
        )
    p = result.get("paper", {})
    if p:
        out += ["", "Paper: " + "; ".join(f"{k} {a:.3f} -> {b:.3f}" for k, (a, b) in p.items()) + "."]
    return "\n".join(out) + "\n"


def plot(result: Mapping[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    models = result["models"]
    fig = Figure(figsize=(4 + 2.5 * len(models), 3.8), dpi=110, layout="constrained")
    axes = fig.subplots(1, len(models), squeeze=False)[0]
    for ax, (label, m) in zip(axes, models.items(), strict=True):
        for arm, col in (("alone", "#4C72B0"), ("collab", "#DD8452")):
            ys = [m[arm]["before"]["success"], m[arm]["after"]["success"]]
            lo = [y - m[arm][w]["ci95"][0] for y, w in zip(ys, ("before", "after"), strict=True)]
            hi = [m[arm][w]["ci95"][1] - y for y, w in zip(ys, ("before", "after"), strict=True)]
            name = "alone" if arm == "alone" else f"with expert (N={result['config']['n']})"
            ax.errorbar([0, 1], ys, yerr=[lo, hi], color=col, marker="o", capsize=3, label=name)
        ax.set_xticks([0, 1], ["before", "re-tuned"])
        ax.set_xlim(-0.4, 1.4)
        ax.set_ylim(0, 1.05)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success (95% Wilson)")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.savefig(path, format="png")
    return path


def run_command(config) -> int:
    return run_as_command("learning", run, markdown, config, PNG)


__all__ = ["SCHEMA", "build", "markdown", "models_toml", "plot", "run", "run_command"]
