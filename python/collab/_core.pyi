"""Type stubs for collab._core, the pyo3 extension (python/src/lib.rs)."""

from os import PathLike
from typing import Any, Literal, TypedDict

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

class RegistryError(CollabError):
    """A model registry call failed (python/src/registry.rs). ``file`` is ``path``."""

    kind: str
    path: str | None
    """The file or folder at fault (checkpoint, artifact, results file, rules file, database)."""
    line: int | None
    """The 1-based line of a rules file (BadRulesError)."""
    model: str | None
    version: int | None
    alias: str | None
    sha256: str | None
    """The damaged artifact's sha256 (ArtifactCorruptError)."""

class NotFoundError(RegistryError):
    """No registry, or an unknown model, version or alias."""

class NoRegistryError(NotFoundError):
    """kind "no_registry": the folder holds no registry (open it with create=True)."""

class UnknownModelError(NotFoundError):
    """kind "unknown_model"; ``model``."""

    model: str

class UnknownVersionError(NotFoundError):
    """kind "unknown_version"; ``model``, ``version``."""

    model: str
    version: int

class UnknownAliasError(NotFoundError):
    """kind "unknown_alias"; ``model``, ``alias``."""

    model: str
    alias: str

class BadRefError(RegistryError):
    """kind "bad_ref" (not NAME, NAME@N, NAME@ALIAS, NAME@latest) or "bad_name"."""

class BadCheckpointError(RegistryError):
    """kind "bad_checkpoint": ``path`` is not a `collab train` checkpoint folder."""

    path: str

class ArtifactCorruptError(RegistryError):
    """kind "artifact_corrupt": the registry's copy at ``path`` no longer hashes to ``sha256``."""

    path: str
    sha256: str

class BadEvaluationError(RegistryError):
    """kind "bad_evaluation": not collab.evaluation.v1 results, or results of other weights."""

    path: str

class BadRulesError(RegistryError):
    """kind "bad_rules": the rules file ``path`` at ``line``."""

    path: str
    line: int

class GateRefusedError(RegistryError):
    """kind "gate_refused": the candidate holds the alias already, a forced promotion has no
    reason, or the alias kept moving."""

class RollbackError(RegistryError):
    """kind "rollback": the alias is unset or had no earlier holder."""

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

def commit_bytes(dataset: str | PathLike[str], version: int) -> bytes | None:
    """Version ``version``'s commit as committed (its log file, or the log segment gc packed
    it into); None where the log has no such version. Raises DatasetError without a log."""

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

def check_model_name(name: str) -> None:
    """Raises BadRefError (kind "bad_name") unless ``name`` is a valid model name (1-128 of
    A-Z a-z 0-9 . _ -, starting with a letter or digit)."""

class ModelRefParts(TypedDict):
    name: str
    version: int | None
    alias: str | None
    """Both None: the newest version (``NAME`` or ``NAME@latest``)."""

def parse_model_ref(ref: str) -> ModelRefParts:
    """``NAME``, ``NAME@latest``, ``NAME@3`` or ``NAME@production`` parsed; BadRefError else."""

class VersionKey(TypedDict):
    model: str
    version: int

class DatasetPin(TypedDict):
    dir: str
    version: int | None
    commit_sha256: str | None

class Model(TypedDict):
    name: str
    created_at: str
    created_by: str
    versions: int
    """How many versions are registered (numbered 1..versions)."""
    aliases: dict[str, int]

class Version(TypedDict):
    model: str
    version: int
    artifact_sha256: str
    uri: str
    size: int
    weights_sha256: str
    """sha256 of model.safetensors (what `collab evaluate` records as model_sha256)."""
    policy: str
    parent: VersionKey | None
    dataset: DatasetPin | None
    training_config: Any
    metrics: Any
    created_at: str
    created_by: str
    aliases: list[str]

class ResolvedVersion(Version):
    path: str
    """The checkpoint folder: the registry's read-only copy (resolve) or the copy (fetch)."""

class EpisodeOutcome(TypedDict):
    task: str
    variant: int
    seed: str
    """The episode's seed as a decimal string (seeds are u64)."""
    success: bool
    steps: int
    expert_steps: int

class Evaluation(TypedDict):
    id: int
    model: str
    version: int
    suite: str
    seed_set: str
    mode: str
    expert: str | None
    status: Literal["complete", "partial", "failed"]
    suite_fingerprint: str | None
    summary: Any
    episodes: list[EpisodeOutcome]
    source: str | None
    created_at: str
    created_by: str

class Decision(TypedDict):
    id: int
    model: str
    candidate: int
    incumbent: int | None
    alias: str
    outcome: Literal["pass", "fail", "refused", "forced"]
    reasons: list[str]
    evidence: Any
    created_at: str
    created_by: str

# ``from`` is a keyword: the functional form. ``from``: the previous holder (None: unset).
AliasEvent = TypedDict(
    "AliasEvent",
    {
        "seq": int,
        "model": str,
        "alias": str,
        "from": int | None,
        "to": int,
        "kind": Literal["promote", "force", "rollback"],
        "who": str,
        "why": str,
        "at": str,
        "decision": int | None,
    },
)

class Promotion(TypedDict):
    decision: Decision
    event: AliasEvent | None
    """The alias move, or None when the gate kept the alias where it was."""

class Registry:
    """A model registry folder (``registry.db`` + ``artifacts/``), collab-registry's
    `Registry`. References are ``NAME`` / ``NAME@latest`` (the newest version), ``NAME@3``,
    ``NAME@production`` (an alias). Every method returns plain dicts and lists and raises
    RegistryError (or a subclass); ``user`` defaults to $COLLAB_USER, else $USER. The GIL is
    released while the registry works (hashing, copying, SQLite)."""

    def __init__(self, dir: str | PathLike[str], create: bool = False) -> None:
        """Opens the registry in ``dir``: NoRegistryError if there is none, unless
        ``create`` (then the folder and database are created if needed)."""
    @property
    def dir(self) -> str:
        """The registry folder (absolute)."""
    def models(self) -> list[Model]: ...
    def model(self, name: str) -> Model: ...
    def versions(self, name: str) -> list[Version]:
        """The model's versions, oldest first."""
    def version(self, ref: str) -> Version:
        """The version ``ref`` names (its artifact not checked: see resolve)."""
    def register(self, name: str, checkpoint_dir: str | PathLike[str], user: str | None = None) -> Version:
        """Copies the checkpoint folder in (content-addressed) and records it as the model's
        next version, with its lineage; BadCheckpointError if it is not a checkpoint."""
    def resolve(self, ref: str) -> ResolvedVersion:
        """The version and ``path``, the registry's read-only copy of its checkpoint, after
        checking it (ArtifactCorruptError if it changed)."""
    def fetch(self, ref: str, dest: str | PathLike[str]) -> ResolvedVersion:
        """Copies the checkpoint to the new folder ``dest``, hashing every byte."""
    def add_evaluation(self, ref: str, results_path: str | PathLike[str], user: str | None = None) -> Evaluation:
        """Records a `collab evaluate --out` results file against the version
        (BadEvaluationError if it evaluated other weights)."""
    def evaluations(self, ref: str) -> list[Evaluation]: ...
    def gate(
        self, candidate: str, alias: str, rules_path: str | PathLike[str] | None = None, user: str | None = None
    ) -> Decision:
        """Decides (and stores) whether ``candidate`` may take ``alias``; moves nothing.
        Rules: ``rules_path``, else the registry's gate.toml, else the built-in defaults."""
    def promote(
        self,
        candidate: str,
        alias: str,
        rules_path: str | PathLike[str] | None = None,
        force: bool = False,
        reason: str | None = None,
        user: str | None = None,
    ) -> Promotion:
        """Runs the gate and moves ``alias`` if it passes (compare-and-swap, audited).
        ``force=True`` skips the gate and needs a ``reason`` (GateRefusedError without)."""
    def rollback(self, name: str, alias: str, reason: str | None = None, user: str | None = None) -> AliasEvent:
        """Moves ``alias`` back to its previous holder (RollbackError if it had none)."""
    def history(self, name: str, alias: str | None = None) -> list[AliasEvent]:
        """The audit log of the model's alias moves, oldest first."""
    def decision(self, id: int) -> Decision: ...
    def lineage(self, ref: str) -> dict[str, Any]:
        """``{"version", "ancestors": [Version], "dataset": {pin, commit_matches, selection,
        episodes, frames_used, sources, expert_kinds, operators, unavailable} | None}``."""
