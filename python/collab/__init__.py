"""collab: the VLA-expert collaboration flywheel (Python side).

Subpackages (imported on demand, never here, so `import collab` stays light):

- `collab.record`    - the collab.v1 MCAP recorder (and a small reader)
- `collab.envs`      - MetaWorld MT10 / MT50 with the paper's camera, named seed sets
- `collab.policies`  - the `Policy` interface and built-in policies
- `collab.experts`   - the `Expert` interface and built-in experts
- `collab.schedules` - who acts when (`FixedInterval(N)`, policy-only, expert-only)
- `collab.runner`    - runs collaboration episodes (parallel workers) and records them
- `collab.cli`       - the `collab` command line

The compiled extension `collab._core` (Rust, pyo3) is imported only by the modules that
need it.
"""

from __future__ import annotations


def _version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("collab")
        except PackageNotFoundError:
            return "0.1.0.dev0"
    except Exception:  # pragma: no cover
        return "0.1.0.dev0"


def __getattr__(name: str):
    # __version__ is computed on first use: importlib.metadata is not free to import.
    if name == "__version__":
        v = globals()["__version__"] = _version()
        return v
    raise AttributeError(f"module 'collab' has no attribute {name!r}")


__all__ = ["__version__"]
