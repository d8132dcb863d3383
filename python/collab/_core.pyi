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

class FrameLoader:
    """Random access to the frames of one dataset version, for training (Rust, reads only).

    ``dataset`` is a reference (``DIR``, ``DIR@N``, ``DIR@HEAD~k``): any committed version is
    read straight from the log, no checkout. ``select`` picks the sample frames: ``actor``
    ("expert" / "policy" / 1 / 0, frame level), ``episodes`` (episode_index list), ``task``,
    ``source``, ``success``, ``operator``, ``min_expert_share``, ``max_expert_share``
    (episode level, as ``collab-data episodes`` filters). Windows read neighbouring frames of
    any actor. ``history=k`` reads observation offsets ``[-k, .., 0]`` (``observation_deltas``
    overrides); ``chunk=n`` reads action offsets ``[0, .., n-1]`` (``action_deltas``
    overrides). Out-of-episode offsets clamp to the episode's first/last frame and are
    flagged in ``*_is_pad``, as LeRobot pads ``delta_timestamps``. ``cameras``: feature keys
    or short names (None: every image camera; [] none). ``threads``: 0 = all cores.

    Raises NoSuchVersionError for a version the log lacks, DatasetError (kind
    ``not_found``, field ``select``) when no frame matches, ValueError for a bad ``select``."""

    def __init__(
        self,
        dataset: str | PathLike[str],
        select: dict[str, Any] | None = None,
        history: int = 0,
        chunk: int = 1,
        cameras: list[str] | None = None,
        observation_deltas: list[int] | None = None,
        action_deltas: list[int] | None = None,
        threads: int = 0,
    ) -> None: ...
    def __len__(self) -> int:
        """Number of selected frames."""
    def indices(self) -> Any:
        """int64 array: the global ``index`` of every selected frame, ascending."""
    def actors(self) -> Any:
        """int64 array aligned with indices(): 0 policy, 1 expert (-1 without the column)."""
    def batch(self, indices: Any) -> dict[str, Any]:
        """The frames with these global ``index`` values (any frame of the version), decoded
        in Rust on all cores without the GIL. With B samples, T = len(observation window)
        and C = len(action window):

        - ``observation.images.<cam>``: uint8 ``[B, H, W, 3]``, or ``[B, T, H, W, 3]`` when
          there is an observation window (history > 0 or observation_deltas given), then
          also ``observation.images.<cam>_is_pad`` bool ``[B, T]``;
        - ``observation.state``: float32 ``[B, D]`` or ``[B, T, D]`` (and
          ``observation.state_is_pad``);
        - ``action``: float32 ``[B, C, A]`` always; ``action_is_pad``: bool ``[B, C]``;
        - ``index``, ``episode_index``, ``frame_index``, ``task_index``, ``actor``: int64
          ``[B]``; ``timestamp``: float32 ``[B]``.

        Raises DatasetError (kind ``not_found``, field ``index``) for an index outside the
        version."""
    @property
    def dataset(self) -> str: ...
    @property
    def version(self) -> int | None: ...
    @property
    def fps(self) -> int: ...
    @property
    def cameras(self) -> list[str]: ...
    @property
    def tasks(self) -> list[str]: ...
    @property
    def state_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def deltas(self) -> tuple[list[int] | None, list[int]]:
        """(observation offsets or None, action offsets), in frames."""
    def stats(self) -> dict[str, dict[str, list[Any]]] | None:
        """meta/stats.json of the version read (from the log, not the live tree), or None."""
    @property
    def total_frames(self) -> int: ...
