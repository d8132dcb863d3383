"""Any LeRobot `PreTrainedPolicy` (ACT, diffusion, ...) as a collab `Policy`.

The observation is mapped to LeRobot's batch keys and run through the policy's own
pre/post-processor pipelines, the way ``lerobot-eval`` does it (``preprocessor`` ->
``policy.select_action`` -> ``postprocessor``):

- ``observation.images.<cam>``: ``Observation.images[<cam>]`` (uint8 HxWx3) as float
  [1, 3, H, W] in [0, 1] (``cameras`` maps other names; ``observation.image``, a single
  camera, takes "main" or the only camera);
- ``observation.state``: ``Observation.state`` (the 4-d proprio or the 39-d full state: the
  environment's ``state`` mode must give the size the policy was built for);
- ``observation.environment_state``: ``Observation.sim_state`` (privileged: the full
  MetaWorld observation), only for a policy that declares that input;
- ``task``: the instruction.

Normalisation is LeRobot's: built from a dataset's ``meta/stats.json`` by
`make_pre_post_processors` for a new policy, or loaded with the policy from a folder written by
``save_pretrained`` / ``lerobot-train`` (``policy_preprocessor.json`` + stats safetensors).

``act`` returns one action (float32, shape (action_dim,)), clipped to [-1, 1] (MetaWorld's
action box; ``clip=False`` leaves it as the policy gave it). LeRobot's policies keep their own
action queue (chunks of ``n_action_steps``): ``reset`` clears it, and so does a gap in
``Observation.step`` (an expert acted in between, so the rest of the chunk is stale: the policy
re-plans from what it sees, as the runner does with chunks). ``reset(seed=...)`` seeds torch's
global RNG (a stochastic policy, e.g. diffusion, is then deterministic per episode).

>>> p = build("act", dataset="data/mt10")                       # doctest: +SKIP  (random init)
>>> p.save_pretrained("ckpt/act"); q = load_policy("ckpt/act")  # doctest: +SKIP
>>> POLICIES.make("lerobot-act", dataset="data/mt10")           # doctest: +SKIP
>>> POLICIES.make("lerobot-act", path="outputs/train/checkpoints/last")  # doctest: +SKIP

torch and lerobot are imported when a policy is built, not when this module is.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..envs.spec import ACTION_DIM, STATE_MODES
from ..types import Observation
from .base import Policy

OBS_IMAGES = "observation.images"
OBS_IMAGE = "observation.image"
OBS_STATE = "observation.state"
OBS_ENV_STATE = "observation.environment_state"
PREPROCESSOR = "policy_preprocessor.json"
POSTPROCESSOR = "policy_postprocessor.json"

#: Small configs that train and act on a CPU (random init: no pretrained backbone weights).
SMALL_CONFIGS: dict[str, dict[str, Any]] = {
    "act": dict(
        dim_model=64,
        dim_feedforward=128,
        n_heads=2,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
        chunk_size=10,
        n_action_steps=10,
        pretrained_backbone_weights=None,
    ),
    "diffusion": dict(
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
        drop_n_last_frames=7,
        down_dims=(32, 64),
        diffusion_step_embed_dim=32,
        spatial_softmax_num_keypoints=16,
        num_train_timesteps=20,
        num_inference_steps=4,
        pretrained_backbone_weights=None,
        use_group_norm=True,
    ),
}
STATE_SIZES = {n: mode for mode, n in STATE_MODES.items()}  # 4 -> "proprio", 39 -> "full"


class LeRobotAdapterError(ValueError):
    """A LeRobot policy that cannot run on collab's observations / environment (or a folder
    that holds no such policy), with what is wrong."""


def _quiet_lerobot_imports() -> None:
    # Without system FFmpeg, LeRobot logs a long torchcodec traceback and falls back to PyAV.
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)


class LeRobotPolicy(Policy):
    """A LeRobot ``PreTrainedPolicy`` plus its pre/post-processors, as a collab `Policy`.

    ``cameras``: LeRobot image key -> collab camera name, for keys that are not
    ``observation.images.<camera>``. ``action_dim``: the environment's action size (checked
    against the policy's action feature now; None skips the check). ``clip``: clip actions to
    [-1, 1]. ``threads``: torch's intra-op thread count (None leaves it).
    """

    def __init__(
        self,
        policy,
        preprocessor,
        postprocessor,
        *,
        name: str | None = None,
        cameras: Mapping[str, str] | None = None,
        action_dim: int | None = ACTION_DIM,
        clip: bool = True,
        threads: int | None = None,
        source: str = "",
    ) -> None:
        import torch

        if threads is not None:
            torch.set_num_threads(int(threads))
        self.policy = policy.eval()
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self.config = policy.config
        self.clip = clip
        self.source = source
        self.name = name or f"lerobot-{self.config.type}@{Path(source).name if source else 'random'}"
        self._device = torch.device(str(getattr(self.config, "device", None) or "cpu"))
        self._last_step: int | None = None
        self._instruction = ""

        inputs = dict(self.config.input_features or {})
        outputs = dict(self.config.output_features or {})
        if "action" not in outputs:
            raise LeRobotAdapterError(f"{self.name}: the policy has no 'action' output feature ({sorted(outputs)})")
        self.action_size = int(np.prod(outputs["action"].shape))
        if action_dim is not None and self.action_size != action_dim:
            raise LeRobotAdapterError(
                f"{self.name}: the policy outputs {self.action_size}-d actions, the environment takes {action_dim}-d"
            )
        cameras = dict(cameras or {})
        self.image_keys: dict[str, str] = {}  # LeRobot key -> collab camera name ("" = the only one)
        self.image_shapes: dict[str, tuple[int, ...]] = {}
        self.state_size: int | None = None
        self.env_state_size: int | None = None
        for key, ft in inputs.items():
            kind = getattr(ft.type, "name", str(ft.type))
            if kind == "VISUAL":
                if key in cameras:
                    cam = cameras[key]
                elif key.startswith(OBS_IMAGES + "."):
                    cam = key[len(OBS_IMAGES) + 1 :]
                elif key == OBS_IMAGE:
                    cam = ""
                else:
                    raise LeRobotAdapterError(f"{self.name}: image input {key!r}: name its camera with cameras=")
                self.image_keys[key] = cam
                self.image_shapes[key] = tuple(int(s) for s in ft.shape)
            elif key == OBS_STATE:
                self.state_size = int(np.prod(ft.shape))
            elif key == OBS_ENV_STATE:
                self.env_state_size = int(np.prod(ft.shape))
            else:
                raise LeRobotAdapterError(
                    f"{self.name}: input feature {key!r} ({kind}) has no counterpart in a collab Observation "
                    f"(known: {OBS_IMAGES}.<camera>, {OBS_IMAGE}, {OBS_STATE}, {OBS_ENV_STATE})"
                )

    # ------------------------------------------------------------------ what it needs
    def env_overrides(self) -> dict[str, Any]:
        """`collab.runner.EnvConfig` fields this policy needs: the camera on at its image size,
        the state mode of its state size."""
        out: dict[str, Any] = {"render": bool(self.image_keys)}
        if self.image_shapes:
            _, h, w = next(iter(self.image_shapes.values()))
            out["image_size"] = h if h == w else (w, h)
        if self.state_size in STATE_SIZES:
            out["state"] = STATE_SIZES[self.state_size]
        return out

    # ------------------------------------------------------------------ Policy
    def reset(self, *, seed: int | None = None, task: str = "", instruction: str = "") -> None:
        import torch

        if seed is not None:
            torch.manual_seed(int(seed) & 0xFFFF_FFFF_FFFF_FFFF)
        self.policy.reset()
        self.preprocessor.reset()
        self.postprocessor.reset()
        self._last_step = None
        self._instruction = instruction

    def batch(self, observation: Observation) -> dict[str, Any]:
        """The observation as LeRobot's (unnormalised) batch: images float [1, 3, H, W] in
        [0, 1], states float32 [1, D], ``task`` a one-string list."""
        import torch

        out: dict[str, Any] = {}
        for key, cam in self.image_keys.items():
            img = self._image(observation, key, cam)
            t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).unsqueeze(0)
            out[key] = t.to(torch.float32).div_(255.0)
        if self.state_size is not None:
            out[OBS_STATE] = self._vector(observation.state, self.state_size, OBS_STATE, "Observation.state")
        if self.env_state_size is not None:
            if observation.sim_state is None:
                raise LeRobotAdapterError(f"{self.name}: {OBS_ENV_STATE} needs Observation.sim_state, which is None")
            out[OBS_ENV_STATE] = self._vector(
                observation.sim_state, self.env_state_size, OBS_ENV_STATE, "Observation.sim_state"
            )
        out["task"] = [observation.instruction or self._instruction]
        return out

    def act(self, observation: Observation) -> np.ndarray:
        import torch

        step = int(observation.step)
        if self._last_step is not None and step != self._last_step + 1:
            self.policy.reset()  # someone else acted in between: the queued chunk is stale
        self._last_step = step
        batch = self.batch(observation)
        with torch.inference_mode():
            batch = self.preprocessor(batch)
            action = self.policy.select_action(batch)
            action = self.postprocessor(action)
        a = action.detach().to("cpu", torch.float32).numpy().reshape(-1)
        if a.shape != (self.action_size,):
            raise LeRobotAdapterError(f"{self.name}: select_action gave shape {tuple(action.shape)}")
        if self.clip:
            a = np.clip(a, -1.0, 1.0)
        return a.astype(np.float32, copy=False)

    def close(self) -> None:
        self.policy = self.preprocessor = self.postprocessor = None

    # ------------------------------------------------------------------ saving
    def save_pretrained(self, path: str | os.PathLike) -> Path:
        """Writes the policy (config.json + model.safetensors) and its processors to the folder
        ``path``, the layout ``lerobot-train`` writes; `load_policy` reads it back."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.policy.save_pretrained(path)
        self.preprocessor.save_pretrained(path)
        self.postprocessor.save_pretrained(path)
        return path

    # ------------------------------------------------------------------ helpers
    def _image(self, observation: Observation, key: str, cam: str) -> np.ndarray:
        images = observation.images or {}
        if not cam:
            cam = "main" if "main" in images else (next(iter(images)) if len(images) == 1 else "")
        if cam not in images:
            have = sorted(images) if images else "no images (is the camera on? render=True)"
            raise LeRobotAdapterError(f"{self.name}: input {key!r} needs camera {cam!r}; the observation has {have}")
        img = np.asarray(images[cam])
        c, h, w = self.image_shapes[key]
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise LeRobotAdapterError(
                f"{self.name}: camera {cam!r} gives {img.dtype} {img.shape}, expected uint8 HxWx3"
            )
        if img.shape[:2] != (h, w):
            raise LeRobotAdapterError(
                f"{self.name}: camera {cam!r} gives {img.shape[1]}x{img.shape[0]} images, the policy's {key!r} "
                f"is {w}x{h} (run the environment with image_size={h if h == w else (w, h)})"
            )
        return img

    def _vector(self, value, size: int, key: str, what: str):
        import torch

        v = np.asarray(value, dtype=np.float32).reshape(-1)
        if v.shape[0] != size:
            mode = STATE_SIZES.get(size)
            hint = f" (the environment's state={mode!r} gives {size})" if mode and key == OBS_STATE else ""
            raise LeRobotAdapterError(
                f"{self.name}: the policy's {key!r} has size {size}, {what} has {v.shape[0]}{hint}"
            )
        return torch.from_numpy(v.copy()).unsqueeze(0)


# ---------------------------------------------------------------------- building / loading
def _dataset_meta(dataset: str | os.PathLike, repo_id: str | None = None):
    _quiet_lerobot_imports()
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = Path(dataset).expanduser()
    if not (root / "meta" / "info.json").is_file():
        hint = " (a DIR@N version: `collab-data checkout` it to a folder first)" if "@" in str(dataset) else ""
        raise LeRobotAdapterError(f"dataset {str(dataset)!r} is not a LeRobot dataset folder (no meta/info.json){hint}")
    return LeRobotDatasetMetadata(repo_id or f"local/{root.name}", root=root)


def build(
    policy_type: str = "act",
    *,
    dataset: str | os.PathLike,
    device: str = "cpu",
    seed: int | None = 0,
    small: bool = True,
    repo_id: str | None = None,
    name: str | None = None,
    cameras: Mapping[str, str] | None = None,
    action_dim: int | None = ACTION_DIM,
    clip: bool = True,
    threads: int | None = None,
    **config: Any,
) -> LeRobotPolicy:
    """A new (random init) LeRobot policy of ``policy_type`` ("act", "diffusion", ...) whose
    features and normalisation come from the dataset folder ``dataset`` (its live tree, read
    with `LeRobotDatasetMetadata` -> `dataset_to_policy_features`, as `make_policy` does).
    ``small`` starts from `SMALL_CONFIGS`; ``config`` overrides any config field; ``seed``
    seeds the initialisation."""
    import torch

    _quiet_lerobot_imports()
    from lerobot.policies.factory import make_policy, make_policy_config, make_pre_post_processors

    meta = _dataset_meta(dataset, repo_id)
    kwargs = {**(SMALL_CONFIGS.get(policy_type, {}) if small else {}), **config}
    kwargs.setdefault("push_to_hub", False)
    try:
        cfg = make_policy_config(policy_type, device=device, **kwargs)
    except TypeError as e:
        raise LeRobotAdapterError(f"lerobot policy {policy_type!r}: bad config ({e})") from e
    if seed is not None:
        torch.manual_seed(int(seed))
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    return LeRobotPolicy(
        policy, pre, post, name=name, cameras=cameras, action_dim=action_dim, clip=clip, threads=threads,
        source=str(dataset),
    )


def pretrained_folder(path: str | os.PathLike) -> Path:
    """The folder holding config.json + model.safetensors: ``path`` itself, its
    ``pretrained_model/`` (a ``lerobot-train`` checkpoint), or ``checkpoints/last/pretrained_model``
    (a ``lerobot-train`` output directory). Local folders only: nothing is downloaded."""
    p = Path(path).expanduser()
    for cand in (p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"):
        if (cand / "config.json").is_file() and (cand / "model.safetensors").is_file():
            return cand
    if not p.exists():
        raise LeRobotAdapterError(f"LeRobot policy folder {str(p)!r} does not exist (only local folders are read)")
    raise LeRobotAdapterError(
        f"{str(p)!r} holds no LeRobot policy: no config.json + model.safetensors in it, in pretrained_model/ "
        f"or in checkpoints/last/pretrained_model/"
    )


def load_policy(
    path: str | os.PathLike,
    *,
    device: str | None = None,
    dataset: str | os.PathLike | None = None,
    name: str | None = None,
    cameras: Mapping[str, str] | None = None,
    action_dim: int | None = ACTION_DIM,
    clip: bool = True,
    threads: int | None = None,
    policy_type: str | None = None,
) -> LeRobotPolicy:
    """The LeRobot policy saved in the folder ``path`` (`save_pretrained`, ``lerobot-train``;
    see `pretrained_folder`), with the processors saved beside it. ``dataset``: renormalise
    with that dataset's stats instead (as ``lerobot-train`` does when it fine-tunes);
    required when the folder has no ``policy_preprocessor.json``. ``device``: where to run
    (default: the saved config's, or the CPU where this machine lacks it). ``policy_type``:
    refuse a folder holding another type."""
    _quiet_lerobot_imports()
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    folder = pretrained_folder(path)
    try:
        cfg = PreTrainedConfig.from_pretrained(str(folder))
    except Exception as e:  # draccus errors name the field
        raise LeRobotAdapterError(f"{str(folder)!r}: config.json is not a LeRobot policy config ({e})") from e
    if policy_type is not None and cfg.type != policy_type:
        raise LeRobotAdapterError(f"{str(folder)!r} holds a {cfg.type!r} policy, not {policy_type!r}")
    if device is not None:
        cfg.device = device
    else:  # the saved device if this machine has it (a GPU-trained checkpoint runs on a CPU too)
        import torch

        saved = str(cfg.device or "cpu")
        if (saved.startswith("cuda") and not torch.cuda.is_available()) or (
            saved == "mps" and not torch.backends.mps.is_available()
        ):
            cfg.device = "cpu"
    cfg.pretrained_path = folder
    policy = get_policy_class(cfg.type).from_pretrained(str(folder), config=cfg)
    policy.to(cfg.device)

    has_processors = (folder / PREPROCESSOR).is_file() and (folder / POSTPROCESSOR).is_file()
    if dataset is None and not has_processors:
        raise LeRobotAdapterError(
            f"{str(folder)!r} has no {PREPROCESSOR} / {POSTPROCESSOR}: give dataset=DIR to normalise with its stats"
        )
    if not has_processors:
        meta = _dataset_meta(dataset)
        pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    else:
        pre_over: dict[str, Any] = {"device_processor": {"device": str(cfg.device)}}
        post_over: dict[str, Any] = {}
        if dataset is not None:
            stats = _dataset_meta(dataset).stats
            feats = {**cfg.input_features, **cfg.output_features}
            norm_map = cfg.normalization_mapping
            pre_over["normalizer_processor"] = {"stats": stats, "features": feats, "norm_map": norm_map}
            outs = cfg.output_features
            post_over["unnormalizer_processor"] = {"stats": stats, "features": outs, "norm_map": norm_map}
        pre, post = make_pre_post_processors(
            cfg, pretrained_path=str(folder), preprocessor_overrides=pre_over, postprocessor_overrides=post_over
        )
    where = folder.resolve()
    label = where.parent.name if where.name == "pretrained_model" else where.name  # a train step: 000003
    return LeRobotPolicy(
        policy, pre, post, name=name or f"lerobot-{cfg.type}@{label}", cameras=cameras, action_dim=action_dim,
        clip=clip, threads=threads, source=str(folder),
    )


def make(policy_type: str = "act", *, dataset=None, path=None, **kwargs: Any) -> LeRobotPolicy:
    """The registry factory: ``path=DIR`` loads a saved policy (`load_policy`), else a new
    one is built from ``dataset=DIR`` (`build`)."""
    if path is not None:
        return load_policy(path, dataset=dataset, policy_type=policy_type, **kwargs)
    if dataset is None:
        raise LeRobotAdapterError(f"lerobot-{policy_type}: give dataset=DIR (a new policy) or path=DIR (a saved one)")
    return build(policy_type, dataset=dataset, **kwargs)


def make_act(*, dataset=None, path=None, **kwargs: Any) -> LeRobotPolicy:
    """``POLICIES.make("lerobot-act", dataset=DIR | path=DIR, ...)``: a LeRobot ACT policy."""
    return make("act", dataset=dataset, path=path, **kwargs)


def make_diffusion(*, dataset=None, path=None, **kwargs: Any) -> LeRobotPolicy:
    """``POLICIES.make("lerobot-diffusion", ...)``: a LeRobot diffusion policy (needs the
    ``diffusers`` package, which LeRobot imports for its noise schedulers)."""
    return make("diffusion", dataset=dataset, path=path, **kwargs)


__all__ = [
    "LeRobotAdapterError",
    "LeRobotPolicy",
    "SMALL_CONFIGS",
    "build",
    "load_policy",
    "make",
    "make_act",
    "make_diffusion",
    "pretrained_folder",
]
