"""Type stubs for collab._core, the pyo3 extension (python/src/lib.rs)."""

from os import PathLike
from typing import Any

class CollabError(Exception):
    """Base of the native core's errors. The attributes are None where they do not apply."""

    kind: str | None
    """A stable machine-readable name ("non_finite", "no_such_version", ...)."""
    file: str | None
    channel: str | None
    episode: str | None
    step: int | None
    field: str | None

class IngestError(CollabError):
    """A rejected recording; ``kind`` is one of `INGEST_ERROR_KINDS`."""

    kind: str
    file: str

class DatasetError(CollabError):
    """A dataset that could not be read or written."""

    kind: str

class NoSuchVersionError(DatasetError):
    """kind "no_such_version"."""

class LostRaceError(DatasetError):
    """kind "version_conflict" or "too_many_retries": other writers committed first."""

class EpisodeConflictError(DatasetError):
    """kind "episode_conflict": same episode identity, different content."""

INGEST_ERROR_KINDS: tuple[str, ...]
DATASET_ERROR_CLASSES: dict[str, type[DatasetError]]

def read_recording(path: str | PathLike[str]) -> dict[str, Any]:
    """Reads and validates a collab.v1 recording; raises IngestError when it is rejected.

    Returns ``{"path", "recording_uid", "metadata", "episodes": [{uid, task, instruction,
    schedule, policy, expert_kind, fps, state_dim, action_dim, cameras, steps, expert_steps,
    success, end_reason, content_hash}], "truncated": message | None, "truncation": {...} |
    None}``; a truncated file's complete episodes are listed, the cut one is not."""

def dataset_info(dataset: str | PathLike[str], version: int | None = None) -> dict[str, Any]:
    """meta/info.json of a LeRobot v3.0 dataset, read only. ``dataset`` is a reference as
    collab-data takes it (``DIR``, ``DIR@N``, ``DIR@HEAD``, ``DIR@HEAD~k``), or ``DIR`` with
    ``version=N``. Raises DatasetError (NoSuchVersionError for a version the log does not
    have) and ValueError when both the reference and ``version`` name a version."""

def validate_dataset(root: str | PathLike[str]) -> list[str]:
    """Invariant violations as 'file: `field`: reason' strings; empty when valid."""

def encode_png(data: bytes, width: int, height: int) -> bytes:
    """PNG file of an 8-bit RGB image given as height*width*3 row-major bytes (fast mode)."""
