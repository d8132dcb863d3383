"""MetaWorld MT10 / MT50 task variants and named, deterministic seed sets.

A *task variant* is one of the 50 `metaworld.Task`s per task that ``metaworld.MT10(seed=s)``
(or ``MT50``) makes; it fixes the initial object and goal positions (``env.reset(seed=...)``
does not change them). A *seed set* names a benchmark seed and a list of variant indices, so
an episode is exactly ``(suite, seed set, task, variant)`` on every run and machine.

Building MT50 takes 70-100 s (MT10 ~6-13 s): `load_suite` builds a suite once per process
(``functools.lru_cache``) and keeps a pickle of its tasks in a disk cache keyed by suite,
seed and the metaworld / numpy versions (``$COLLAB_CACHE_DIR``, default
``~/.cache/collab``; ``COLLAB_NO_DISK_CACHE=1`` turns it off). Worker processes never build a
suite: the runner sends them the `metaworld.Task` of each episode.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

SUITES = ("MT10", "MT50")
VARIANTS_PER_TASK = 50


@dataclass(frozen=True)
class SeedSet:
    """A named, frozen choice of episodes: MetaWorld benchmark seed + variant indices."""

    name: str
    benchmark_seed: int
    variants: tuple[int, ...]
    description: str = ""

    def __post_init__(self) -> None:
        if not self.variants or any(not 0 <= v < VARIANTS_PER_TASK for v in self.variants):
            raise ValueError(f"seed set {self.name}: variants must be in [0, {VARIANTS_PER_TASK})")
        if len(set(self.variants)) != len(self.variants):
            raise ValueError(f"seed set {self.name}: duplicate variants")


#: Never change a published seed set: add "eval-v2" instead.
SEED_SETS: dict[str, SeedSet] = {
    s.name: s
    for s in (
        SeedSet("train-v1", 0, tuple(range(VARIANTS_PER_TASK)), "demonstrations and collaboration data"),
        SeedSet("eval-v1", 1000, tuple(range(VARIANTS_PER_TASK)), "evaluation; disjoint goals from train-v1"),
    )
}


def get_seed_set(name: str | SeedSet) -> SeedSet:
    if isinstance(name, SeedSet):
        return name
    try:
        return SEED_SETS[name]
    except KeyError:
        raise KeyError(f"unknown seed set {name!r} (known: {sorted(SEED_SETS)})") from None


def suite_task_names(suite: str) -> list[str]:
    """Task names of MT10 / MT50 in MetaWorld's order (no suite build needed)."""
    import metaworld.env_dict as d

    if suite == "MT10":
        return list(d.MT10_V3)
    if suite == "MT50":
        return list(d.MT50_V3)
    raise ValueError(f"unknown suite {suite!r} (known: {SUITES})")


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to run: which task variant, and the seed for its policy / expert noise."""

    index: int
    suite: str
    seed_set: str
    task: str
    variant: int
    seed: int

    @property
    def key(self) -> str:
        return f"{self.suite}/{self.seed_set}/{self.task}/{self.variant}"


def episode_seed(suite: str, seed_set: str, task: str, variant: int, salt: int = 0) -> int:
    """A 63-bit seed derived from the episode's identity alone (never from run order or
    worker), so results do not depend on how episodes are split among workers."""
    h = hashlib.blake2b(f"collab/{suite}/{seed_set}/{task}/{variant}/{salt}".encode(), digest_size=8)
    return int.from_bytes(h.digest(), "little") & ((1 << 63) - 1)


def episodes(
    seed_set: str | SeedSet,
    suite: str = "MT10",
    *,
    tasks: Sequence[str] | None = None,
    episodes_per_task: int | None = None,
    salt: int = 0,
) -> list[EpisodeSpec]:
    """The episodes of a seed set, task-major in suite order (then variant order).

    ``episodes_per_task`` takes the first K variants of the seed set; ``tasks`` restricts (and
    orders) the tasks; ``salt`` changes the policy / expert noise seeds, not the variants."""
    ss = get_seed_set(seed_set)
    names = suite_task_names(suite)
    if tasks is not None:
        unknown = [t for t in tasks if t not in names]
        if unknown:
            raise ValueError(f"tasks not in {suite}: {unknown}")
        names = list(tasks)
    variants = ss.variants
    if episodes_per_task is not None:
        if not 0 < episodes_per_task <= len(variants):
            raise ValueError(f"episodes_per_task must be in [1, {len(variants)}] for seed set {ss.name}")
        variants = variants[:episodes_per_task]
    out: list[EpisodeSpec] = []
    for t in names:
        for v in variants:
            out.append(EpisodeSpec(len(out), suite, ss.name, t, v, episode_seed(suite, ss.name, t, v, salt)))
    return out


class Suite:
    """The task variants of one MetaWorld benchmark instance (``MT10(seed=s)`` / ``MT50``)."""

    def __init__(self, name: str, benchmark_seed: int, tasks: Sequence) -> None:
        self.name = name
        self.benchmark_seed = benchmark_seed
        self.task_names = suite_task_names(name)
        by: dict[str, list] = {t: [] for t in self.task_names}
        for task in tasks:
            by[task.env_name].append(task)
        for t, lst in by.items():
            if len(lst) != VARIANTS_PER_TASK:
                raise RuntimeError(f"{name}: {t} has {len(lst)} variants, expected {VARIANTS_PER_TASK}")
        self._tasks = by

    def variant(self, task: str, index: int):
        """The `metaworld.Task` for ``(task, index)``."""
        return self._tasks[task][index]

    def variants(self, task: str) -> list:
        return list(self._tasks[task])

    def fingerprint(self, pairs: Iterable[tuple[str, int]] | None = None) -> str:
        """sha256 over the task names and the variants' random vectors (object / goal
        positions): equal on every machine iff the episodes are the same."""
        h = hashlib.sha256()
        if pairs is None:
            pairs = [(t, i) for t in self.task_names for i in range(VARIANTS_PER_TASK)]
        for t, i in pairs:
            data = pickle.loads(self._tasks[t][i].data)
            h.update(t.encode() + b"\0")
            h.update(data["rand_vec"].astype("<f8").tobytes())
        return h.hexdigest()


def _cache_path(name: str, seed: int) -> Path:
    from importlib.metadata import version

    import numpy

    root = Path(os.environ.get("COLLAB_CACHE_DIR") or Path.home() / ".cache" / "collab")
    return root / "metaworld" / f"{name}-seed{seed}-mw{version('metaworld')}-np{numpy.__version__}.pkl"


@functools.lru_cache(maxsize=8)
def load_suite(name: str = "MT10", benchmark_seed: int = 0, *, disk_cache: bool | None = None) -> Suite:
    """Build (once per process) the `Suite` ``metaworld.<name>(seed=benchmark_seed)``."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r} (known: {SUITES})")
    if disk_cache is None:
        disk_cache = os.environ.get("COLLAB_NO_DISK_CACHE", "") in ("", "0")
    path = _cache_path(name, benchmark_seed) if disk_cache else None
    if path is not None and path.exists():
        try:
            with open(path, "rb") as f:
                tasks = pickle.load(f)
            return Suite(name, benchmark_seed, tasks)
        except Exception:  # corrupt / stale: rebuild
            pass
    import metaworld

    bench = getattr(metaworld, name)(seed=benchmark_seed)
    tasks = list(bench.train_tasks)
    suite = Suite(name, benchmark_seed, tasks)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as f:
                pickle.dump(tasks, f, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)
        except OSError:
            pass
    return suite


def suite_for(seed_set: str | SeedSet, suite: str = "MT10", **kw) -> Suite:
    return load_suite(suite, get_seed_set(seed_set).benchmark_seed, **kw)


__all__ = [
    "EpisodeSpec",
    "SEED_SETS",
    "SUITES",
    "SeedSet",
    "Suite",
    "episode_seed",
    "episodes",
    "get_seed_set",
    "load_suite",
    "suite_for",
    "suite_task_names",
]
