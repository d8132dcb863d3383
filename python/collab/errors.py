"""The exceptions of collab's native core, re-exported (they live in `collab._core`, which is
their ``__module__``; ``collab.IngestError`` and ``collab.errors.IngestError`` are the same
class).

    CollabError                       kind, file, channel, episode, step, field (None if n/a)
    ├── IngestError                   a rejected recording: file, channel, episode, step
    ├── DatasetError                  a dataset error: file, episode, field
    │   ├── NoSuchVersionError        kind "no_such_version"
    │   ├── LostRaceError             kind "version_conflict" or "too_many_retries" (retry)
    │   └── EpisodeConflictError      kind "episode_conflict"
    └── RegistryError                 a model registry error: + path, line, model, version,
        │                             alias, sha256 (file == path)
        ├── NotFoundError
        │   ├── NoRegistryError       kind "no_registry": the folder holds no registry
        │   ├── UnknownModelError     kind "unknown_model"
        │   ├── UnknownVersionError   kind "unknown_version"
        │   └── UnknownAliasError     kind "unknown_alias"
        ├── BadRefError               kind "bad_ref" / "bad_name": NAME@VERSION, names, aliases
        ├── BadCheckpointError        kind "bad_checkpoint": not a `collab train` checkpoint
        ├── ArtifactCorruptError      kind "artifact_corrupt": the registry's copy changed
        ├── BadEvaluationError        kind "bad_evaluation": not results, or of other weights
        ├── BadRulesError             kind "bad_rules": a gate rules file (path, line)
        ├── GateRefusedError          kind "gate_refused"
        └── RollbackError             kind "rollback"

``kind`` is a stable machine-readable name (`INGEST_ERROR_KINDS` lists the ingest ones);
`DATASET_ERROR_CLASSES` maps the dataset kinds that have a subclass to it. The registry's
other kinds (``schema_too_new``, ``migration``, ``io``, ``sqlite``, ``json``) raise
RegistryError itself; a dataset error met while tracing lineage raises DatasetError.
"""

from ._core import (
    DATASET_ERROR_CLASSES,
    INGEST_ERROR_KINDS,
    ArtifactCorruptError,
    BadCheckpointError,
    BadEvaluationError,
    BadRefError,
    BadRulesError,
    CollabError,
    DatasetError,
    EpisodeConflictError,
    GateRefusedError,
    IngestError,
    LostRaceError,
    NoRegistryError,
    NoSuchVersionError,
    NotFoundError,
    RegistryError,
    RollbackError,
    UnknownAliasError,
    UnknownModelError,
    UnknownVersionError,
)

__all__ = [
    "DATASET_ERROR_CLASSES",
    "INGEST_ERROR_KINDS",
    "ArtifactCorruptError",
    "BadCheckpointError",
    "BadEvaluationError",
    "BadRefError",
    "BadRulesError",
    "CollabError",
    "DatasetError",
    "EpisodeConflictError",
    "GateRefusedError",
    "IngestError",
    "LostRaceError",
    "NoRegistryError",
    "NoSuchVersionError",
    "NotFoundError",
    "RegistryError",
    "RollbackError",
    "UnknownAliasError",
    "UnknownModelError",
    "UnknownVersionError",
]
