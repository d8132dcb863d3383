"""The model registry, for scripts: trained checkpoints as numbered versions of named models,
with their lineage, evaluations, the paired promotion gate, aliases and an audit log.

The registry is collab-registry (Rust, a folder holding ``registry.db`` and ``artifacts/``);
this module is a thin layer over `collab._core.Registry`. Every method returns plain dicts
and lists, and errors are `collab.errors.RegistryError` and its subclasses
(``UnknownModelError``, ``UnknownAliasError``, ``BadCheckpointError``, ``BadRulesError``
with ``.path`` and ``.line``, ...).

>>> from collab import registry
>>> reg = registry.open("registry", create=True)           # doctest: +SKIP
>>> v = reg.register("mt10", "runs/a/checkpoint")           # doctest: +SKIP
>>> reg.resolve("mt10@production")["path"]                  # doctest: +SKIP
>>> reg.add_evaluation(f"mt10@{v['version']}", "results.json")  # doctest: +SKIP
>>> reg.promote("mt10@2", "production")["decision"]["outcome"]  # doctest: +SKIP

References name a version: ``NAME`` or ``NAME@latest`` (the newest), ``NAME@3``,
``NAME@production`` (an alias). ``user`` (who is acting, audited) defaults to
$COLLAB_USER, else $USER. The command line has the same operations:
``collab train --register NAME``, ``collab evaluate --register NAME@VERSION``, and
``collab-data registry ...``.
"""

from __future__ import annotations

import os
from os import PathLike
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .._core import AliasEvent, Decision, Evaluation, Model, Promotion, ResolvedVersion, Version

#: The environment variable naming the default registry folder.
ENV_VAR = "COLLAB_REGISTRY"
#: The default registry folder without $COLLAB_REGISTRY (relative to the working directory).
DEFAULT_DIR = "registry"

StrPath = str | PathLike[str]


def default_dir() -> str:
    """``$COLLAB_REGISTRY``, else ``./registry``."""
    return os.environ.get(ENV_VAR, "").strip() or DEFAULT_DIR


class ModelRegistry:
    """One registry folder (`collab._core.Registry`). Open it with `open`."""

    def __init__(self, dir: StrPath | None = None, *, create: bool = False) -> None:
        from .. import _core

        self._core = _core.Registry(str(dir if dir is not None else default_dir()), create)

    @property
    def dir(self) -> str:
        """The registry folder (absolute)."""
        return self._core.dir

    def models(self) -> list[Model]:
        """Every model: name, created_at, created_by, versions (count), aliases {alias: version}."""
        return self._core.models()

    def model(self, name: str) -> Model:
        """One model (UnknownModelError if there is none of that name)."""
        return self._core.model(name)

    def versions(self, name: str) -> list[Version]:
        """The model's versions, oldest first."""
        return self._core.versions(name)

    def version(self, ref: str) -> Version:
        """The version ``ref`` names, without checking its artifact (see `resolve`)."""
        return self._core.version(ref)

    def register(self, name: str, checkpoint_dir: StrPath, *, user: str | None = None) -> Version:
        """Copies the checkpoint folder in (content-addressed by sha256) and records it as the
        model's next version; its parent is the registered version it was fine-tuned from.
        BadCheckpointError if the folder is not a `collab train` checkpoint."""
        return self._core.register(name, str(checkpoint_dir), user)

    def resolve(self, ref: str) -> ResolvedVersion:
        """The version's fields and ``path``, the registry's read-only copy of its checkpoint
        (load it with ``ckpt:PATH``), after checking the copy (ArtifactCorruptError)."""
        return self._core.resolve(ref)

    def fetch(self, ref: str, dest: StrPath) -> ResolvedVersion:
        """Copies the version's checkpoint to the new folder ``dest`` (every byte hashed)."""
        return self._core.fetch(ref, str(dest))

    def add_evaluation(self, ref: str, results_path: StrPath, *, user: str | None = None) -> Evaluation:
        """Records a ``collab evaluate --out`` results file (its per-episode outcomes) against
        the version. BadEvaluationError if the results are of other weights."""
        return self._core.add_evaluation(ref, str(results_path), user)

    def evaluations(self, ref: str) -> list[Evaluation]:
        """The version's evaluations, oldest first."""
        return self._core.evaluations(ref)

    def gate(
        self, candidate: str, alias: str, *, rules_path: StrPath | None = None, user: str | None = None
    ) -> Decision:
        """Decides whether ``candidate`` may take ``alias`` from its holder (paired McNemar
        test and the rules); stores the decision and moves nothing. Rules: ``rules_path``,
        else the registry's ``gate.toml``, else the built-in defaults."""
        return self._core.gate(candidate, alias, _opt(rules_path), user)

    def promote(
        self,
        candidate: str,
        alias: str,
        *,
        rules_path: StrPath | None = None,
        force: bool = False,
        reason: str | None = None,
        user: str | None = None,
    ) -> Promotion:
        """Runs the gate and, if it passes, moves ``alias`` to ``candidate``:
        ``{"decision", "event"}`` (``event`` None when the alias stayed). ``force=True``
        skips the gate; it needs a ``reason`` and is audited."""
        return self._core.promote(candidate, alias, _opt(rules_path), force, reason, user)

    def rollback(self, name: str, alias: str, *, reason: str | None = None, user: str | None = None) -> AliasEvent:
        """Moves ``alias`` back to its previous holder; the audit entry."""
        return self._core.rollback(name, alias, reason, user)

    def history(self, name: str, alias: str | None = None) -> list[AliasEvent]:
        """The audit log of the model's alias moves (of one alias), oldest first."""
        return self._core.history(name, alias)

    def decision(self, id: int) -> Decision:
        """A stored gate decision, with its evidence."""
        return self._core.decision(id)

    def lineage(self, ref: str) -> dict[str, Any]:
        """The version, its ancestors and the dataset episodes it was trained on."""
        return self._core.lineage(ref)

    def __repr__(self) -> str:
        return f"ModelRegistry({self.dir!r})"


def _opt(p: StrPath | None) -> str | None:
    return None if p is None else str(p)


def open(dir: StrPath | None = None, *, create: bool = False) -> ModelRegistry:
    """The registry in ``dir`` (None: ``$COLLAB_REGISTRY``, else ``./registry``).
    NoRegistryError if there is none there, unless ``create``."""
    return ModelRegistry(dir, create=create)


__all__ = ["DEFAULT_DIR", "ENV_VAR", "ModelRegistry", "default_dir", "open"]
