"""The training state ``train_state.pt``: everything a killed run needs to continue exactly.

Written every ``--checkpoint-every`` steps (and at the last step) to a temporary sibling,
fsynced, then ``os.replace``d over the old one (and the folder fsynced): a kill -9 at any
moment leaves the previous state or the new one, never a torn file. Read back with
``torch.load(weights_only=True)`` (only tensors and plain containers are stored).

Contents (``format`` ``collab.train_state.v1``): ``fingerprint`` (the `TrainConfig` fields
that decide the computation) and ``fingerprint_sha256``; ``step``; ``model`` (state dict,
task embeddings included) and ``optimizer`` (AdamW state dict); ``vla_config``; ``stats``
(the normalisation stats used); ``dataset`` (dir, ref, the resolved version, its commit);
``parent`` (the --init checkpoint); ``rng``: ``torch`` (global CPU generator), ``numpy``
(MT19937 key as a tensor + position), ``python`` (``random.getstate()``), ``generator``
(the run's own generator: augmentations, flow noise); ``sampler`` (``epoch``, ``offset``: the
position in the seeded per-epoch permutations, after the last consumed batch); ``loss_curve``
and the open log interval (``interval``: loss sum, count, first step); ``wall_time_s``
(training time so far) and ``sessions`` (the step each start began at).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import torch

STATE_FILE = "train_state.pt"
STATE_FORMAT = "collab.train_state.v1"


def fingerprint_sha256(fingerprint: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(fingerprint, sort_keys=True, default=str).encode()).hexdigest()


def rng_states(generator: torch.Generator) -> dict[str, Any]:
    kind, key, pos, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": kind, "key": torch.from_numpy(key.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "python": random.getstate(),
        "generator": generator.get_state(),
    }


def restore_rng(states: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(states["torch"])
    n = states["numpy"]
    np.random.set_state((n["kind"], n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    v, internal, gauss = states["python"]
    random.setstate((v, tuple(internal), gauss))
    generator.set_state(states["generator"])


def save_state(out: Path, state: dict[str, Any]) -> Path:
    """Writes ``out/train_state.pt`` atomically (temp file, fsync, os.replace, dir fsync)."""
    out.mkdir(parents=True, exist_ok=True)
    final = out / STATE_FILE
    tmp = out / f".{STATE_FILE}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        with open(tmp, "wb") as f:
            torch.save({"format": STATE_FORMAT, **state}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fd = os.open(out, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return final


def load_state(out: Path) -> dict[str, Any] | None:
    """The state in ``out`` (None when there is none). Raises ValueError for a file that is
    not a training state."""
    path = out / STATE_FILE
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path} is not a readable training state ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise ValueError(f"{path} is not a {STATE_FORMAT} training state")
    return state


def remove_stale_temps(out: Path) -> None:
    """Temporary state files a killed run left behind."""
    for p in out.glob(f".{STATE_FILE}.tmp-*"):
        p.unlink(missing_ok=True)


__all__ = [
    "STATE_FILE",
    "STATE_FORMAT",
    "fingerprint_sha256",
    "load_state",
    "remove_stale_temps",
    "restore_rng",
    "rng_states",
    "save_state",
]
