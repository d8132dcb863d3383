"""The VLA checkpoint: one folder, written whole or not at all.

    DIR/
      model.safetensors    the weights (float32; the training tasks' frozen instruction
                           embeddings included as ``task_embeddings``)
      config.json          `VLAConfig.to_dict()` (``format``: collab.vla.v1, ``policy``: the name)
      normalization.json   {"mode": "minmax" | "zscore", "stats": {"action": {mean, std, min,
                           max}, "observation.state": {...}}} (lists; meta/stats.json's format)
      lineage.json         free-form, from the trainer (dataset, version, parent, steps, seed, ...)
      model.sha256         sha256 of model.safetensors, as ``sha256sum`` prints it

`save_checkpoint` writes a sibling temporary folder and renames it into place;
`load_checkpoint` / `load_policy` check that every file is there, the weights' sha256, and
(when given) the state/action sizes the caller expects, each with an error naming it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .config import VLAConfig

MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
NORMALIZATION_FILE = "normalization.json"
LINEAGE_FILE = "lineage.json"
SHA_FILE = "model.sha256"
#: Every file a checkpoint holds.
FILES = (MODEL_FILE, CONFIG_FILE, NORMALIZATION_FILE, LINEAGE_FILE, SHA_FILE)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; ``path`` is the folder, ``file`` the file at fault
    (``None`` for a size mismatch)."""

    def __init__(self, message: str, *, path: str | os.PathLike, file: str | None = None) -> None:
        super().__init__(message)
        self.path = str(path)
        self.file = file


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_json(path: Path, obj: Any) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())


def save_checkpoint(
    directory: str | os.PathLike,
    model,
    config: VLAConfig | None = None,
    stats: Mapping[str, Any] | None = None,
    lineage: Mapping[str, Any] | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Writes ``model`` (a `VLAModel`) as a checkpoint folder ``directory`` and returns its
    path. ``config`` / ``stats`` default to the model's own (they must be the ones it was
    built with); ``lineage`` is stored as given (JSON-serialisable). An existing non-empty
    ``directory`` is replaced only with ``overwrite=True``."""
    from safetensors.torch import save_file

    from .model import stats_subset

    out = Path(directory)
    config = config if config is not None else model.config
    if config.to_dict() != model.config.to_dict():
        raise ValueError("save_checkpoint: config differs from the model's own config")
    norm = {"mode": config.normalization, "stats": stats_subset(stats if stats is not None else model.stats, config)}
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"checkpoint folder {out} exists and is not empty (overwrite=True replaces it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(tensors, str(tmp / MODEL_FILE), metadata={"format": config.to_dict()["format"]})
        with open(tmp / MODEL_FILE, "rb+") as f:
            os.fsync(f.fileno())
        _write_json(tmp / CONFIG_FILE, config.to_dict())
        _write_json(tmp / NORMALIZATION_FILE, norm)
        _write_json(tmp / LINEAGE_FILE, dict(lineage or {}))
        with open(tmp / SHA_FILE, "w") as f:
            f.write(f"{sha256_file(tmp / MODEL_FILE)}  {MODEL_FILE}\n")
            f.flush()
            os.fsync(f.fileno())
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            out.rename(old)
        tmp.rename(out)
        fd = os.open(out.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _read_json(path: Path, name: str) -> Any:
    try:
        return json.loads((path / name).read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {path}: {name} is not valid JSON ({e})", path=path, file=name) from None


def verify_checkpoint(directory: str | os.PathLike) -> str:
    """Checks that every file is present and that model.safetensors matches model.sha256;
    returns the sha256. Raises `CheckpointError` naming the missing file(s) or the hash."""
    path = Path(directory)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {path}: no such folder", path=path)
    missing = [f for f in FILES if not (path / f).is_file()]
    if missing:
        raise CheckpointError(
            f"checkpoint {path}: missing {', '.join(missing)} (a checkpoint holds {', '.join(FILES)})",
            path=path,
            file=missing[0],
        )
    text = (path / SHA_FILE).read_text().split()
    expected = text[0].lower() if text else ""
    if len(expected) != 64 or any(ch not in "0123456789abcdef" for ch in expected):
        raise CheckpointError(f"checkpoint {path}: {SHA_FILE} holds no sha256 ({text[:1]})", path=path, file=SHA_FILE)
    actual = sha256_file(path / MODEL_FILE)
    if actual != expected:
        raise CheckpointError(
            f"checkpoint {path}: {MODEL_FILE} has sha256 {actual}, {SHA_FILE} says {expected} "
            "(corrupt or altered weights)",
            path=path,
            file=MODEL_FILE,
        )
    return actual


def check_sizes(config: VLAConfig, path, *, state_dim: int | None, action_dim: int | None) -> None:
    """Raises `CheckpointError` if the checkpoint's state/action sizes differ from the
    caller's (the dataset's or the environment's)."""
    problems = []
    if state_dim is not None and state_dim != config.state_dim:
        problems.append(f"state size {config.state_dim}, expected {state_dim}")
    if action_dim is not None and action_dim != config.action_dim:
        problems.append(f"action size {config.action_dim}, expected {action_dim}")
    if problems:
        raise CheckpointError(f"checkpoint {path}: {'; '.join(problems)}", path=path)


def load_checkpoint(directory: str | os.PathLike, *, state_dim: int | None = None, action_dim: int | None = None):
    """``(model, config, stats, lineage, sha256)`` of a verified checkpoint (model in eval mode)."""
    from safetensors.torch import load_file

    from .model import VLAModel

    path = Path(directory)
    sha = verify_checkpoint(path)
    try:
        config = VLAConfig.from_dict(_read_json(path, CONFIG_FILE))
    except (TypeError, ValueError) as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f"checkpoint {path}: {CONFIG_FILE}: {e}", path=path, file=CONFIG_FILE) from None
    check_sizes(config, path, state_dim=state_dim, action_dim=action_dim)
    norm = _read_json(path, NORMALIZATION_FILE)
    if not isinstance(norm, dict) or norm.get("mode") != config.normalization or "stats" not in norm:
        raise CheckpointError(
            f"checkpoint {path}: {NORMALIZATION_FILE} must hold mode {config.normalization!r} and stats",
            path=path,
            file=NORMALIZATION_FILE,
        )
    lineage = _read_json(path, LINEAGE_FILE)
    try:
        model = VLAModel(config, norm["stats"], embed_tasks=False)
    except ValueError as e:
        raise CheckpointError(
            f"checkpoint {path}: {NORMALIZATION_FILE}: {e}", path=path, file=NORMALIZATION_FILE
        ) from None
    try:
        model.load_state_dict(load_file(str(path / MODEL_FILE)), strict=True)
    except (RuntimeError, OSError) as e:
        raise CheckpointError(
            f"checkpoint {path}: {MODEL_FILE} does not fit config.json: {e}", path=path, file=MODEL_FILE
        ) from None
    model.eval()
    return model, config, norm["stats"], lineage, sha


def load_policy(
    path: str | os.PathLike,
    *,
    state_dim: int | None = None,
    action_dim: int | None = None,
    action_steps: int | None = None,
    temporal_ensemble: float | None = None,
    flow_steps: int | None = None,
    threads: int | None = None,
    uncertainty_samples: int = 8,
):
    """The checkpoint at ``path`` as a `VLAPolicy` (registered as the ``ckpt`` policy).

    ``state_dim`` / ``action_dim``: the sizes the caller will feed (the environment's);
    a mismatch raises `CheckpointError`. ``action_steps``, ``temporal_ensemble`` and
    ``flow_steps`` override how the policy executes (they do not change the weights);
    ``uncertainty_samples`` is the K of `VLAPolicy.uncertainty` (samples / views). The
    policy's ``name`` is ``vla-<head>@<first 12 hex of the weights' sha256>``."""
    from dataclasses import replace

    from .policy import VLAPolicy

    model, config, _, _, sha = load_checkpoint(path, state_dim=state_dim, action_dim=action_dim)
    changes: dict[str, Any] = {}
    if action_steps is not None:
        changes["action_steps"] = action_steps
    if temporal_ensemble is not None:
        changes["temporal_ensemble"] = temporal_ensemble
    if flow_steps is not None:
        changes["head"] = replace(config.head, flow_steps=flow_steps)
    if changes:
        model.config = replace(config, **changes)
    return VLAPolicy(
        model, name=f"{config.policy_name}@{sha[:12]}", threads=threads, uncertainty_samples=uncertainty_samples
    )


__all__ = [
    "FILES",
    "CheckpointError",
    "check_sizes",
    "load_checkpoint",
    "load_policy",
    "save_checkpoint",
    "sha256_file",
    "verify_checkpoint",
]
