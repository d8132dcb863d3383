"""Where a run's data came from: the dataset reference, its resolved version and that
version's commit hash. Importing this imports neither torch nor the native core (a packed
commit's bytes are read through it).

The commit hash: a commit (`_collab/log/<version, 20 digits>.json`, docs/dataset-format.md)
carries no hash of itself, and `collab._core` exposes none, so the hash recorded is the
sha256 of that log entry's bytes (immutable once committed: put-if-absent), read from the
store ``DIR.collab/`` (or ``DIR/_collab/log`` for a dataset from before the store layout), or
from the log segment gc packed it into (docs/dataset-format.md, "Log segments").
Its ``txn`` id and timestamp are recorded too.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any

_VERSION = re.compile(r"^(\d+|(head|latest)(~\d+)?)$", re.IGNORECASE)


def split_ref(ref: str) -> tuple[str, str | None]:
    """``"data/mt10@3"`` -> ``("data/mt10", "3")``; ``"data/mt10"`` -> ``("data/mt10", None)``.
    A path containing ``@`` keeps it when what follows its last ``@`` is not a version."""
    head, sep, tail = str(ref).rpartition("@")
    if sep and head and _VERSION.match(tail):
        return head, tail
    return str(ref), None


def log_dir(dataset_dir: str | Path) -> Path | None:
    """The commit log of the dataset at ``dataset_dir`` (the store's), or None."""
    p = Path(dataset_dir)
    for cand in (p.parent / f"{p.name}.collab" / "_collab" / "log", p / "_collab" / "log"):
        if cand.is_dir():
            return cand
    return None


def commit_record(dataset_dir: str | Path, version: int | None) -> dict[str, Any] | None:
    """``{"log_entry", "sha256", "txn", "timestamp", "operation"}`` of ``version``'s commit,
    or None (a dataset without a log)."""
    if version is None:
        return None
    if str(dataset_dir).lower().startswith("s3://"):
        # The remote log, through the native core (it pulls the log into the mirror).
        from collab import _core

        data = _core.commit_bytes(str(dataset_dir), int(version))
        if data is None:
            return None
        return _record(f"{str(dataset_dir).rstrip('/')}/_collab/log/{int(version):020d}.json", data)
    d = log_dir(dataset_dir)
    if d is None:
        return None
    entry = d / f"{int(version):020d}.json"
    if not entry.is_file():
        return None
    data = entry.read_bytes()
    if not data:
        # Packed by gc into a log segment (the file stays, emptied): the native core reads
        # the committed bytes from the segment. Only then is the core imported.
        from collab import _core

        data = _core.commit_bytes(str(dataset_dir), int(version)) or b""
    return _record(str(entry.resolve()), data)


def _record(log_entry: str, data: bytes) -> dict[str, Any]:
    try:
        doc = json.loads(data)
    except json.JSONDecodeError:
        doc = {}
    return {
        "log_entry": log_entry,
        "sha256": hashlib.sha256(data).hexdigest(),
        "txn": doc.get("txn"),
        "timestamp": doc.get("timestamp"),
        "operation": doc.get("operation"),
    }


def versions() -> dict[str, str]:
    """torch / collab / python / numpy versions."""
    import platform

    import numpy

    out = {"python": platform.python_version(), "numpy": numpy.__version__}
    import collab

    out["collab"] = collab.__version__
    try:
        import torch

        out["torch"] = torch.__version__
    except ImportError:  # pragma: no cover
        out["torch"] = "none"
    return out


__all__ = ["commit_record", "log_dir", "split_ref", "versions"]
