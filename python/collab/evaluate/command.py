"""The body of ``collab evaluate`` (`collab.cli` parses the flags into an `EvalConfig`)."""

from __future__ import annotations

import json
import sys

from .config import EvalConfig, EvaluationError


def run_command(config: EvalConfig, *, as_json: bool = False, progress: bool = True) -> int:
    """Runs the evaluation, prints the table (or the JSON), writes ``--out`` and its chart.
    Exit status 0, or 2 with ``collab evaluate: error: ...`` on bad input."""
    from .core import evaluate

    try:
        report = evaluate(config, progress=progress)
    except EvaluationError as e:
        print(f"collab evaluate: error: {e}", file=sys.stderr)
        return 2
    written = report.write(config.out) if config.out else None
    if as_json:
        print(json.dumps(report.to_dict(), indent=2))
        return 0
    print(report.table())
    print()
    print(report.headline())
    if written:
        print(f"wrote {written[0]}" + (f" and {written[1]}" if written[1] else ""))
    for p in report.timing["recordings"]:
        print(f"recorded: {p}")
    return 0


__all__ = ["run_command"]
