"""One training step and the paper's image augmentations.

Batch contract (`train_step`, `VLAModel.loss`): a dict of tensors or numpy arrays, B samples,
values raw (the model normalises them with its stats):

``observation.images.<camera>``  uint8 ``[B, H, W, 3]`` or ``[B, T, H, W, 3]`` with
                                 ``T = config.history`` (oldest first; LeRobot's padding:
                                 frames before an episode's start repeat its first frame).
                                 Resized to ``config.image_size`` when different.
``observation.state``            float32 ``[B, S]`` (or ``[B, T, S]``: the last is used);
                                 omitted when ``config.state_dim == 0``.
``action``                       float32 ``[B, chunk, A]`` (``[B, A]`` when chunk is 1):
                                 the actions at t .. t+chunk-1.
``action_is_pad``                bool ``[B, chunk]`` (optional): true past the episode's end;
                                 those actions count for nothing in the loss.
instruction, one of              ``task_index`` int64 ``[B]`` (rows of ``config.tasks``, the
                                 dataset's tasks.parquet order), ``task`` / ``instruction``
                                 (list of B strings), ``instruction_embedding`` float ``[B, 384]``.

Other keys are ignored.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F

from .model import VLAModel

#: Torch threads when nothing says otherwise: on this loaded 2-core machine one thread was
#: faster than two for these small models (see `set_threads`); ``COLLAB_TORCH_THREADS`` overrides.
DEFAULT_THREADS = 1


def set_threads(n: int | None = None) -> int:
    """Sets torch's intra-op threads to ``n`` (default: ``$COLLAB_TORCH_THREADS`` or
    `DEFAULT_THREADS`) and returns it."""
    if n is None:
        n = int(os.environ.get("COLLAB_TORCH_THREADS", DEFAULT_THREADS))
    n = max(1, int(n))
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n


def augment(
    images: torch.Tensor,
    *,
    generator: torch.Generator | None = None,
    crop_area: float = 0.9,
    brightness: float = 0.2,
    contrast: tuple[float, float] = (0.8, 1.2),
    saturation: tuple[float, float] = (0.8, 1.2),
    hue: float = 0.05,
) -> torch.Tensor:
    """The paper's augmentations on float images ``[B, T, 3, H, W]`` in [0, 1], drawn per
    sample (the T frames of a sample share them), batched (no per-image Python loop):

    - random resized crop of ``crop_area`` of the area (square, uniform position), resized
      back to H x W (bilinear);
    - brightness x U(1 - 0.2, 1 + 0.2); contrast U(0.8, 1.2) (blend with the mean grey, as
      torchvision); saturation U(0.8, 1.2) (blend with the greyscale image); hue shift
      U(-0.05, 0.05) of a turn, as a rotation of the chroma plane in YIQ (torchvision's
      HSV shift differs slightly for saturated colours). Clamped to [0, 1] after each.

    Same parameters as ``torchvision.transforms.v2.RandomResizedCrop(scale=(0.9, 0.9),
    ratio=(1, 1))`` + ``ColorJitter(0.2, (0.8, 1.2), (0.8, 1.2), 0.05)``, which draw one set
    per call (per batch) rather than per sample.
    """
    b, t, c, h, w = images.shape
    g = generator

    def u(lo: float, hi: float) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(b, generator=g)

    x = images
    side = math.sqrt(crop_area)
    if side < 1.0:
        # affine_grid maps the output to [cx - side, cx + side] in normalised coordinates.
        cx, cy = u(-(1 - side), 1 - side), u(-(1 - side), 1 - side)
        theta = torch.zeros(b, 2, 3)
        theta[:, 0, 0] = side
        theta[:, 1, 1] = side
        theta[:, 0, 2] = cx
        theta[:, 1, 2] = cy
        theta = theta.repeat_interleave(t, 0)
        flat = x.reshape(b * t, c, h, w)
        grid = F.affine_grid(theta, [b * t, c, h, w], align_corners=False)
        x = F.grid_sample(flat, grid, mode="bilinear", padding_mode="border", align_corners=False).view(b, t, c, h, w)

    def per(v: torch.Tensor) -> torch.Tensor:
        return v[:, None, None, None, None]

    def grey(z: torch.Tensor) -> torch.Tensor:
        return (0.299 * z[:, :, 0] + 0.587 * z[:, :, 1] + 0.114 * z[:, :, 2])[:, :, None]

    if brightness:
        x = (x * per(u(1 - brightness, 1 + brightness))).clamp(0, 1)
    if contrast != (1.0, 1.0):
        m = grey(x).mean(dim=(1, 2, 3, 4), keepdim=True)
        f = per(u(*contrast))
        x = (f * x + (1 - f) * m).clamp(0, 1)
    if saturation != (1.0, 1.0):
        f = per(u(*saturation))
        x = (f * x + (1 - f) * grey(x)).clamp(0, 1)
    if hue:
        ang = u(-hue, hue) * 2 * math.pi
        cos, sin = ang.cos(), ang.sin()
        yiq = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
        rgb = torch.linalg.inv(yiq)
        rot = torch.zeros(b, 3, 3)
        rot[:, 0, 0] = 1
        rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
        m = rgb @ rot @ yiq  # [b, 3, 3]
        x = torch.einsum("bij,btjhw->btihw", m, x).clamp(0, 1)
    return x


def train_step(
    model: VLAModel,
    batch: Mapping[str, Any],
    optimizer: torch.optim.Optimizer,
    *,
    augmentation: bool = True,
    generator: torch.Generator | None = None,
    grad_clip: float | None = 1.0,
) -> float:
    """One optimizer step on ``batch`` (the contract is this module's docstring); returns the
    loss before the step. ``generator`` drives the augmentations and the flow head's noise
    and times (seed it for reproducible runs)."""
    model.train()
    images = model.images_to_float(torch.as_tensor(batch[model.config.image_key]))
    if augmentation:
        images = augment(images, generator=generator)
    loss = model.loss(batch, images=images, generator=generator)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip:
        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    optimizer.step()
    return float(loss.detach())


def make_optimizer(model: VLAModel, lr: float = 3e-4, weight_decay: float = 1e-4) -> torch.optim.Optimizer:
    """AdamW over the trainable parameters (the sentence encoder is not part of the model)."""
    return torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr, weight_decay=weight_decay)


__all__ = ["DEFAULT_THREADS", "augment", "make_optimizer", "set_threads", "train_step"]
