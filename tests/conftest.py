"""Shared fixtures for the end-to-end tests: the real `collab-data` binary, real recordings."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
COLLAB_DATA = Path(os.environ.get("COLLAB_DATA_BIN", ROOT / "target" / "release" / "collab-data"))

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
# Without system FFmpeg, LeRobot logs a long torchcodec traceback and falls back to PyAV.
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)


def collab_data(*args: str | os.PathLike, check: bool = True) -> subprocess.CompletedProcess:
    """Runs the real CLI binary; returns the completed process (stdout/stderr as text)."""
    if not COLLAB_DATA.exists():
        pytest.fail(f"{COLLAB_DATA} is missing: run scripts/setup.sh (it builds the workspace)")
    proc = subprocess.run([str(COLLAB_DATA), *map(str, args)], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"collab-data {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def collab_data_json(*args: str | os.PathLike):
    return json.loads(collab_data(*args, "--json").stdout)


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every file under root, by relative path: a byte-level snapshot of a dataset.
    The quarantine folder is left out: a rejected recording is meant to land there."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.relative_to(root).as_posix().startswith("_collab/quarantine/")
    }


def synthetic_frames(rng: np.random.Generator, steps: int, size: int = 64) -> list[np.ndarray]:
    """Images with structure (a moving square over a gradient) so PNG behaves like a scene."""
    y, x = np.mgrid[0:size, 0:size]
    base = np.stack([x * 255 // size, y * 255 // size, np.full_like(x, 96)], axis=-1).astype(np.uint8)
    frames = []
    for k in range(steps):
        img = base.copy()
        cx, cy = (5 + 2 * k) % (size - 8), int(rng.integers(0, size - 8))
        img[cy : cy + 8, cx : cx + 8] = rng.integers(0, 256, size=3, dtype=np.uint8)
        frames.append(img)
    return frames


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
