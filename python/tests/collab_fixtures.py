"""Shared fixtures for the pure-Python collab tests, loaded as a pytest plugin
(``-p collab_fixtures`` in the root pytest.ini and in python/pyproject.toml).

Not a ``conftest.py`` on purpose: tests/conftest.py must be the only module named
``conftest`` (the end-to-end tests import their helpers from it by that name), so
``pytest python/tests tests`` collects both folders in one run.

Run: .venv/bin/python -m pytest python/tests -q   (from the repo root)
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

PYTHON_DIR = Path(__file__).resolve().parents[1]
REPO_ROOT = PYTHON_DIR.parent
if str(PYTHON_DIR) not in sys.path:  # so `import collab` works without installing
    sys.path.insert(0, str(PYTHON_DIR))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def subprocess_env() -> dict:
    """Environment for child Python processes: sees this checkout's `collab`."""
    env = dict(os.environ)
    rest = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([str(PYTHON_DIR), *rest])
    env.setdefault("MUJOCO_GL", "egl")
    return env


@pytest.fixture(scope="session")
def mt10_eval():
    from collab.envs import suite_for

    return suite_for("eval-v1", "MT10")


@pytest.fixture(scope="session")
def mt10_train():
    from collab.envs import suite_for

    return suite_for("train-v1", "MT10")
