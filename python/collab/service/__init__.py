"""Talking to `collabd`: an HTTP client (`Client`) and a way to run the service from Python
(`Daemon`: `collabd init` + `serve` on loopback), for scripts, tests and `collab flywheel`."""

from .client import Client, CollabdError
from .daemon import Daemon, collabd_binary

__all__ = ["Client", "CollabdError", "Daemon", "collabd_binary"]
