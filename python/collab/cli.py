"""The ``collab`` command line (console script ``collab = collab.cli:main``).

    collab collect --suite MT10 --episodes-per-task 50 --out recordings/
    collab run --suite MT10 --policy noisy-scripted --expert scripted --n 4 \\
               --seed-set eval-v1 --out recordings/ [--workers 2] [--image-size 64] [--episodes-per-task K]
    collab run --policy ckpt:DIR|scripted|noisy-scripted ...  # a checkpoint brings its camera and state
    collab seeds [--suite MT10] [--seed-set eval-v1]       # list a seed set's episodes
    collab inspect recordings/x.mcap                       # validate and summarize recordings
    collab evaluate --policy noisy-scripted --suite MT10 --seed-set eval-v1 --episodes-per-task 10 \\
                    --mode policy|collab:N [--expert scripted] [--workers 2] [--out results.json]
    collab flywheel [--dir flywheel-run] [--quick]           # collabd + demonstrations + v1 + collaboration + v2
    collab train --dataset DIR@VERSION --model vla-discrete|vla-continuous|vla-flow [--init CKPT] \\
                 --steps S --batch B [--select actor=expert ...] --out DIR [--progress-json]
    collab bci evaluate --targets 8 --window 2.0 --snr-db -10 --trials 160 [--fs 128] [--channels 8] \\
                        [--harmonics 3] [--seed 0] [--json]  # CCA and FBCCA on simulated SSVEP EEG
    collab run --expert bci-sim --bci-window 2.0 [--bci-snr-db -10] [--bci-decoder fbcca] --n 16 ...
    collab bci compare --tasks reach-v3 --episodes 2 --n 16 [--bci-window 2.0] [--control-hz 10] [--json]
    collab bci stimulus [--targets 8] [--port 0]
                        # pure BCI control vs BCI + policy: success, steps, wall time
    collab reproduce table2 --suite MT10 --models ckpt:DIR,...|noisy-scripted --n 32,16,8,4,2,1 \\
                            [--episodes-per-task K] --out DIR    # Table II + success vs N (docs/results.md)
    collab reproduce learning|adaptive|results ...           # re-tuning via collabd; adaptive hand-off; the page
    collab teleop --suite MT10 [--tasks ...] --policy ckpt:DIR|noisy-scripted --n 4 --operator NAME [--round R] \\
                  [--episodes K] [--port P] [--out DIR] [--upload URL --token T --dataset NAME]
                        # a person plays the expert in the browser (docs/teleop.md)

The flags of ``collect`` and ``run`` are generated from `collab.runner.RunConfig` (and its
`EnvConfig` / `RecordConfig`) by `collab.dataclass_cli`: every config field is a flag
(``episodes_per_task`` -> ``--episodes-per-task``) with the field's type, default and help.
The few flags below that are not config fields (``--n``, ``--noise-std``, ``--json``, ...)
are dataclasses too. Importing this module imports neither MuJoCo nor metaworld.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .dataclass_cli import add_dataclass_arguments, build, given, option
from .evaluate.config import EvalConfig
from .experts.bci.config import BCICompareConfig, BCIEvaluateConfig
from .experts.bci.stimulus import StimulusConfig
from .experts.web.config import TeleopConfig
from .runner.config import RunConfig, SuiteName
from .train.config import TrainConfig


@dataclass
class OutputOptions:
    json: bool = option(False, "print the result as JSON (instead of the table)")
    progress: bool = option(True, "show a progress bar")


@dataclass
class RunOptions:
    """``collab run`` shorthands for the schedule and the built-in agents' arguments."""

    n: int = option(4, "FixedInterval(N): N policy steps, then 1 expert step (--schedule overrides it)")
    noise_std: float | None = option(None, "noisy-scripted: Gaussian action noise std")
    dropout: float | None = option(None, "noisy-scripted: probability of a zero action")
    expert_latency: float | None = option(None, "scripted expert: reported latency (s)")
    bci_window: float = option(
        2.0, "bci-sim: EEG window per decision (s); a decision arrives that late", metavar="SECONDS"
    )
    bci_snr_db: float | None = option(None, "bci-sim: simulated per-channel SNR in dB (default -10)")
    bci_decoder: str = option("fbcca", "bci-sim, bci-lsl: the SSVEP decoder", choices=("fbcca", "cca"))
    bci_stream: str | None = option(
        None, "bci-lsl: the LSL stream's name (default: the first stream of type EEG)", metavar="NAME"
    )

    def expert_kwargs(self, expert: Any, given: Sequence[str]) -> dict[str, Any]:
        """The ``expert_kwargs`` of ``RunConfig``: the flags of the expert chosen; a flag of
        another expert is a `ValueError` (it would be ignored silently)."""
        bci = sorted(f"--{k.replace('_', '-')}" for k in given if k.startswith("bci_"))
        if expert in ("bci-sim", "bci-lsl") and self.expert_latency is not None:
            raise ValueError(f"--expert-latency is the scripted expert's; {expert} measures its latency")
        if expert == "bci-lsl":
            sim_only = [f for f in bci if f == "--bci-snr-db"]
            if sim_only:
                raise ValueError(f"{sim_only[0]} is bci-sim's (a headset's SNR is what it is)")
            return {"window_s": self.bci_window, "method": self.bci_decoder, "stream": self.bci_stream}
        if expert == "bci-sim":
            if self.bci_stream is not None:
                raise ValueError("--bci-stream is bci-lsl's (bci-sim simulates its EEG)")
            kw: dict[str, Any] = {"window_s": self.bci_window, "method": self.bci_decoder}
            if self.bci_snr_db is not None:
                kw["snr_db"] = self.bci_snr_db
            return kw
        if bci:
            verb = "needs" if len(bci) == 1 else "need"
            raise ValueError(f"{', '.join(bci)} {verb} --expert bci-sim or bci-lsl (the expert is {expert!r})")
        return {} if self.expert_latency is None else {"latency_s": self.expert_latency}


@dataclass
class SeedsOptions:
    suite: SuiteName = option("MT10", "MetaWorld benchmark")
    seed_set: str = option("eval-v1", "named seed set")
    episodes_per_task: int | None = option(None, "first K variants per task (default: all 50)", metavar="K")
    fingerprint: bool = option(False, "also build the suite and print its fingerprint (needs collab[sim])")


@dataclass
class JsonOption:
    json: bool = option(False, "print the result as JSON (instead of the table)")


@dataclass
class InspectOptions:
    paths: list[str] = option(help="collab.v1 recordings (.mcap)")
    json: bool = option(False, "print the summaries as JSON")


#: ``collect``: expert demonstrations; the schedule and the policy are fixed.
COLLECT_FIXED: dict[str, Any] = {"schedule": "expert-only", "policy": None}
COLLECT_DEFAULTS: dict[str, Any] = {"seed_set": "train-v1"}


@dataclass
class _Command:
    parser: argparse.ArgumentParser
    groups: dict[str, list]  # name -> the generated args of one dataclass


def _parser() -> tuple[argparse.ArgumentParser, dict[str, _Command]]:
    ap = argparse.ArgumentParser(prog="collab", description="VLA-expert collaboration: collect, run, inspect.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    cmds: dict[str, _Command] = {}

    def command(name: str, help_: str) -> _Command:
        p = sub.add_parser(name, help=help_, description=help_)
        cmds[name] = _Command(p, {})
        return cmds[name]

    c = command("collect", "scripted expert demonstrations (expert only, N=0)")
    c.groups["config"] = add_dataclass_arguments(
        c.parser, RunConfig, exclude=[*COLLECT_FIXED, "policy_kwargs", "expert_kwargs"], defaults=COLLECT_DEFAULTS
    )
    c.groups["output"] = add_dataclass_arguments(c.parser, OutputOptions)

    r = command("run", "policy + expert collaboration on a fixed schedule")
    r.groups["config"] = add_dataclass_arguments(r.parser, RunConfig)
    r.groups["run"] = add_dataclass_arguments(r.parser, RunOptions)
    r.groups["output"] = add_dataclass_arguments(r.parser, OutputOptions)

    s = command("seeds", "list the episodes of a seed set")
    s.groups["seeds"] = add_dataclass_arguments(s.parser, SeedsOptions)

    i = command("inspect", "validate collab.v1 recordings (the Rust reader) and summarize them")
    i.groups["inspect"] = add_dataclass_arguments(i.parser, InspectOptions)

    e = command("evaluate", "a policy's success per task (Wilson 95% intervals), alone or with the expert")
    e.groups["evaluate"] = add_dataclass_arguments(e.parser, EvalConfig)
    e.groups["output"] = add_dataclass_arguments(e.parser, OutputOptions)

    f = command("flywheel", "the whole loop on the embedded default: collabd, demonstrations, v1, collaboration, v2")
    from .service.flywheel import FlywheelConfig

    f.groups["flywheel"] = add_dataclass_arguments(f.parser, FlywheelConfig)

    t = command("train", "train a VLA policy on a dataset version (resumable: rerun the same command)")
    t.groups["train"] = add_dataclass_arguments(t.parser, TrainConfig, exclude=["select"])
    # --select repeats (each KEY=VALUE adds to the selection), which the generated flags do not do.
    sel = next(f for f in dataclasses.fields(TrainConfig) if f.name == "select")
    t.parser.add_argument("--select", action="extend", nargs="+", default=argparse.SUPPRESS, dest="select",
                          metavar="KEY=VALUE", help=sel.metadata["help"])

    p = command("teleop", "web teleoperation: a person plays the expert in the browser against the policy")
    p.groups["teleop"] = add_dataclass_arguments(p.parser, TeleopConfig)
    p.groups["output"] = add_dataclass_arguments(p.parser, JsonOption)

    # `collab bci evaluate`: a command group with its own subcommands.
    help_ = "the SSVEP brain-computer-interface expert (docs/bci.md)"
    b = sub.add_parser("bci", help=help_, description=help_)
    bsub = b.add_subparsers(dest="bci_cmd", required=True, metavar="{evaluate,compare,stimulus}")
    help_ = "CCA and FBCCA accuracy and ITR on simulated SSVEP EEG (the same trials for both)"
    be = bsub.add_parser("evaluate", help=help_, description=help_)
    cmds["bci evaluate"] = _Command(be, {})
    cmds["bci evaluate"].groups["bci"] = add_dataclass_arguments(be, BCIEvaluateConfig)
    cmds["bci evaluate"].groups["output"] = add_dataclass_arguments(be, JsonOption)
    help_ = "pure BCI control vs BCI + policy (fixed-interval:N) on the same episodes: success, steps, wall time"
    bc = bsub.add_parser("compare", help=help_, description=help_)
    cmds["bci compare"] = _Command(bc, {})
    cmds["bci compare"].groups["bci"] = add_dataclass_arguments(bc, BCICompareConfig)
    cmds["bci compare"].groups["output"] = add_dataclass_arguments(bc, OutputOptions)
    help_ = "serve the SSVEP flicker page (one box per target, at the display's refresh rate)"
    bs = bsub.add_parser("stimulus", help=help_, description=help_)
    cmds["bci stimulus"] = _Command(bs, {})
    cmds["bci stimulus"].groups["bci"] = add_dataclass_arguments(bs, StimulusConfig)
    # `collab reproduce table2|learning|adaptive|results`: the paper's experiments.
    from .reproduce.config import AdaptiveConfig, LearningConfig, ResultsConfig, Table2Config

    help_ = "reproduce the paper's experiments on this stack (docs/results.md)"
    rp = sub.add_parser("reproduce", help=help_, description=help_)
    rsub = rp.add_subparsers(dest="reproduce_cmd", required=True, metavar="{table2,learning,adaptive,results}")
    for name, cls, help_ in (
        ("table2", Table2Config, "each model alone and with the expert every N steps: Table II and success vs N"),
        ("learning", LearningConfig, "re-tune each model on its own collaboration data through collabd's scheduler"),
        ("adaptive", AdaptiveConfig, "the fixed schedule against the adaptive hand-off at the same expert share"),
        ("results", ResultsConfig, "write docs/results.md from the experiments' and bench/run's outputs"),
    ):
        p_ = rsub.add_parser(name, help=help_, description=help_)
        cmds[f"reproduce {name}"] = _Command(p_, {"reproduce": add_dataclass_arguments(p_, cls)})
    return ap, cmds


#: ``collab reproduce NAME`` -> (config class path, module of its ``run_command``).
REPRODUCE = {
    "table2": ("Table2Config", "table2"),
    "learning": ("LearningConfig", "learning"),
    "adaptive": ("AdaptiveConfig", "adaptive"),
    "results": ("ResultsConfig", "results_doc"),
}


def _command_name(ns: argparse.Namespace) -> str:
    """The command's key in `_parser`'s table: ``"run"``, or ``"bci evaluate"`` for a group."""
    if ns.cmd in ("bci", "reproduce"):
        return f"{ns.cmd} {getattr(ns, ns.cmd + '_cmd')}"
    return ns.cmd


def parse(argv: Sequence[str] | None = None) -> tuple[str, dict[str, Any]]:
    """``(command, {group: dataclass instance})``; for ``collect`` / ``run`` the ``config``
    group is the `RunConfig` the command runs."""
    ap, cmds = _parser()
    ns = ap.parse_args(argv)
    cmd_name = _command_name(ns)
    cmd = cmds[cmd_name]
    given_ = {name: given(ns, args) for name, args in cmd.groups.items()}
    out: dict[str, Any] = {}

    def checked(cls, values):
        """The dataclass, or a usage error naming what its validation refused (exit 2)."""
        try:
            return build(cls, values)
        except ValueError as e:
            cmd.parser.error(str(e))
    if ns.cmd in ("collect", "run"):
        out["output"] = build(OutputOptions, given_["output"])
    if ns.cmd == "collect":
        out["config"] = build(RunConfig, given_["config"], defaults=COLLECT_DEFAULTS, **COLLECT_FIXED)
    elif ns.cmd == "run":
        opts = out["run"] = build(RunOptions, given_["run"])
        cfg = dict(given_["config"])
        cfg.setdefault("schedule", f"fixed-interval:{opts.n}")
        pkw = {k: v for k, v in (("noise_std", opts.noise_std), ("dropout", opts.dropout)) if v is not None}
        try:
            ekw = opts.expert_kwargs(cfg.get("expert", RunConfig.expert), given_["run"])
        except ValueError as e:
            cmd.parser.error(str(e))
        out["config"] = build(RunConfig, cfg, policy_kwargs=pkw, expert_kwargs=ekw)
        out["given"] = sorted(given_["config"])  # the env fields a checkpoint may not override
    elif ns.cmd == "seeds":
        out["seeds"] = build(SeedsOptions, given_["seeds"])
    elif ns.cmd == "inspect":
        out["inspect"] = build(InspectOptions, given_["inspect"])
    elif ns.cmd == "evaluate":
        out["output"] = build(OutputOptions, given_["output"])
        out["evaluate"] = checked(EvalConfig, given_["evaluate"])
    elif ns.cmd == "flywheel":
        from .service.flywheel import FlywheelConfig

        out["flywheel"] = checked(FlywheelConfig, given_["flywheel"])
    elif ns.cmd == "train":
        values = dict(given_["train"])
        if "select" in vars(ns):
            values["select"] = ns.select
        out["train"] = checked(TrainConfig, values)
    elif ns.cmd == "teleop":
        out["output"] = build(JsonOption, given_["output"])
        out["teleop"] = checked(TeleopConfig, given_["teleop"])
    elif cmd_name == "bci evaluate":
        out["output"] = build(JsonOption, given_["output"])
        out["bci"] = checked(BCIEvaluateConfig, given_["bci"])
    elif cmd_name == "bci stimulus":
        out["bci"] = checked(StimulusConfig, given_["bci"])
    elif cmd_name == "bci compare":
        out["output"] = build(OutputOptions, given_["output"])
        out["bci"] = checked(BCICompareConfig, given_["bci"])
    elif ns.cmd == "reproduce":
        from . import reproduce

        out["reproduce"] = checked(getattr(reproduce, REPRODUCE[ns.reproduce_cmd][0]), given_["reproduce"])
    return cmd_name, out


def _cmd_run(cfg: RunConfig, output: OutputOptions, given: Sequence[str] = (), cmd: str = "run") -> int:
    """``collab run`` / ``collect``. ``--policy`` is a registered name or ``ckpt:DIR``; a
    checkpoint sets the camera and state it was trained on unless those flags are given
    (`collab.runner.apply_policy_env`). Exit 2 with ``collab run: error: ...`` when the
    policy names nothing that can be built."""
    from .policies import PolicySpecError
    from .runner import Runner, apply_policy_env

    try:
        cfg = apply_policy_env(cfg, given)
        runner = Runner(cfg)
    except PolicySpecError as e:
        print(f"collab {cmd}: error: {e}", file=sys.stderr)
        return 2
    report = runner.run(progress=output.progress)
    if output.json:
        print(json.dumps(report.to_dict(), indent=2, default=str))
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


def _cmd_seeds(a: SeedsOptions) -> int:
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


def inspect_recording(path: str) -> dict[str, Any]:
    """One recording through the validating Rust reader (`collab._core.read_recording`):
    its summary, or ``{"path", "error": {kind, message, file, channel, episode, step}}``
    when the reader rejects it."""
    from . import _core

    try:
        summary = _core.read_recording(path)
    except _core.IngestError as e:
        loc = {k: getattr(e, k) for k in ("kind", "file", "channel", "episode", "step")}
        return {"path": str(path), "valid": False, "error": {"message": str(e), **loc}, "episodes": []}
    return {"valid": True, "error": None, **summary, "path": str(path)}


def _cmd_inspect(a: InspectOptions) -> int:
    out = [inspect_recording(p) for p in a.paths]
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for f in out:
            if not f["valid"]:
                print(f"{f['path']}: REJECTED ({f['error']['kind']}): {f['error']['message']}")
                continue
            print(
                f"{f['path']}: collab.v1, uid {f['recording_uid']}, {len(f['episodes'])} complete episodes"
                + (f", TRUNCATED ({f['truncated']})" if f["truncated"] else "")
            )
            for e in f["episodes"]:
                state = "success" if e["success"] else e.get("end_reason", "failure")
                print(
                    f"  {e['uid'][:8]}  {e['task']:<28} {e['steps']:>4} steps  {e['expert_steps']:>4} expert  {state}"
                )
    return 0 if all(f["valid"] for f in out) else 1


def main(argv: Sequence[str] | None = None) -> int:
    cmd, a = parse(argv)
    if cmd in ("collect", "run"):
        return _cmd_run(a["config"], a["output"], a.get("given", ()), cmd)
    if cmd == "seeds":
        return _cmd_seeds(a["seeds"])
    if cmd == "inspect":
        return _cmd_inspect(a["inspect"])
    if cmd == "evaluate":
        from .evaluate.command import run_command

        return run_command(a["evaluate"], as_json=a["output"].json, progress=a["output"].progress)
    if cmd == "flywheel":
        from .service.flywheel import run as run_flywheel

        run_flywheel(a["flywheel"])
        return 0
    if cmd == "train":
        from .train.command import run_command as train_command

        return train_command(a["train"])
    if cmd == "teleop":
        from .experts.web.command import run_command as teleop

        return teleop(a["teleop"], as_json=a["output"].json)
    if cmd == "bci evaluate":
        from .experts.bci.evaluate import run_command as bci_evaluate

        return bci_evaluate(a["bci"], as_json=a["output"].json)
    if cmd == "bci stimulus":
        from .experts.bci.stimulus import run as bci_stimulus

        return bci_stimulus(a["bci"])
    if cmd == "bci compare":
        from .experts.bci.compare import run_command as bci_compare

        return bci_compare(a["bci"], as_json=a["output"].json, progress=a["output"].progress)
    if cmd.startswith("reproduce "):
        import importlib
        import shlex

        module = importlib.import_module(f".reproduce.{REPRODUCE[cmd.split()[1]][1]}", __package__)
        cfg = a["reproduce"]
        if hasattr(cfg, "command"):  # what results.json and docs/results.md say made it
            cfg.command = shlex.join(["collab", *(sys.argv[1:] if argv is None else argv)])
        return module.run_command(cfg)
    return 2  # pragma: no cover - argparse allows only the commands above


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
