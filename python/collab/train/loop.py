"""The training loop of ``collab train`` (imports torch).

Data: `collab._core.FrameLoader` on the pinned version (history and chunk from the model
config, one camera), batches read one step ahead on a background thread (the Rust decode
releases the GIL), so the step waits for data only when decoding is slower than the step.
Order: seeded per-epoch permutations of the selected frames (`EpochSampler`), a position
that the training state records. Every random draw of a step (augmentations, flow noise)
comes from one `torch.Generator` seeded from ``--seed``, whose state is saved too: a killed
and resumed run computes exactly what an uninterrupted one does (1 torch thread, same
machine), down to the bits of the final weights.
"""

from __future__ import annotations

import fcntl
import json
import sys
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from .config import TrainConfig, TrainError
from .lineage import commit_record, split_ref, versions
from .state import (
    STATE_FILE,
    fingerprint_sha256,
    load_state,
    remove_stale_temps,
    restore_rng,
    rng_states,
    save_state,
)

CHECKPOINT_DIR = "checkpoint"
LINEAGE_FORMAT = "collab.lineage.v1"


class EpochSampler:
    """Batches of positions in ``[0, n)``: epoch ``e`` is ``randperm(n)`` of a generator seeded
    with ``(seed, e)`` — or, with per-position ``weights`` (``--actor-weights``), ``n`` draws
    with replacement in proportion to them (Sirius-style); batches run on across epoch
    boundaries. ``position`` (epoch, offset) is all that a resume needs."""

    def __init__(self, n: int, seed: int, epoch: int = 0, offset: int = 0,
                 weights: torch.Tensor | None = None) -> None:
        self.n, self.seed, self.epoch, self.offset = n, seed, epoch, offset
        self.weights = weights
        self._perm: torch.Tensor | None = None

    def _permutation(self) -> torch.Tensor:
        if self._perm is None:
            g = torch.Generator().manual_seed((self.seed * 1_000_003 + self.epoch) & (2**63 - 1))
            if self.weights is None:
                self._perm = torch.randperm(self.n, generator=g)
            else:
                self._perm = torch.multinomial(self.weights, self.n, replacement=True, generator=g)
        return self._perm

    def next_batch(self, size: int) -> np.ndarray:
        out: list[torch.Tensor] = []
        need = size
        while need:
            perm = self._permutation()
            take = perm[self.offset : self.offset + need]
            out.append(take)
            need -= len(take)
            self.offset += len(take)
            if self.offset >= self.n:
                self.epoch, self.offset, self._perm = self.epoch + 1, 0, None
        return torch.cat(out).numpy()

    @property
    def position(self) -> dict[str, int]:
        return {"epoch": self.epoch, "offset": self.offset}


@dataclass
class TrainResult:
    checkpoint: Path
    lineage: dict[str, Any]
    resumed_from: int | None
    steps_run: int = 0
    intervals: list[dict[str, Any]] = field(default_factory=list)


def _err(prefix: str, e: Exception) -> TrainError:
    return TrainError(f"{prefix}: {e}")


def _open_dataset_info(ref: str) -> dict[str, Any]:
    from .. import _core

    try:
        return _core.dataset_info(ref)
    except _core.NoSuchVersionError as e:
        raise _err(f"--dataset {ref}", e) from None
    except _core.DatasetError as e:
        raise _err(f"--dataset {ref}", e) from None


def _camera(cfg: TrainConfig, info: dict[str, Any], wanted: str | None) -> tuple[str, list[int]]:
    cams = {k.split(".", 2)[2]: v["shape"] for k, v in info["features"].items()
            if k.startswith("observation.images.") and v.get("dtype") in ("image", "video")}
    if not cams:
        raise TrainError(f"--dataset {cfg.dataset}: the dataset has no camera (the VLA policies need images)")
    name = wanted or cfg.camera or ("main" if "main" in cams or len(cams) != 1 else next(iter(cams)))
    if name not in cams:
        raise TrainError(f"--camera {name!r}: the dataset's cameras are {', '.join(sorted(cams))}")
    return name, cams[name]


def _feature_dim(info: dict[str, Any], key: str) -> int:
    f = info["features"].get(key)
    if f is None:
        return 0
    return int(np.prod(f["shape"]))


def _vla_config(cfg: TrainConfig, info: dict[str, Any], tasks: list[str], init_config=None):
    from dataclasses import replace

    from ..policies.vla import make_config

    state_dim = _feature_dim(info, "observation.state") if cfg.state else 0
    action_dim = _feature_dim(info, "action")
    if init_config is not None:
        camera, _ = _camera(cfg, info, cfg.camera or init_config.camera)
        return replace(init_config, tasks=list(tasks), camera=camera, seed=cfg.seed)
    camera, shape = _camera(cfg, info, None)
    over = dict(cfg.model_overrides)
    if cfg.history is not None:
        over["history"] = cfg.history
    if cfg.chunk is not None:
        over["head_chunk"] = cfg.chunk
    image_size = cfg.image_size or (shape[0] if shape[0] == shape[1] else 64)
    base = dict(state_dim=state_dim, action_dim=action_dim, tasks=list(tasks), camera=camera,
                image_size=image_size, seed=cfg.seed)
    clash = sorted(set(over) & {"state_dim", "action_dim", "tasks", "camera", "seed"})
    if clash:
        raise TrainError(f"--model-arg {', '.join(clash)}: set by the dataset / --camera / --seed, not here")
    base.update(over)
    try:
        return make_config(cfg.model, **base)
    except (TypeError, ValueError) as e:
        raise _err("--model-arg", e) from None


def _lock(out: Path):
    out.mkdir(parents=True, exist_ok=True)
    f = open(out / ".lock", "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise TrainError(f"--out {out}: another collab train is running in this folder") from None
    return f


def _fingerprint_diff(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


class _Progress:
    def __init__(self, cfg: TrainConfig, start: int, stdout: TextIO) -> None:
        self.cfg, self.stdout = cfg, stdout
        self.bar = None
        if cfg.progress:
            from tqdm import tqdm

            self.bar = tqdm(total=cfg.steps, initial=start, unit="step", file=sys.stderr, dynamic_ncols=True,
                            desc=f"train {cfg.model or 'init'}")

    def json(self, obj: dict[str, Any]) -> None:
        if self.cfg.progress_json:
            self.stdout.write(json.dumps(obj) + "\n")
            self.stdout.flush()

    def step(self, loss: float) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{loss:.4f}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def train(cfg: TrainConfig, *, stdout: TextIO | None = None) -> TrainResult:
    """Runs (or resumes, or finishes) the training ``cfg`` describes; returns the final
    checkpoint. Raises `TrainError` for bad input."""
    from .. import _core
    from ..policies.vla import CheckpointError, load_checkpoint, make_optimizer, save_checkpoint, set_threads
    from ..policies.vla import build_model as _build_model
    from ..policies.vla.checkpoint import check_sizes
    from ..policies.vla.model import VLAModel
    from ..policies.vla.train import train_step

    stdout = stdout if stdout is not None else sys.stdout
    out = Path(cfg.out).resolve()
    if out.exists() and not out.is_dir():
        raise TrainError(f"--out {out}: not a folder")
    lock = _lock(out)
    try:
        set_threads(cfg.threads)
        remove_stale_temps(out)
        fp = cfg.fingerprint()
        try:
            state = load_state(out)
        except ValueError as e:
            raise _err(f"--out {out}", e) from None
        if state is not None:
            diff = _fingerprint_diff(state["fingerprint"], fp)
            if diff:
                raise TrainError(
                    f"--out {out} holds the training state of another run (it differs in "
                    f"{', '.join('--' + k.replace('_', '-') for k in diff)}): use another --out, or remove "
                    f"{out / STATE_FILE} to start over"
                )
            if state["step"] > cfg.steps:
                raise TrainError(f"--out {out} holds a run at step {state['step']}, beyond --steps {cfg.steps}")

        # -- the dataset, pinned: a resumed run reads the version its state recorded -------
        ds_dir, _ = split_ref(cfg.dataset)
        ref = cfg.dataset if state is None or state["dataset"]["version"] is None else (
            f"{ds_dir}@{state['dataset']['version']}")
        info = _open_dataset_info(ref)
        selection = cfg.selection

        # -- the model config (and the --init checkpoint) --------------------------------
        parent = None
        init_model = None
        probe_tasks: list[str]
        try:
            probe = _core.FrameLoader(ref, select=selection or None, cameras=[])
        except _core.NoSuchVersionError as e:
            raise _err(f"--dataset {ref}", e) from None
        except _core.DatasetError as e:
            if e.field == "select":
                raise TrainError(f"--select {' '.join(cfg.select or [])}: {e}") from None
            raise _err(f"--dataset {ref}", e) from None
        except ValueError as e:
            raise _err("--select", e) from None
        version = probe.version
        probe_tasks = probe.tasks
        stats = probe.stats()
        if stats is None:
            raise TrainError(f"--dataset {ref}: the version has no meta/stats.json (normalisation needs it)")
        if cfg.init is not None:
            try:
                init_model, init_cfg, _, init_lineage, init_sha = load_checkpoint(cfg.init)
                check_sizes(init_cfg, cfg.init,
                            state_dim=probe.state_dim if init_cfg.state_dim else None,
                            action_dim=probe.action_dim)
            except CheckpointError as e:
                raise _err("--init", e) from None
            if init_cfg.state_dim and not cfg.state:
                raise TrainError(f"--init {cfg.init}: the checkpoint takes a {init_cfg.state_dim}-d state; "
                                 "--no-state cannot drop it")
            if cfg.model is not None and cfg.model != init_cfg.policy_name:
                raise TrainError(f"--model {cfg.model}: the --init checkpoint is a {init_cfg.policy_name}")
            vcfg = _vla_config(cfg, info, probe_tasks, init_config=init_cfg)
            parent = {"path": str(Path(cfg.init).resolve()), "sha256": init_sha,
                      "steps": init_lineage.get("steps"), "dataset": init_lineage.get("dataset")}
        else:
            vcfg = _vla_config(cfg, info, probe_tasks)
        model_name = vcfg.policy_name
        del probe

        try:
            loader = _core.FrameLoader(ref, select=selection or None, history=vcfg.history - 1,
                                       chunk=vcfg.head.chunk, cameras=[vcfg.camera], threads=cfg.loader_threads)
        except (_core.DatasetError, ValueError) as e:  # the probe opened it: only a race gets here
            raise _err(f"--dataset {ref}", e) from None
        if loader.version != version:
            raise TrainError(f"--dataset {ref}: HEAD moved while opening it ({version} -> {loader.version}); rerun")
        n_frames = len(loader)
        positions = loader.indices()
        dataset_rec = {
            "dir": ds_dir if str(ds_dir).lower().startswith("s3://") else str(Path(ds_dir).absolute()),
            "ref": cfg.dataset,
            "version": version,
            "commit": commit_record(ds_dir, version),
            "frames_selected": n_frames,
            "frames_total": loader.total_frames,
            "tasks": probe_tasks,
        }

        # -- model, optimizer, generator: fresh, from --init, or from the state ------------
        gen = torch.Generator()
        if state is not None:
            model = VLAModel(vcfg, state["stats"], embed_tasks=False)
            model.load_state_dict(state["model"], strict=True)
            if model.config.to_dict() != state["vla_config"]:
                raise TrainError(f"--out {out}: the state's model config differs from this run's")
        else:
            model = _build_model(vcfg, stats, seed=cfg.seed)
            if init_model is not None:
                weights = {k: v for k, v in init_model.state_dict().items() if k != "task_embeddings"}
                missing, unexpected = model.load_state_dict(weights, strict=False)
                if unexpected or set(missing) - {"task_embeddings"}:
                    raise TrainError(f"--init {cfg.init}: weights do not fit ({missing}, {unexpected})")
            gen.manual_seed(cfg.seed)
        set_threads(cfg.threads)  # build_model sets the default count
        opt = make_optimizer(model, lr=cfg.lr, weight_decay=cfg.weight_decay)
        start = 0
        loss_curve: list[dict[str, Any]] = []
        interval = {"sum": 0.0, "count": 0, "wait_s": 0.0, "time_s": 0.0}
        wall_before = 0.0
        sessions: list[int] = []
        weights = None
        if cfg.actor_weight_map:
            from ..data.weights import actor_sample_weights

            try:
                weights = torch.from_numpy(actor_sample_weights(loader.actors(), cfg.actor_weight_map))
            except ValueError as e:
                raise TrainError(f"--actor-weights: {e}") from None
        sampler = EpochSampler(n_frames, cfg.seed, weights=weights)
        if state is not None:
            opt.load_state_dict(state["optimizer"])
            restore_rng(state["rng"], gen)
            start = int(state["step"])
            sampler = EpochSampler(n_frames, cfg.seed, weights=weights, **state["sampler"])
            loss_curve = list(state["loss_curve"])
            interval = dict(state["interval"])
            wall_before = float(state["wall_time_s"])
            sessions = list(state["sessions"])
            if parent is not None and (state["parent"] or {}).get("sha256") != parent["sha256"]:
                raise TrainError(f"--init {cfg.init}: the checkpoint changed since this run started "
                                 f"(sha256 {parent['sha256']}, the state's run began from "
                                 f"{(state['parent'] or {}).get('sha256')})")
            parent = state["parent"]
            stats_used = state["stats"]
        else:
            stats_used = model.stats
        sessions.append(start)

        def snapshot(step: int, sampler_pos: dict[str, int], wall: float) -> dict[str, Any]:
            return {
                "fingerprint": fp, "fingerprint_sha256": fingerprint_sha256(fp), "step": step,
                "model": model.state_dict(), "optimizer": opt.state_dict(), "vla_config": vcfg.to_dict(),
                "stats": stats_used, "dataset": dataset_rec, "parent": parent, "rng": rng_states(gen),
                "sampler": dict(sampler_pos), "loss_curve": loss_curve, "interval": dict(interval),
                "wall_time_s": wall, "sessions": sessions,
            }

        progress = _Progress(cfg, start, stdout)
        progress.json({"event": "start", "step": start, "steps": cfg.steps, "resumed": state is not None,
                       "model": model_name, "dataset": dataset_rec["dir"], "version": version,
                       "frames": n_frames})
        t_session = time.perf_counter()
        steps_run = 0
        perf = {"time_s": 0.0, "wait_s": 0.0}  # this session's steps (state saves excluded)
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="collab-train-data")
        try:
            pending: deque[tuple[Future, dict[str, int]]] = deque()

            def submit() -> None:
                idx = positions[sampler.next_batch(cfg.batch)]
                pending.append((pool.submit(loader.batch, idx), sampler.position))

            for _ in range(min(2, cfg.steps - start)):
                submit()
            step = start
            while step < cfg.steps:
                t0 = time.perf_counter()
                fut, pos = pending.popleft()
                raw = fut.result()
                t1 = time.perf_counter()
                if step + len(pending) + 1 < cfg.steps:
                    submit()
                batch = {k: torch.from_numpy(v) for k, v in raw.items()}
                for group in opt.param_groups:
                    group["lr"] = cfg.lr_at(step)
                loss = train_step(model, batch, opt, augmentation=cfg.augment, generator=gen)
                if not np.isfinite(loss):
                    raise TrainError(f"the loss is {loss} at step {step + 1} (try a lower --lr)")
                step += 1
                steps_run += 1
                t2 = time.perf_counter()
                interval["sum"] += loss
                interval["count"] += 1
                interval["wait_s"] += t1 - t0
                interval["time_s"] += t2 - t0
                perf["wait_s"] += t1 - t0
                perf["time_s"] += t2 - t0
                progress.step(loss)
                if step % cfg.log_every == 0 or step == cfg.steps:
                    point = {"step": step, "loss": interval["sum"] / interval["count"]}
                    loss_curve.append(point)
                    rate = interval["count"] * cfg.batch / max(interval["time_s"], 1e-9)
                    share = interval["wait_s"] / max(interval["time_s"], 1e-9)
                    progress.json({"event": "progress", **point, "steps": cfg.steps,
                                   "samples_per_s": rate, "data_wait_share": share,
                                   "elapsed_s": wall_before + time.perf_counter() - t_session})
                    interval = {"sum": 0.0, "count": 0, "wait_s": 0.0, "time_s": 0.0}
                if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                    save_state(out, snapshot(step, pos, wall_before + time.perf_counter() - t_session))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            progress.close()
        wall = wall_before + time.perf_counter() - t_session

        lineage = {
            "format": LINEAGE_FORMAT,
            "model": model_name,
            "dataset": dataset_rec,
            "selection": selection,
            "actor_weights": cfg.actor_weight_map,
            "parent": parent,
            "steps": cfg.steps,
            "batch": cfg.batch,
            "seed": cfg.seed,
            "optimizer": {"kind": "adamw", "lr": cfg.lr, "lr_schedule": cfg.lr_schedule,
                          "warmup_steps": cfg.warmup_steps, "weight_decay": cfg.weight_decay, "grad_clip": 1.0},
            "augment": cfg.augment,
            "normalization": vcfg.normalization,
            "loss_curve": loss_curve,
            "log_every": cfg.log_every,
            "wall_time_s": wall,
            "sessions": sessions,
            "throughput": {  # of the last session's steps (a resumed run's: those after the resume)
                "steps": steps_run,
                "samples_per_s": steps_run * cfg.batch / perf["time_s"] if perf["time_s"] else None,
                "data_wait_share": perf["wait_s"] / perf["time_s"] if perf["time_s"] else None,
            },
            "threads": cfg.threads,
            "config": cfg.to_dict(),
            "versions": versions(),
        }
        ckpt = save_checkpoint(out / CHECKPOINT_DIR, model, stats=stats_used, lineage=lineage, overwrite=True)
        from ..policies.vla.checkpoint import sha256_file

        sha = sha256_file(ckpt / "model.safetensors")
        progress.json({"event": "done", "step": cfg.steps, "checkpoint": str(ckpt), "sha256": sha,
                       "wall_time_s": wall, "loss": loss_curve[-1]["loss"] if loss_curve else None,
                       **{k: v for k, v in lineage["throughput"].items() if k != "steps"}})
        return TrainResult(ckpt, lineage, resumed_from=start if state is not None else None, steps_run=steps_run)
    finally:
        lock.close()


__all__ = ["CHECKPOINT_DIR", "LINEAGE_FORMAT", "EpochSampler", "TrainResult", "train"]
