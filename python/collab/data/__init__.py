"""The training data path: frames of any committed dataset version, from Rust.

- `collab._core.FrameLoader` (re-exported here) reads `DIR@N` straight from the commit log,
  selects frames (actor, episode, task, source, success), pads history windows and action
  chunks as LeRobot pads `delta_timestamps`, and decodes a batch's images on all cores.
- `FrameDataset` (a map-style torch `Dataset` with a batched `__getitems__`) and
  `ActorWeightedSampler` (Sirius-style per-actor sample weights) need torch: they are
  imported on first use, so `import collab.data` imports neither torch nor mujoco.
- `actor_sample_weights` (numpy only) gives the per-frame weights the sampler draws with.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from collab.data.weights import ACTOR_CODES, actor_sample_weights, expected_actor_share

if TYPE_CHECKING:
    from collab._core import FrameLoader
    from collab.data.torch_data import ActorWeightedSampler, FrameDataset, collate

__all__ = [
    "ACTOR_CODES",
    "ActorWeightedSampler",
    "FrameDataset",
    "FrameLoader",
    "actor_sample_weights",
    "collate",
    "expected_actor_share",
]

_TORCH_NAMES = {"FrameDataset", "ActorWeightedSampler", "collate"}


def __getattr__(name: str) -> Any:
    if name in _TORCH_NAMES:
        from collab.data import torch_data

        return getattr(torch_data, name)
    if name == "FrameLoader":
        from collab._core import FrameLoader

        return FrameLoader
    raise AttributeError(f"module 'collab.data' has no attribute {name!r}")
