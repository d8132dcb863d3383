"""The body of ``collab train`` (`collab.cli` parses the flags into a `TrainConfig`)."""

from __future__ import annotations

import sys

from .config import TrainConfig, TrainError


def run_command(config: TrainConfig) -> int:
    """Trains (or resumes); prints where the checkpoint is. Exit status 0, or 2 with
    ``collab train: error: ...`` on bad input."""
    from .loop import train

    try:
        result = train(config)
    except TrainError as e:
        print(f"collab train: error: {e}", file=sys.stderr)
        return 2
    lin = result.lineage
    curve = lin["loss_curve"]
    ds = lin["dataset"]
    msg = (
        f"{lin['model']}: {lin['steps']} steps on {ds['dir']}@{ds['version']} ({ds['frames_selected']} frames), "
        f"loss {curve[0]['loss']:.4f} -> {curve[-1]['loss']:.4f}, {lin['wall_time_s']:.1f} s"
        if curve else f"{lin['model']}: {lin['steps']} steps"
    )
    if result.resumed_from is not None:
        msg += f" (resumed at step {result.resumed_from})"
    print(msg, file=sys.stderr if config.progress_json else sys.stdout)
    print(f"checkpoint: {result.checkpoint}", file=sys.stderr if config.progress_json else sys.stdout)
    return 0


__all__ = ["run_command"]
