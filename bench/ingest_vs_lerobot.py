"""Ingest throughput: `collab-data ingest` vs LeRobot's own dataset writer, same episodes, same run.

    .venv/bin/python bench/ingest_vs_lerobot.py [--episodes 100] [--frames 200] [--out bench/out/ingest] [--json PATH]

Episodes: 39-d state, 4-d action, one 64x64 camera. Both writers get identical frames; LeRobot's
is given uint8 arrays (it PNG-encodes them itself), ours gets the recorder's MCAP (PNG bytes).
Prints frames/s for each and the ratio; also the recorder's own write speed and a loader check.
With --json PATH, also writes those figures there (bench/run reads them).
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
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
# LeRobot warns at length when torchcodec finds no system FFmpeg (it falls back to PyAV), and
# HF datasets draws a bar per saved episode: neither is what this script reports.
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")

from conftest import synthetic_frames  # noqa: E402  (one frame generator for tests and bench)


def metaworld_frames(n: int) -> list[np.ndarray]:
    """n real 64x64 frames from the paper's camera: scripted reach/push/pick-place episodes.
    Real scenes matter here: PNG size and encode/decode cost depend on the content."""
    from collab.envs import MetaWorldEnv, suite_for
    from collab.experts import ScriptedExpert

    suite, expert, frames = suite_for("train-v1", "MT10"), ScriptedExpert(), []
    tasks = ["reach-v3", "push-v3", "pick-place-v3", "door-open-v3"]
    for i in range(len(tasks) * 50):
        task = tasks[i % len(tasks)]
        with MetaWorldEnv(task, image_size=64) as env:
            obs = env.reset(suite.variant(task, i // len(tasks)))
            for _ in range(100):
                frames.append(obs.images["main"])
                obs = env.step(expert.act(obs).action).observation
                if len(frames) == n:
                    return frames
    return frames


def make_episodes(n_episodes: int, n_frames: int, images: str, seed: int = 0):
    rng = np.random.default_rng(seed)
    pool = metaworld_frames(min(n_frames * 4, 800)) if images == "metaworld" else None
    episodes = []
    for e in range(n_episodes):
        if pool is None:
            frames = synthetic_frames(rng, n_frames)
        else:  # each episode a different window of the pool, so frames differ between episodes
            start = int(rng.integers(0, len(pool)))
            frames = [pool[(start + k) % len(pool)] for k in range(n_frames)]
        episodes.append((
            f"task {e % 10}",
            rng.standard_normal((n_frames, 39)).astype(np.float32),
            rng.uniform(-1, 1, (n_frames, 4)).astype(np.float32),
            frames,
        ))
    return episodes


def write_recording(path: Path, episodes) -> float:
    from collab.record import CameraSpec, Recorder

    t0 = time.perf_counter()
    with Recorder(path) as rec:
        for task, states, actions, images in episodes:
            rec.start_episode(task=task, instruction=task, fps=80.0, robot_type="sawyer", source="bench",
                              policy="", expert_kind="scripted", operator_id="", schedule="fixed-interval:4",
                              state_dim=39, action_dim=4, cameras=[CameraSpec("main", 64, 64, "png")])
            n = len(states)
            for k in range(n):
                actor = "expert" if k % 5 == 4 else "policy"
                rec.step(states[k], actions[k], actor=actor, images={"main": images[k]},
                         expert_kind="scripted" if actor == "expert" else "", success=k == n - 1)
            rec.end_episode(success=True, reason="success")  # the last step succeeded (the reader checks)
    return time.perf_counter() - t0


def lerobot_write(root: Path, episodes) -> float:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (39,), "names": None},
        "action": {"dtype": "float32", "shape": (4,), "names": None},
        "observation.images.main": {"dtype": "image", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
    }
    t0 = time.perf_counter()
    ds = LeRobotDataset.create("bench/lerobot", fps=80, features=features, root=root, robot_type="sawyer",
                               use_videos=False)
    for task, states, actions, images in episodes:
        for k in range(len(states)):
            ds.add_frame({"observation.state": states[k], "action": actions[k],
                          "observation.images.main": images[k], "task": task})
        ds.save_episode()
    ds.finalize()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--images", choices=["metaworld", "synthetic"], default="metaworld",
                    help="camera frames: real MetaWorld renders (default) or a synthetic pattern")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "ingest")
    ap.add_argument("--collab-data", type=Path, default=ROOT / "target" / "release" / "collab-data")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = ap.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    total = args.episodes * args.frames

    print(f"generating {args.episodes} episodes x {args.frames} frames ...", flush=True)
    episodes = make_episodes(args.episodes, args.frames, args.images)
    rec = args.out / "bench.mcap"
    t_rec = write_recording(rec, episodes)

    t0 = time.perf_counter()
    proc = subprocess.run([str(args.collab_data), "ingest", str(rec), "--dataset", str(args.out / "collab"),
                           "--json"], capture_output=True, text=True)
    t_collab = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"collab-data ingest failed:\n{proc.stderr}")
    assert json.loads(proc.stdout)["frames_added"] == total

    t_lerobot = lerobot_write(args.out / "lerobot", episodes)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert len(LeRobotDataset("bench/collab", root=args.out / "collab")) == total

    rows = [
        ("collab.record (MCAP write)", t_rec),
        ("collab-data ingest", t_collab),
        ("LeRobot writer", t_lerobot),
    ]
    print(f"\n{'writer':<28}{'seconds':>10}{'frames/s':>12}")
    for name, t in rows:
        print(f"{name:<28}{t:>10.2f}{total / t:>12.0f}")
    png_kb = rec.stat().st_size / total / 1024
    print(f"\ncollab-data ingest vs LeRobot writer: {t_lerobot / t_collab:.1f}x faster "
          f"({total} frames, 39-d state, 64x64 PNG from {args.images} images, ~{png_kb:.1f} KiB/frame recorded)")
    if args.json:
        keys = ("recorder_mcap_write", "collab_data_ingest", "lerobot_writer")
        figures = {
            "benchmark": "ingest: collab-data ingest vs LeRobot's dataset writer, same episodes",
            "episodes": args.episodes, "frames_per_episode": args.frames, "frames": total, "images": args.images,
            "png_kib_per_frame": png_kb,
            "seconds": {k: t for k, (_, t) in zip(keys, rows, strict=True)},
            "frames_per_s": {k: total / t for k, (_, t) in zip(keys, rows, strict=True)},
            "ratio_collab_over_lerobot": t_lerobot / t_collab,
            "cpus": os.cpu_count(),
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
