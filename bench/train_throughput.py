"""Training throughput: one small VLA head fed by collab's FrameLoader vs by LeRobotDataset + torch DataLoader.

    PYTHONPATH=python .venv/bin/python bench/train_throughput.py [--episodes 20] [--frames 200] [--steps 40]
        [--batch 64] [--lerobot-workers 0 2] [--out bench/out/train_throughput] [--json PATH]

The dataset: real MetaWorld 64x64 frames from the paper's camera (bench/ingest_vs_lerobot.py's
episodes: 39-d state, 4-d action, 10 tasks), recorded with `collab.record.Recorder` and
ingested with `collab-data ingest`. Both arms read that same dataset folder.

The model: `vla-continuous` (collab.policies.vla: FiLM CNN, frozen MiniLM instruction
embeddings, 39-d state, 8-step action chunks, augmentations on), one torch thread (the
project's default), the same initial weights and a fresh AdamW for each arm; each step is
`collab.policies.vla.train_step` on a batch of --batch random frames with their action chunk
(LeRobot's padding past an episode's end, `action_is_pad` masking the loss).

  ours   what `collab train` does (python/collab/train/loop.py): `collab._core.FrameLoader`
         (chunk 8, one camera, decode threads on all cores), seeded per-epoch permutations,
         the next batch read on a background thread while the step runs.
  peer   `LeRobotDataset(root=..., delta_timestamps={"action": 8 steps})` + `torch.utils.data.
         DataLoader(shuffle=True, batch_size=B, num_workers=W)` (LeRobot's own training
         path), for each W of --lerobot-workers (persistent workers); its images arrive as
         float CHW and are permuted to HWC for the model (a view). The best W counts.

Each arm runs --warmup untimed steps (workers started, caches warm), then --steps timed ones:
samples/s = steps x batch / wall time, and the share of that time spent waiting for data.
Writes --json PATH (bench/run reads it).
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import shutil
import subprocess
import sys
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
warnings.filterwarnings("ignore", message="Cannot enable progress bars")

CHUNK = 8
FPS = 80.0  # ingest_vs_lerobot's recordings


def make_dataset(out: Path, episodes: int, frames: int, collab_data: Path) -> Path:
    from ingest_vs_lerobot import make_episodes, write_recording

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    rec = out / "train.mcap"
    write_recording(rec, make_episodes(episodes, frames, "metaworld"))
    ds = out / "ds"
    p = subprocess.run([str(collab_data), "ingest", str(rec), "--dataset", str(ds), "--json"],
                       capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"collab-data ingest failed:\n{p.stderr}")
    rec.unlink()
    return ds


def run_steps(model, opt, next_batch, warmup: int, steps: int) -> dict:
    """warmup + steps calls of train_step on next_batch(); times the last `steps`."""
    import torch

    from collab.policies.vla import train_step

    gen = torch.Generator().manual_seed(0)
    wait = 0.0
    losses = []
    for i in range(warmup + steps):
        if i == warmup:
            t_start, wait = time.perf_counter(), 0.0
        t0 = time.perf_counter()
        batch = next_batch()
        wait += time.perf_counter() - t0
        losses.append(train_step(model, batch, opt, augmentation=True, generator=gen))
    wall = time.perf_counter() - t_start
    return {"steps": steps, "wall_s": wall, "data_wait_s": wait, "data_wait_share": wait / wall,
            "loss_first": losses[0], "loss_last": losses[-1]}


def ours(ds: Path, model, opt, batch: int, warmup: int, steps: int) -> dict:
    import torch

    from collab._core import FrameLoader
    from collab.train.loop import EpochSampler

    loader = FrameLoader(str(ds), history=0, chunk=model.config.head.chunk, cameras=[model.config.camera])
    positions = loader.indices()
    sampler = EpochSampler(len(loader), seed=0)
    pool = ThreadPoolExecutor(max_workers=1)
    pending = [pool.submit(loader.batch, positions[sampler.next_batch(batch)]) for _ in range(2)]

    def next_batch():
        raw = pending.pop(0).result()
        pending.append(pool.submit(loader.batch, positions[sampler.next_batch(batch)]))
        return {k: torch.from_numpy(v) for k, v in raw.items()}

    try:
        r = run_steps(model, opt, next_batch, warmup, steps)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return {**r, "samples_per_s": steps * batch / r["wall_s"], "loader": "collab._core.FrameLoader, prefetch 2"}


def lerobot(ds: Path, model, opt, batch: int, warmup: int, steps: int, workers: int) -> dict:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    key = model.config.image_key
    lds = LeRobotDataset("bench/train", root=ds, delta_timestamps={"action": [k / FPS for k in range(CHUNK)]})
    dl = torch.utils.data.DataLoader(lds, batch_size=batch, shuffle=True, num_workers=workers, drop_last=True,
                                     persistent_workers=workers > 0, generator=torch.Generator().manual_seed(0))
    it = iter(dl)

    def next_batch():
        nonlocal it
        try:
            b = next(it)
        except StopIteration:
            it = iter(dl)
            b = next(it)
        b[key] = b[key].permute(0, 2, 3, 1)  # float CHW in [0, 1] -> HWC, as the model takes it
        return b

    r = run_steps(model, opt, next_batch, warmup, steps)
    if hasattr(it, "_shutdown_workers"):  # persistent workers: stop them before the next arm
        it._shutdown_workers()
    return {**r, "samples_per_s": steps * batch / r["wall_s"], "workers": workers,
            "loader": f"LeRobotDataset + DataLoader(num_workers={workers})"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--steps", type=int, default=40, help="timed training steps per arm")
    ap.add_argument("--warmup", type=int, default=3, help="untimed steps per arm first")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lerobot-workers", type=int, nargs="+", default=[0, 2],
                    help="DataLoader num_workers to try for the peer (the best counts)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "train_throughput")
    ap.add_argument("--collab-data", type=Path, default=ROOT / "target" / "release" / "collab-data")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = ap.parse_args()

    t = time.perf_counter()
    ds = make_dataset(args.out, args.episodes, args.frames, args.collab_data)
    print(f"dataset: {args.episodes} episodes x {args.frames} frames, 64x64 PNG (MetaWorld), 39-d state "
          f"({time.perf_counter() - t:.1f} s to record + ingest)", flush=True)

    from collab._core import FrameLoader
    from collab.policies.vla import build_model, make_config, make_optimizer, set_threads

    probe = FrameLoader(str(ds), cameras=[])
    cfg = make_config("continuous", state_dim=probe.state_dim, action_dim=probe.action_dim, tasks=probe.tasks,
                      image_size=64, head_chunk=CHUNK)
    model0 = build_model(cfg, probe.stats(), seed=0)
    threads = set_threads()
    init = copy.deepcopy(model0.state_dict())

    def fresh():
        m = copy.deepcopy(model0)
        m.load_state_dict(init)
        return m, make_optimizer(m)

    arms = {}
    m, o = fresh()
    arms["ours"] = ours(ds, m, o, args.batch, args.warmup, args.steps)
    print(f"ours    {arms['ours']['samples_per_s']:8.1f} samples/s (data wait {arms['ours']['data_wait_share']:.0%})",
          flush=True)
    peers = []
    for w in args.lerobot_workers:
        m, o = fresh()
        r = lerobot(ds, m, o, args.batch, args.warmup, args.steps, w)
        peers.append(r)
        print(f"lerobot {r['samples_per_s']:8.1f} samples/s (num_workers={w}, data wait {r['data_wait_share']:.0%})",
              flush=True)
    best = max(peers, key=lambda r: r["samples_per_s"])
    ratio = arms["ours"]["samples_per_s"] / best["samples_per_s"]
    print(f"\ntraining samples/s, vla-continuous, batch {args.batch}, {threads} torch thread(s): ours "
          f"{arms['ours']['samples_per_s']:.1f}, LeRobotDataset + DataLoader {best['samples_per_s']:.1f} "
          f"(num_workers={best['workers']}) -> {ratio:.2f}x")
    if args.json:
        figures = {
            "benchmark": "training samples/s: vla-continuous fed by collab's FrameLoader vs LeRobotDataset + "
            "torch DataLoader, same dataset, same model and initial weights",
            "dataset": {"episodes": args.episodes, "frames_per_episode": args.frames,
                        "frames": args.episodes * args.frames, "images": "metaworld 64x64 PNG"},
            "model": "vla-continuous", "chunk": CHUNK, "batch": args.batch, "steps": args.steps,
            "warmup": args.warmup, "torch_threads": threads, "cpus": os.cpu_count(),
            "ours": arms["ours"], "lerobot": peers, "lerobot_best": best,
            "ratio_ours_over_lerobot": ratio,
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
