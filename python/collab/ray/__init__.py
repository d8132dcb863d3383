"""Ray: evaluation episodes and collabd's jobs on a Ray cluster.

- `collab.ray.evaluate` - ``collab evaluate --ray ADDRESS``: one Ray task per episode, each
  building (and caching, per worker process) its env + policy as the local workers do; the
  per-episode outcomes are those of a local run on the same seeds. A worker that dies takes
  its episode with it and Ray runs it again (``max_retries``); the report has every episode
  once.
- `collab.ray.job` - the driver collabd's Ray runner starts for each job
  (``python -m collab.ray.job --address ADDR -- collab train ...``): the command runs as one
  Ray task on whichever node Ray picks; its output comes back line by line (so
  ``--progress-json`` still reaches the service) and the driver exits with its status.
- `collab.ray.cluster` - `LocalCluster`: a one-node cluster on loopback with a private temp
  dir (tests, benchmarks).

``ray`` is imported only by what needs it (`connect`), never by ``import collab.ray``; a
missing ``ray`` or a cluster that does not answer is a `RayUnavailable` naming the address.

The machine that connects (the one running ``collab evaluate --ray`` or collabd) must be a
node of the cluster itself (``ray start --address HEAD:PORT``, ``--num-cpus 0`` if it should
run nothing): ``ray.init(address=...)`` attaches to the local raylet. Paths (checkpoints,
datasets, a job's folder) must be the same on every node: a shared file system.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import sys
from typing import Any


class RayUnavailable(RuntimeError):
    """``ray`` is not installed, or no Ray cluster answers at the address."""


def split_address(address: str) -> tuple[str, int]:
    """``"HOST:PORT"`` (the GCS address ``ray start --head`` prints) -> ``(host, port)``."""
    a = str(address).strip()
    host, sep, port = a.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise RayUnavailable(f"Ray address {address!r}: expected HOST:PORT (the GCS address `ray start --head` prints)")
    return host, int(port)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def import_ray(what: str = "Ray") -> Any:
    """The ``ray`` module, or `RayUnavailable` saying how to install it."""
    try:
        import ray
    except ImportError as e:
        raise RayUnavailable(
            f"{what} needs the `ray` package, which is not installed here ({e}): pip install 'ray>=2.9'"
        ) from None
    return ray


def connect(address: str, *, what: str = "Ray", timeout_s: float = 5.0) -> Any:
    """Connects this process to the cluster at ``address`` (``HOST:PORT``) and returns the
    ``ray`` module. A TCP probe first, so that an address nobody listens on fails at once
    (``ray.init`` would retry for minutes). A loopback address is kept as it is: Ray would
    otherwise swap 127.0.0.1 for the machine's outside address, where a cluster started on
    loopback does not listen (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` is set, before ``ray``
    is imported, so that it does not). Calling it again in a connected process reuses the
    connection."""
    host, port = split_address(address)
    if _is_loopback(host):
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        constants = sys.modules.get("ray._private.ray_constants")
        if constants is not None and os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] == "0":
            constants.ENABLE_RAY_CLUSTER = False  # `ray` was imported before: its copy of the setting
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as e:
        raise RayUnavailable(
            f"{what}: no Ray cluster answers at {host}:{port} ({e}); start one with "
            f"`ray start --head --port {port}` or give the address `ray start` printed"
        ) from None
    ray = import_ray(what)
    if not ray.is_initialized():
        import logging

        try:
            ray.init(address=f"{host}:{port}", logging_level=logging.WARNING, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise RayUnavailable(f"{what}: cannot join the Ray cluster at {host}:{port}: {e}") from None
        _owned[0] = True
    return ray


_owned = [False]


def disconnect() -> None:
    """Ends the connection `connect` opened (one it found open stays)."""
    if _owned[0]:
        import ray

        ray.shutdown()
        _owned[0] = False


__all__ = ["RayUnavailable", "connect", "disconnect", "import_ray", "split_address"]
