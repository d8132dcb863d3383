"""The body of ``collab evaluate`` (`collab.cli` parses the flags into an `EvalConfig`)."""

from __future__ import annotations

import json
import sys

from .config import EvalConfig, EvaluationError


def run_command(config: EvalConfig, *, as_json: bool = False, progress: bool = True) -> int:
    """Runs the evaluation, prints the table (or the JSON), writes ``--out`` and its chart;
    with ``--register NAME@VERSION`` records the results in the model registry. Exit status
    0, or 2 with ``collab evaluate: error: ...`` on bad input or results the registry
    refuses (results of other weights than the version's; ``--out`` is written anyway)."""
    from .core import evaluate

    reg = None
    if config.register is not None:  # an unknown model or version fails before the run
        reg = _registry(config)
        if reg is None:
            return 2
    try:
        report = evaluate(config, progress=progress)
    except EvaluationError as e:
        print(f"collab evaluate: error: {e}", file=sys.stderr)
        return 2
    written = report.write(config.out) if config.out else None
    if as_json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report.table())
        print()
        print(report.headline())
        if written:
            print(f"wrote {written[0]}" + (f" and {written[1]}" if written[1] else ""))
        for p in report.timing["recordings"]:
            print(f"recorded: {p}")
    if reg is not None and written is not None:
        return _record(reg, config, written[0])
    return 0


def _registry(config: EvalConfig):
    """The registry of ``--register``, after checking it has the version (None after
    printing the error)."""
    from .. import registry
    from .._core import RegistryError

    where = config.registry if config.registry is not None else registry.default_dir()
    try:
        reg = registry.open(where)
        reg.version(str(config.register))
    except RegistryError as e:
        print(f"collab evaluate: error: --register {config.register} (registry {where}): {e}", file=sys.stderr)
        return None
    return reg


def _record(reg, config: EvalConfig, results) -> int:
    from .._core import RegistryError

    try:
        ev = reg.add_evaluation(str(config.register), results)
    except RegistryError as e:
        print(f"collab evaluate: error: --register {config.register}: the registry refused {results}: {e}",
              file=sys.stderr)
        return 2
    print(f"recorded evaluation {ev['id']} of {ev['model']}@{ev['version']} ({ev['status']})", file=sys.stderr)
    return 0


__all__ = ["run_command"]
