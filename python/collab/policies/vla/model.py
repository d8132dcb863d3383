"""The VLA network: image encoder (FiLM-conditioned on the instruction) + optional proprio
state + instruction embedding -> trunk -> one of three action heads.

Everything here works on normalised values: `Normalizer` maps raw state/action to [-1, 1]
(min-max, discrete head) or z-scores (continuous and flow heads) with the dataset's stats,
and back. Images come in as uint8 ``[B, H, W, 3]`` / ``[B, T, H, W, 3]`` and are scaled to
[0, 1] (resized to ``image_size`` if they differ), then centred.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .config import VLAConfig

#: The stats features a model uses (the dataset's meta/stats.json keys).
STATE_KEY = "observation.state"
ACTION_KEY = "action"
EPS = 1e-6


# -- normalisation ------------------------------------------------------------------------
def _vec(stats: Mapping[str, Any], feature: str, key: str, dim: int) -> np.ndarray:
    try:
        v = np.asarray(stats[feature][key], dtype=np.float64).reshape(-1)
    except KeyError:
        raise ValueError(f"normalisation stats lack {feature!r}.{key!r}") from None
    if v.shape != (dim,):
        raise ValueError(f"normalisation stats {feature!r}.{key!r} have {v.size} values, the model expects {dim}")
    return v


def stats_subset(stats: Mapping[str, Any], config: VLAConfig) -> dict[str, dict[str, list[float]]]:
    """The mean/std/min/max of the state (when used) and the action, as plain lists, checked
    against the config's sizes: what ``normalization.json`` stores."""
    out: dict[str, dict[str, list[float]]] = {}
    feats = [(ACTION_KEY, config.action_dim)] + ([(STATE_KEY, config.state_dim)] if config.state_dim else [])
    for feat, dim in feats:
        out[feat] = {k: _vec(stats, feat, k, dim).tolist() for k in ("mean", "std", "min", "max")}
    return out


class Normalizer(nn.Module):
    """``norm(x) = (x - shift) / scale`` per feature. minmax: shift = (max+min)/2, scale =
    (max-min)/2 (so [min, max] -> [-1, 1]); zscore: shift = mean, scale = std. A constant
    dimension (scale 0) gets scale 1. Not saved with the weights (``normalization.json``)."""

    def __init__(self, stats: Mapping[str, Any], mode: str, features: list[tuple[str, int]]) -> None:
        super().__init__()
        self.mode = mode
        self.features = [f for f, _ in features]
        for feat, dim in features:
            if mode == "minmax":
                lo, hi = _vec(stats, feat, "min", dim), _vec(stats, feat, "max", dim)
                shift, scale = (hi + lo) / 2, (hi - lo) / 2
            elif mode == "zscore":
                shift, scale = _vec(stats, feat, "mean", dim), _vec(stats, feat, "std", dim)
            else:
                raise ValueError(f"unknown normalisation {mode!r} (minmax, zscore)")
            scale = np.where(scale > EPS, scale, 1.0)
            name = feat.replace(".", "_")
            self.register_buffer(f"{name}_shift", torch.tensor(shift, dtype=torch.float32), persistent=False)
            self.register_buffer(f"{name}_scale", torch.tensor(scale, dtype=torch.float32), persistent=False)

    def _p(self, feat: str) -> tuple[torch.Tensor, torch.Tensor]:
        name = feat.replace(".", "_")
        return getattr(self, f"{name}_shift"), getattr(self, f"{name}_scale")

    def norm(self, feat: str, x: torch.Tensor) -> torch.Tensor:
        shift, scale = self._p(feat)
        return (x - shift) / scale

    def unnorm(self, feat: str, x: torch.Tensor) -> torch.Tensor:
        shift, scale = self._p(feat)
        return x * scale + shift


# -- discrete bins (the paper's eq. 2) ------------------------------------------------------
def to_bins(x: torch.Tensor, bins: int) -> torch.Tensor:
    """Bin index in [0, bins) of normalised values in [-1, 1] (clipped): ``bins`` equal-width
    bins over [-1, 1]."""
    idx = torch.floor((x.clamp(-1.0, 1.0) + 1.0) * (bins / 2.0)).long()
    return idx.clamp_(0, bins - 1)


def from_bins(idx: torch.Tensor, bins: int) -> torch.Tensor:
    """The centre of bin ``idx`` in [-1, 1]: ``-1 + (idx + 0.5) * 2 / bins`` (eq. 2); the
    error of ``from_bins(to_bins(x))`` is at most half a bin width, ``1 / bins``."""
    return -1.0 + (idx.float() + 0.5) * (2.0 / bins)


# -- encoder ------------------------------------------------------------------------------
def _groups(groups: int, c: int) -> int:
    g = max(1, min(groups, c))
    while c % g:
        g -= 1
    return g


class FiLMCNN(nn.Module):
    """``len(widths)`` blocks: conv 3x3 stride 2 -> GroupNorm (or none) -> FiLM -> ReLU."""

    def __init__(self, widths: list[int], groups: int, norm: str = "group") -> None:
        super().__init__()
        chans = [3, *widths]
        self.convs = nn.ModuleList(
            nn.Conv2d(a, b, 3, stride=2, padding=1) for a, b in zip(chans[:-1], chans[1:], strict=True)
        )
        self.norms = nn.ModuleList(
            nn.GroupNorm(_groups(groups, c), c) if norm == "group" else nn.Identity() for c in widths
        )
        self.film_dims = list(widths)

    def forward(self, x: torch.Tensor, films: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        for conv, norm, (g, b) in zip(self.convs, self.norms, films, strict=True):
            x = F.relu(norm(conv(x)) * g[:, :, None, None] + b[:, :, None, None])
        return x


class FiLMResNet18(nn.Module):
    """torchvision ResNet-18, random init, GroupNorm, FiLM after each of the 4 stages."""

    def __init__(self, groups: int) -> None:
        super().__init__()
        from torchvision.models import resnet18

        r = resnet18(weights=None, norm_layer=lambda c: nn.GroupNorm(_groups(groups, c), c))
        self.stem = nn.Sequential(r.conv1, r.bn1, r.relu, r.maxpool)
        self.stages = nn.ModuleList([r.layer1, r.layer2, r.layer3, r.layer4])
        self.film_dims = [64, 128, 256, 512]

    def forward(self, x: torch.Tensor, films: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        x = self.stem(x)
        for stage, (g, b) in zip(self.stages, films, strict=True):
            x = stage(x) * g[:, :, None, None] + b[:, :, None, None]
        return x


def mlp(d_in: int, hidden: int, d_out: int, layers: int, dropout: float = 0.0) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = d_in
    for _ in range(max(0, layers - 1)):
        mods += [nn.Linear(d, hidden), nn.GELU()]
        if dropout:
            mods.append(nn.Dropout(dropout))
        d = hidden
    mods.append(nn.Linear(d, d_out))
    return nn.Sequential(*mods)


def _time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half, 1))
    a = t[:, None] * freqs[None] * 2 * math.pi
    return torch.cat([a.sin(), a.cos()], dim=-1)


# -- the model ----------------------------------------------------------------------------
class VLAModel(nn.Module):
    """``forward``-free: `loss(batch)` for training, `predict(...)` for acting.

    The instruction embeddings of ``config.tasks`` are a saved buffer (``task_embeddings``),
    so a checkpoint acts on its training tasks without loading the sentence encoder; other
    instructions are embedded (and cached) on first use.
    """

    def __init__(self, config: VLAConfig, stats: Mapping[str, Any], *, embed_tasks: bool = True) -> None:
        super().__init__()
        self.config = c = config
        #: the stats used (``normalization.json``): mean/std/min/max of the action and state.
        self.stats = stats_subset(stats, c)
        feats = [("action", c.action_dim)] + ([(STATE_KEY, c.state_dim)] if c.state_dim else [])
        self.normalizer = Normalizer(stats, c.normalization, feats)
        e = c.encoder
        self.image_encoder = (
            FiLMResNet18(e.groups) if e.kind == "resnet18" else FiLMCNN(list(e.widths), e.groups, e.norm)
        )
        dims = self.image_encoder.film_dims
        self.film_dims = dims
        self.film = nn.Linear(c.text_dim, 2 * sum(dims))
        nn.init.zeros_(self.film.weight)  # starts as the identity: gamma 1, beta 0
        nn.init.zeros_(self.film.bias)
        pool = e.pool
        self.pool = nn.AdaptiveAvgPool2d(pool)
        self.image_proj = nn.Linear(dims[-1] * pool * pool, e.out_dim)
        self.text_proj = nn.Linear(c.text_dim, c.d_model)
        self.state_proj = nn.Linear(c.state_dim, c.d_model) if c.state_dim else None
        d_in = c.history * e.out_dim + c.d_model * (2 if c.state_dim else 1)
        self.trunk = nn.Sequential(nn.Linear(d_in, c.d_model), nn.GELU(), nn.Linear(c.d_model, c.d_model), nn.GELU())
        h = c.head
        n_act = h.chunk * c.action_dim
        if h.kind == "discrete":
            self.head = mlp(c.d_model, h.hidden, n_act * h.bins, h.layers, c.dropout)
        elif h.kind == "continuous":
            self.head = mlp(c.d_model, h.hidden, n_act, h.layers, c.dropout)
        else:
            self.head = mlp(c.d_model + n_act + h.time_dim, h.hidden, n_act, max(h.layers, 2), c.dropout)
        emb = np.zeros((len(c.tasks), c.text_dim), dtype=np.float32)
        if embed_tasks and c.tasks:
            from .text import embed_instructions

            emb = embed_instructions(list(c.tasks))
        self.register_buffer("task_embeddings", torch.from_numpy(np.array(emb)))

    # inputs ----------------------------------------------------------------------------
    def images_to_float(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` or ``[B, T, H, W, 3]`` -> float ``[B, T, 3, S, S]`` in [0, 1]
        (``S`` = ``image_size``; resized when different)."""
        if images.dim() == 4:
            images = images[:, None]
        if images.dim() != 5 or images.shape[-1] != 3:
            raise ValueError(f"images must be [B, H, W, 3] or [B, T, H, W, 3] uint8, got {tuple(images.shape)}")
        b, t = images.shape[:2]
        if t != self.config.history:
            raise ValueError(f"images have {t} frames per sample, the model's history is {self.config.history}")
        x = images.permute(0, 1, 4, 2, 3).float()
        if images.dtype == torch.uint8:
            x = x / 255.0
        s = self.config.image_size
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x.flatten(0, 1), size=(s, s), mode="bilinear", antialias=True, align_corners=False)
            x = x.view(b, t, 3, s, s)
        return x

    def text_embeddings(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """[B, text_dim] from ``instruction_embedding``, ``task_index`` (rows of
        ``config.tasks``) or ``task`` / ``instruction`` strings."""
        if "instruction_embedding" in batch:
            return torch.as_tensor(batch["instruction_embedding"], dtype=torch.float32)
        if "task_index" in batch:
            idx = torch.as_tensor(batch["task_index"]).long().reshape(-1)
            n = self.task_embeddings.shape[0]
            if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= n):
                raise ValueError(f"task_index out of range: the model knows {n} tasks (config.tasks)")
            return self.task_embeddings[idx]
        for key in ("task", "instruction"):
            if key in batch:
                return self.embed_strings(list(batch[key]))
        raise ValueError("a batch needs one of task_index, task / instruction strings, instruction_embedding")

    def embed_strings(self, texts: list[str]) -> torch.Tensor:
        known = {t: i for i, t in enumerate(self.config.tasks)}
        if all(t in known for t in texts):
            return self.task_embeddings[torch.tensor([known[t] for t in texts], dtype=torch.long)]
        from .text import embed_instructions

        return torch.from_numpy(embed_instructions(texts))

    # trunk -----------------------------------------------------------------------------
    def features(self, images: torch.Tensor, state: torch.Tensor | None, text: torch.Tensor) -> torch.Tensor:
        """images float [B, T, 3, S, S] in [0, 1]; state normalised [B, S] (or None); text
        [B, text_dim] -> [B, d_model]."""
        b, t = images.shape[:2]
        g_b = self.film(text)
        films, off = [], 0
        for d in self.film_dims:
            g, bb = g_b[:, off : off + d], g_b[:, off + d : off + 2 * d]
            off += 2 * d
            films.append((1.0 + g.repeat_interleave(t, 0), bb.repeat_interleave(t, 0)))
        x = self.image_encoder(images.flatten(0, 1) - 0.5, films)
        x = F.relu(self.image_proj(self.pool(x).flatten(1))).view(b, -1)
        parts = [x, self.text_proj(text)]
        if self.state_proj is not None:
            if state is None:
                raise ValueError(f"the model takes a {self.config.state_dim}-d state")
            parts.append(self.state_proj(state))
        return self.trunk(torch.cat(parts, dim=-1))

    def _state(self, state: Any) -> torch.Tensor | None:
        if not self.config.state_dim:
            return None
        s = torch.as_tensor(state, dtype=torch.float32)
        if s.dim() == 3:  # [B, T, S]: the current (last) one
            s = s[:, -1]
        if s.dim() != 2 or s.shape[-1] != self.config.state_dim:
            raise ValueError(
                f"observation.state has shape {tuple(s.shape)}, the model expects [B, {self.config.state_dim}]"
            )
        return self.normalizer.norm(STATE_KEY, s)

    # training --------------------------------------------------------------------------
    def loss(self, batch: Mapping[str, Any], images: torch.Tensor | None = None, generator=None) -> torch.Tensor:
        """Mean loss over the batch's non-padded actions (see `collab.policies.vla.train`
        for the batch contract). ``images``: already preprocessed float images (augmented)."""
        c = self.config
        if images is None:
            images = self.images_to_float(torch.as_tensor(batch[c.image_key]))
        act = torch.as_tensor(batch["action"], dtype=torch.float32)
        if act.dim() == 2:
            act = act[:, None]
        b = act.shape[0]
        if act.shape[1:] != (c.head.chunk, c.action_dim):
            raise ValueError(
                f"action has shape {tuple(act.shape)}, the model expects [B, {c.head.chunk}, {c.action_dim}]"
            )
        pad = batch.get("action_is_pad")
        mask = torch.ones(b, c.head.chunk) if pad is None else (~torch.as_tensor(pad).bool().view(b, -1)).float()
        target = self.normalizer.norm(ACTION_KEY, act)
        h = self.features(images, self._state(batch.get(STATE_KEY)), self.text_embeddings(batch))
        n = mask.sum().clamp_min(1.0) * c.action_dim
        if c.head.kind == "discrete":
            bins = c.head.bins
            logits = self.head(h).view(b, c.head.chunk, c.action_dim, bins)
            ce = F.cross_entropy(logits.flatten(0, 2), to_bins(target, bins).flatten(), reduction="none")
            per = ce.view(b, c.head.chunk, c.action_dim)
        elif c.head.kind == "continuous":
            pred = self.head(h).view(b, c.head.chunk, c.action_dim)
            per = (pred - target).abs() if c.head.loss == "l1" else (pred - target) ** 2
        else:
            x1 = target
            x0 = torch.randn(x1.shape, generator=generator)
            t = torch.rand(b, generator=generator)
            xt = (1 - t)[:, None, None] * x0 + t[:, None, None] * x1
            v = self._velocity(h, xt, t)
            per = (v - (x1 - x0)) ** 2
        return (per * mask[:, :, None]).sum() / n

    def _velocity(self, h: torch.Tensor, xt: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        b = h.shape[0]
        inp = torch.cat([h, xt.reshape(b, -1), _time_embedding(t, self.config.head.time_dim)], dim=-1)
        return self.head(inp).view_as(xt)

    # acting ----------------------------------------------------------------------------
    @torch.inference_mode()
    def predict(self, images: Any, state: Any, text: torch.Tensor, generator=None) -> torch.Tensor:
        """Raw (unnormalised) action chunks [B, chunk, A] for uint8 images [B, (T,) H, W, 3],
        raw state [B, S] and text embeddings [B, text_dim]. Discrete: argmax bin -> centre;
        flow: ``flow_steps`` Euler steps from N(0, I) noise (from ``generator``).
        ``decode(encode(...))``."""
        return self.decode(self.encode(images, state, text), generator=generator)

    @torch.inference_mode()
    def encode(self, images: Any, state: Any, text: torch.Tensor) -> torch.Tensor:
        """The trunk's features [B, d_model] for raw inputs (as `predict` takes them)."""
        return self.features(self.images_to_float(torch.as_tensor(images)), self._state(state), text)

    @torch.inference_mode()
    def decode(self, h: torch.Tensor, generator=None) -> torch.Tensor:
        """Raw action chunks [B, chunk, A] from trunk features ``h`` (`encode`)."""
        c = self.config
        b, k, a = h.shape[0], c.head.chunk, c.action_dim
        if c.head.kind == "discrete":
            idx = self.head(h).view(b, k, a, c.head.bins).argmax(-1)
            out = from_bins(idx, c.head.bins)
        elif c.head.kind == "continuous":
            out = self.head(h).view(b, k, a)
        else:
            out = self._integrate(h, torch.randn((b, k, a), generator=generator))
        return self.normalizer.unnorm(ACTION_KEY, out)

    def _integrate(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        n = self.config.head.flow_steps
        for i in range(n):
            t = torch.full((h.shape[0],), i / n)
            x = x + self._velocity(h, x, t) / n
        return x

    @torch.inference_mode()
    def uncertainty(
        self,
        images: Any,
        state: Any,
        text: torch.Tensor,
        *,
        features: torch.Tensor | None = None,
        samples: int = 8,
        rows: int | None = None,
        generator=None,
    ) -> torch.Tensor:
        """How unsure the model is, per sample [B] (larger: less sure), over the first
        ``rows`` actions of the chunk (default: all of it); ``features``: `encode`'s output for
        these inputs, when already computed.

        - discrete: the mean normalised entropy (``H / log(bins)``, in [0, 1]) of the
          per-dimension bin distributions;
        - flow: the disagreement of ``samples`` chunks drawn from different noise (from
          ``generator``) in one batched integration over the same features: the mean, over
          dimensions and rows, of the standard deviation across samples of the raw actions
          clipped to [-1, 1] (what the runner would execute);
        - continuous: the same disagreement across ``samples`` test-time augmented views of
          the images (the training augmentations, `collab.policies.vla.train.augment`, drawn
          from ``generator``): the head is deterministic, so the views are what varies; it
          costs ``samples`` encoder passes (one batch).
        """
        c = self.config
        rows = c.head.chunk if rows is None else max(1, min(int(rows), c.head.chunk))
        k, a = c.head.chunk, c.action_dim
        if c.head.kind != "discrete" and samples < 2:
            raise ValueError(f"uncertainty of the {c.head.kind} head needs samples >= 2, got {samples}")
        if c.head.kind == "continuous":
            from .train import augment

            x = self.images_to_float(torch.as_tensor(images))
            b = x.shape[0]
            xk = augment(x.repeat_interleave(samples, 0), generator=generator)
            s = self._state(state)
            h = self.features(
                xk, None if s is None else s.repeat_interleave(samples, 0), text.repeat_interleave(samples, 0)
            )
            out = self.head(h).view(b, samples, k, a)
        else:
            h = features if features is not None else self.encode(images, state, text)
            b = h.shape[0]
            if c.head.kind == "discrete":
                logp = torch.log_softmax(self.head(h).view(b, k, a, c.head.bins)[:, :rows], dim=-1)
                ent = -(logp.exp() * logp).sum(-1) / math.log(c.head.bins)
                return ent.mean(dim=(1, 2))
            noise = torch.randn((b * samples, k, a), generator=generator)
            out = self._integrate(h.repeat_interleave(samples, 0), noise).view(b, samples, k, a)
        acts = self.normalizer.unnorm(ACTION_KEY, out).clamp(-1.0, 1.0)[:, :, :rows]
        return acts.std(dim=1, correction=0).mean(dim=(1, 2))


__all__ = ["ACTION_KEY", "STATE_KEY", "Normalizer", "VLAModel", "from_bins", "stats_subset", "to_bins"]
