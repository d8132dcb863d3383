"""Random-access read speed: `collab._core.FrameLoader` (Rust) vs `LeRobotDataset`, same dataset, same run.

    .venv/bin/python bench/loader_vs_lerobot.py [--episodes 50] [--frames 200] [--size 64] [--out bench/out/loader]
        [--json PATH]

The dataset is made as users make one: recorded with `collab.record.Recorder` (39-d state, 4-d
action, one SIZExSIZE PNG camera, every fourth step the expert's), then `collab-data ingest`.
Two workloads, each over uniformly random global indices:

1. plain frames (state, action, decoded image);
2. a 2-frame history (observation offsets [-2, -1, 0]: the frame and 2 before it, state and
   image) plus a 16-step action chunk ([0, .., 15]), with LeRobot's padding.

LeRobot reads one frame per `ds[i]` (what its DataLoader does per sample); ours reads batches
of --batch frames with one `batch()` call (and, for reference, one frame per call). Both are
warmed up first (LeRobot's Arrow tables are memory-mapped; ours keeps each episode's encoded
bytes after its first read). Prints frames/s and the ratios (targets: >= 10x and >= 50x); with
--json PATH also writes them there (bench/run reads them).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
warnings.filterwarnings("ignore", message="Cannot enable progress bars")

from conftest import COLLAB_DATA, synthetic_frames  # noqa: E402  (one frame generator for tests and bench)

HISTORY, CHUNK = 2, 16


def make_dataset(root: Path, episodes: int, frames: int, size: int, fps: float = 10.0) -> None:
    from collab.record import CameraSpec, Recorder

    rng = np.random.default_rng(0)
    rec_path = root.parent / f"{root.name}.mcap"
    with Recorder(rec_path, recording_uid="bench-loader") as rec:
        for _ in range(episodes):
            rec.start_episode(task="reach-v3", instruction="reach the goal", fps=fps, state_dim=39, action_dim=4,
                              cameras=[CameraSpec("main", size, size, "png")])
            for k, img in enumerate(synthetic_frames(rng, frames, size=size)):
                actor = "expert" if k % 4 == 3 else "policy"
                rec.step(rng.standard_normal(39).astype(np.float32), rng.uniform(-1, 1, 4).astype(np.float32),
                         actor=actor, images={"main": img}, expert_kind="scripted" if actor == "expert" else "")
            rec.end_episode(success=False, reason="max_steps")
    subprocess.run([str(COLLAB_DATA), "ingest", str(rec_path), "--dataset", str(root), "--quiet"], check=True)
    rec_path.unlink()


def rate(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("inf")


def bench_lerobot(root: Path, idx: np.ndarray, delta_timestamps) -> float:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("bench/loader", root=root, delta_timestamps=delta_timestamps)
    for i in idx[:20]:
        ds[int(i)]
    t = time.perf_counter()
    for i in idx:
        ds[int(i)]
    return rate(len(idx), time.perf_counter() - t)


def bench_ours(root: Path, idx: np.ndarray, batch: int, history: int, chunk: int) -> tuple[float, float, float]:
    """(open + first pass over every episode s, batched frames/s, one-frame-per-call frames/s)."""
    from collab._core import FrameLoader

    t = time.perf_counter()
    loader = FrameLoader(str(root), history=history, chunk=chunk)
    loader.batch(np.arange(0, loader.total_frames, 7))
    cold = time.perf_counter() - t
    t = time.perf_counter()
    for s in range(0, len(idx), batch):
        loader.batch(idx[s : s + batch])
    batched = rate(len(idx), time.perf_counter() - t)
    few = idx[: max(1, len(idx) // 10)]
    t = time.perf_counter()
    for j in range(len(few)):
        loader.batch(few[j : j + 1])
    single = rate(len(few), time.perf_counter() - t)
    return cold, batched, single


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lerobot-samples", type=int, default=2000)
    ap.add_argument("--lerobot-window-samples", type=int, default=300)
    ap.add_argument("--ours-samples", type=int, default=20480)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "loader")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = ap.parse_args()

    args.out.mkdir(parents=True, exist_ok=True)
    root = args.out / "ds"
    if root.exists() or root.is_symlink():
        shutil.rmtree(root.parent / f"{root.name}.collab", ignore_errors=True)
        root.unlink() if root.is_symlink() else shutil.rmtree(root)
    t = time.perf_counter()
    make_dataset(root, args.episodes, args.frames, args.size)
    total = args.episodes * args.frames
    print(f"dataset: {args.episodes} episodes x {args.frames} frames, {args.size}x{args.size} PNG, "
          f"39-d state, 4-d action ({time.perf_counter() - t:.1f} s to record + ingest); cores: {os.cpu_count()}")

    rng = np.random.default_rng(1)
    fps = 10.0
    windows = {
        "observation.state": [-k / fps for k in range(HISTORY, -1, -1)],
        "observation.images.main": [-k / fps for k in range(HISTORY, -1, -1)],
        "action": [k / fps for k in range(CHUNK)],
    }
    rows = []
    for name, delta, history, chunk, n_lr in [
        ("random frames", None, 0, 1, args.lerobot_samples),
        (f"{HISTORY}-frame history + {CHUNK}-step chunk", windows, HISTORY, CHUNK, args.lerobot_window_samples),
    ]:
        lr = bench_lerobot(root, rng.integers(0, total, n_lr), delta)
        cold, ours, single = bench_ours(root, rng.integers(0, total, args.ours_samples), args.batch, history, chunk)
        rows.append((name, lr, ours, single, cold))
    print(f"\n{'workload':<34} {'LeRobot f/s':>12} {'ours f/s':>12} {'ratio':>8} {'ours 1/call':>12} {'ratio':>7}")
    for name, lr, ours, single, _ in rows:
        print(f"{name:<34} {lr:>12.0f} {ours:>12.0f} {ours / lr:>7.1f}x {single:>12.0f} {single / lr:>6.1f}x")
    print(f"\nours: batches of {args.batch}; 'ours 1/call' = one frame per batch() call. "
          f"Open + first read of every episode: {rows[0][4]:.2f} s / {rows[1][4]:.2f} s. Targets: >= 10x, >= 50x.")
    if args.json:
        figures = {
            "benchmark": "loader: collab._core.FrameLoader vs LeRobotDataset, random access, same dataset",
            "episodes": args.episodes, "frames_per_episode": args.frames, "size": args.size, "batch": args.batch,
            "history": HISTORY, "chunk": CHUNK, "cpus": os.cpu_count(),
            "workloads": {
                key: {"name": name, "lerobot_frames_per_s": lr, "ours_frames_per_s": ours,
                      "ours_one_per_call_frames_per_s": single, "ours_open_first_pass_s": cold,
                      "ratio": ours / lr, "ratio_one_per_call": single / lr}
                for key, (name, lr, ours, single, cold) in zip(("random", "window"), rows, strict=True)
            },
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
