"""The body of ``collab train`` (`collab.cli` parses the flags into a `TrainConfig`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from .config import TrainConfig, TrainError


def run_command(config: TrainConfig) -> int:
    """Trains (or resumes); prints where the checkpoint is; with ``--register NAME``
    registers it in the model registry. Exit status 0, or 2 with ``collab train: error: ...``
    on bad input or a failed registration (the checkpoint is kept)."""
    from .loop import train

    if config.register is not None:
        from .. import _core

        try:  # a bad name fails now, not after the run
            _core.check_model_name(config.register)
        except _core.RegistryError as e:
            print(f"collab train: error: --register: {e}", file=sys.stderr)
            return 2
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
    if config.register is not None:
        return _register(config, result.checkpoint)
    return 0


def _register(config: TrainConfig, checkpoint: Path) -> int:
    """Registers ``checkpoint`` as the next version of ``--register NAME``, unless the
    model's newest version already has these weights (rerunning a finished run's command
    registers nothing new). Prints ``registered NAME@N (sha256 ...)`` on stderr and, with
    ``--progress-json``, a ``registered`` event on stdout."""
    from .. import registry
    from .._core import RegistryError, UnknownModelError
    from ..policies.vla.checkpoint import sha256_file

    name = str(config.register)
    where = config.registry if config.registry is not None else registry.default_dir()
    try:
        reg = registry.open(where, create=True)
        sha = sha256_file(checkpoint / "model.safetensors")
        try:
            known = reg.versions(name)
        except UnknownModelError:
            known = []
        same = [v for v in known if v["weights_sha256"] == sha]
        if known and same and same[-1]["version"] == known[-1]["version"]:
            v, again = known[-1], True
        else:
            v, again = reg.register(name, checkpoint), False
    except RegistryError as e:
        print(f"collab train: error: registering {checkpoint} as {name} in {where}: {e}", file=sys.stderr)
        return 2
    key = f"{v['model']}@{v['version']}"
    print(f"{'already registered' if again else 'registered'} {key} (sha256 {v['weights_sha256']}) in {reg.dir}",
          file=sys.stderr)
    if config.progress_json:
        event: dict[str, Any] = {"event": "registered", "model": v["model"], "version": v["version"],
                                 "uri": v["uri"], "sha256": v["weights_sha256"],
                                 "artifact_sha256": v["artifact_sha256"], "registry": reg.dir, "new": not again}
        sys.stdout.write(json.dumps(event) + "\n")
        sys.stdout.flush()
    return 0


__all__ = ["run_command"]
