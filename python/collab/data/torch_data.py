"""torch wrappers of `collab._core.FrameLoader` (this module imports torch)."""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from collab.data.weights import actor_sample_weights


def collate(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The DataLoader `collate_fn` for FrameDataset: `__getitems__` already returns a batch."""
    return batch


class FrameDataset(Dataset):
    """Map-style dataset over the frames a FrameLoader selects. Position ``i`` is the i-th
    selected frame (``loader.indices()[i]``). ``__getitems__`` reads a whole batch in one
    Rust call (torch's DataLoader uses it with `collate` as `collate_fn`, see
    `dataloader()`); ``__getitem__`` returns one frame without the batch axis. Values are
    torch tensors sharing the numpy buffers (uint8 images ``[..., H, W, 3]``, float32 state and
    action, bool ``*_is_pad``, int64 indices); see `collab._core.FrameLoader.batch` for the
    shapes. Picklable (workers reopen the loader), for ``num_workers > 0``."""

    def __init__(
        self,
        dataset: str | os.PathLike[str],
        select: Mapping[str, Any] | None = None,
        history: int = 0,
        chunk: int = 1,
        cameras: Sequence[str] | None = None,
        observation_deltas: Sequence[int] | None = None,
        action_deltas: Sequence[int] | None = None,
        threads: int = 0,
    ) -> None:
        self._args = dict(
            dataset=os.fspath(dataset),
            select=dict(select) if select is not None else None,
            history=history,
            chunk=chunk,
            cameras=list(cameras) if cameras is not None else None,
            observation_deltas=list(observation_deltas) if observation_deltas is not None else None,
            action_deltas=list(action_deltas) if action_deltas is not None else None,
            threads=threads,
        )
        self._open()

    def _open(self) -> None:
        from collab._core import FrameLoader

        self.loader = FrameLoader(**self._args)
        self._indices = self.loader.indices()

    def __getstate__(self) -> dict[str, Any]:
        return {"_args": self._args}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._args = state["_args"]
        self._open()

    def __len__(self) -> int:
        return len(self._indices)

    @property
    def indices(self) -> np.ndarray:
        """Global `index` of every position."""
        return self._indices

    def actors(self) -> np.ndarray:
        """`actor` of every position (0 policy, 1 expert)."""
        return self.loader.actors()

    def _positions(self, positions: Sequence[int] | np.ndarray) -> np.ndarray:
        pos = np.asarray(positions, dtype=np.int64).reshape(-1)
        n = len(self._indices)
        if pos.size and (pos.min() < -n or pos.max() >= n):
            bad = pos[(pos < -n) | (pos >= n)][0]
            raise IndexError(f"FrameDataset: position {int(bad)} out of range for {n} frames")
        return self._indices[pos]

    def __getitems__(self, positions: Sequence[int]) -> dict[str, torch.Tensor]:
        raw = self.loader.batch(self._positions(positions))
        return {k: torch.from_numpy(v) for k, v in raw.items()}

    def __getitem__(self, position: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([int(position)]).items()}

    def dataloader(
        self,
        batch_size: int,
        *,
        sampler: Sampler[int] | None = None,
        shuffle: bool = False,
        drop_last: bool = False,
        num_workers: int = 0,
        generator: torch.Generator | None = None,
        **kwargs: Any,
    ) -> DataLoader:
        """A DataLoader that reads each batch with one `__getitems__` call."""
        return DataLoader(
            self, batch_size=batch_size, sampler=sampler, shuffle=shuffle if sampler is None else False,
            drop_last=drop_last, num_workers=num_workers, generator=generator, collate_fn=collate, **kwargs,
        )


class ActorWeightedSampler(Sampler[int]):
    """Draws positions with probability proportional to a per-actor weight (Sirius-style:
    e.g. ``{"expert": 2.0, "policy": 1.0}`` makes each expert frame twice as likely as a
    policy frame). ``source`` is a FrameDataset or an array of actor codes per position.
    ``num_samples`` defaults to the number of positions; with ``replacement=False`` it may not
    exceed the number of frames of non-zero weight. ``seed`` (or ``generator``) fixes the
    draws; each iteration continues the same generator."""

    def __init__(
        self,
        source: FrameDataset | np.ndarray | Sequence[int],
        weights: Mapping[str | int, float],
        num_samples: int | None = None,
        replacement: bool = True,
        seed: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        actors = source.actors() if isinstance(source, FrameDataset) else np.asarray(source)
        self.weights = torch.from_numpy(actor_sample_weights(actors, weights))
        self.num_samples = len(actors) if num_samples is None else int(num_samples)
        if self.num_samples <= 0:
            raise ValueError(f"ActorWeightedSampler: num_samples must be positive, got {self.num_samples}")
        nonzero = int((self.weights > 0).sum())
        if not replacement and self.num_samples > nonzero:
            raise ValueError(
                f"ActorWeightedSampler: {self.num_samples} samples without replacement, "
                f"but only {nonzero} frames have non-zero weight"
            )
        self.replacement = replacement
        if generator is None:
            generator = torch.Generator()
            generator.manual_seed(seed if seed is not None else int(torch.empty((), dtype=torch.int64).random_()))
        self.generator = generator

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[int]:
        draws = torch.multinomial(self.weights, self.num_samples, self.replacement, generator=self.generator)
        yield from draws.tolist()
