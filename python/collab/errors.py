"""The exceptions of collab's native core, re-exported (they live in `collab._core`, which is
their ``__module__``; ``collab.IngestError`` and ``collab.errors.IngestError`` are the same
class).

    CollabError                       kind, file, channel, episode, step, field (None if n/a)
    ├── IngestError                   a rejected recording: file, channel, episode, step
    └── DatasetError                  a dataset error: file, episode, field
        ├── NoSuchVersionError        kind "no_such_version"
        ├── LostRaceError             kind "version_conflict" or "too_many_retries" (retry)
        └── EpisodeConflictError      kind "episode_conflict"

``kind`` is a stable machine-readable name (`INGEST_ERROR_KINDS` lists the ingest ones);
`DATASET_ERROR_CLASSES` maps the dataset kinds that have a subclass to it.
"""

from ._core import (
    DATASET_ERROR_CLASSES,
    INGEST_ERROR_KINDS,
    CollabError,
    DatasetError,
    EpisodeConflictError,
    IngestError,
    LostRaceError,
    NoSuchVersionError,
)

__all__ = [
    "DATASET_ERROR_CLASSES",
    "INGEST_ERROR_KINDS",
    "CollabError",
    "DatasetError",
    "EpisodeConflictError",
    "IngestError",
    "LostRaceError",
    "NoSuchVersionError",
]
