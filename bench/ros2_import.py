"""ROS 2 import vs collab.v1 ingest: frames/s of `collab-data import` (ROS 2 MCAP through a mapping)
against `collab-data ingest` of the same episodes written as collab.v1 recordings, and the ratio.

    .venv/bin/python bench/ros2_import.py [--quick] [--episodes 16] [--seconds 60] [--repeats 3]

The episodes (synthetic, deterministic, one file per episode on each side):
  ROS 2     what a robot's rosbag2 MCAP holds, written with the official writer
            (`mcap_ros2.writer.Writer`, PyPI mcap-ros2-support) and ROS 2's own message definitions
            with their dependencies: /joint_states sensor_msgs/msg/JointState at 100 Hz (7 joints:
            position, velocity, effort), /camera/front/image_raw sensor_msgs/msg/Image at 30 Hz
            (64x64 rgb8), /cmd_vel geometry_msgs/msg/Twist at 50 Hz; every stamp is the log_time.
  collab.v1 the recorder's (`collab.record.Recorder`) episodes of the same control steps at 10 Hz:
            state = the 7 joint positions, action = the 6 Twist components, the camera frame the
            importer takes at each tick (the same pixels, PNG-encoded by the recorder).
The streams are laid out so that the importer's `previous` rule picks the sample at each 10 Hz
tick exactly (JointState 10k, Twist 5k, Image 3k for tick k), so both datasets hold the same steps;
the run checks that (states, actions and decoded pixels, episode by episode) before timing.

Timed, in one run, best of --repeats, each on a fresh dataset:
  import    `collab-data import FILES --mapping MAP.toml --dataset DIR --json --quiet --no-quarantine`
            (fps 10, rule previous, max_staleness_s 0.1): CDR decode of every mapped message,
            alignment, PNG encode of the frames used, commit;
  ingest    `collab-data ingest FILES --dataset DIR --json --quiet --no-quarantine` of the collab.v1
            recordings (every frame PNG-decoded to check it, then stored as recorded), commit;
(--no-quarantine on both: the input files are cached under --out and reused, never moved.)
  decode    a reference for the decode part alone: the official Python decoder (mcap_ros2's
            `DecoderFactory` through `mcap.reader.make_reader(...).iter_decoded_messages()`)
            decoding every message of the same ROS 2 files, in messages/s and control frames/s.
Frames/s = dataset frames added / wall time of the command (process start to exit). Writes
bench/results/ros2_import.json (or --json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _service import RELEASE, ROOT, install_sigterm_exit, machine_info

sys.path.insert(0, str(ROOT / "tests"))
from ros2_fixtures import SCHEMAS

OUT_DEFAULT = ROOT / "bench" / "out" / "ros2_import"
FPS = 10
JOINT_HZ, TWIST_HZ, IMAGE_HZ = 100, 50, 30
JOINTS = [f"joint{i}" for i in range(1, 8)]
TWIST_FIELDS = ["linear.x", "linear.y", "linear.z", "angular.x", "angular.y", "angular.z"]
CAMERA = "front"
TOPICS = {"joint": "/joint_states", "twist": "/cmd_vel", "image": f"/camera/{CAMERA}/image_raw"}
TASK = "ros2-bench-reach"
INSTRUCTION = "reach the target with the arm"
BASE_NS = 1_760_000_000_000_000_000  # a wall-clock epoch in ns, as a recorder's log_time
DATA_VERSION = 2  # bump when the generated episodes change (the files are cached under --out)

# ROS 2 message definitions as rosbag2 stores them: the tests' (tests/ros2_fixtures.py).
DEFINITIONS = {
    name: SCHEMAS[name]
    for name in ("sensor_msgs/msg/JointState", "sensor_msgs/msg/Image", "geometry_msgs/msg/Twist")
}

MAPPING = f"""\
# bench/ros2_import.py: a robot's rosbag2 recording -> the dataset's features.
name = "ros2-bench"
fps = {FPS}
robot_type = "bench-arm"
source = "ros2"
task = "{TASK}"
instruction = "{INSTRUCTION}"
actor = "expert"

[alignment]
rule = "previous"
max_staleness_s = 0.1

[[state]]
topic = "{TOPICS["joint"]}"
schema = "sensor_msgs/msg/JointState"
field = "position"
names = {json.dumps(JOINTS)}

[[action]]
topic = "{TOPICS["twist"]}"
schema = "geometry_msgs/msg/Twist"
fields = {json.dumps(TWIST_FIELDS)}

[[camera]]
name = "{CAMERA}"
topic = "{TOPICS["image"]}"
schema = "sensor_msgs/msg/Image"

[meta]
expert_kind = "teleop"
operator_id = "bench"
schedule = "expert-only"
"""


# -- the episodes -------------------------------------------------------------------------------
def joint_values(ep: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities, efforts [len(t), 7]: smooth, different per joint and episode."""
    j = np.arange(len(JOINTS))
    w = 2 * np.pi * (0.15 + 0.05 * j)
    ph = 0.7 * ep + 0.3 * j
    arg = np.outer(t, w) + ph
    return 0.8 * np.sin(arg), 0.8 * w * np.cos(arg), 2.0 * np.sin(0.5 * arg + 1.0)


def twist_values(ep: int, t: np.ndarray) -> np.ndarray:
    """Linear xyz, angular xyz [len(t), 6]."""
    c = np.arange(6)
    return 0.2 * np.cos(np.outer(t, 2 * np.pi * (0.1 + 0.03 * c)) + 0.5 * ep + c)


def frames(ep: int, n: int, size: int) -> np.ndarray:
    """n HxWx3 uint8 frames with structure (a moving square over a gradient) and a little sensor
    noise, so PNG and zstd see about what a small camera image gives them (~8 KiB PNG at 64x64)."""
    rng = np.random.default_rng(1000 + ep)
    y, x = np.mgrid[0:size, 0:size]
    base = np.stack([x * 255 // size, y * 255 // size, np.full_like(x, 40 + 20 * (ep % 8))], axis=-1).astype(np.uint8)
    out = np.repeat(base[None], n, axis=0)
    sq = max(4, size // 8)
    cols = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    for k in range(n):
        cx, cy = (3 + k) % (size - sq), (7 + 2 * k + ep) % (size - sq)
        out[k, cy : cy + sq, cx : cx + sq] = cols[k]
    noise = rng.integers(0, 12, size=out.shape, dtype=np.uint8)
    return np.minimum(out.astype(np.uint16) + noise, 255).astype(np.uint8)


def sample_ns(i: np.ndarray | int, hz: int) -> np.ndarray:
    """The log_time offset (ns) of sample i of a stream at hz, from the episode's start."""
    return np.rint(np.asarray(i, dtype=np.float64) * 1e9 / hz).astype(np.int64)


def episode_data(ep: int, steps: int, size: int) -> dict:
    """Every stream of episode ep, at its own rate, over `steps` control ticks at 10 Hz."""
    n_joint, n_twist, n_image = steps * JOINT_HZ // FPS, steps * TWIST_HZ // FPS, steps * IMAGE_HZ // FPS
    tj, tt, ti = (
        sample_ns(np.arange(n_joint), JOINT_HZ),
        sample_ns(np.arange(n_twist), TWIST_HZ),
        sample_ns(np.arange(n_image), IMAGE_HZ),
    )
    pos, vel, eff = joint_values(ep, tj / 1e9)
    return {
        "joint_t": tj,
        "pos": pos,
        "vel": vel,
        "eff": eff,
        "twist_t": tt,
        "twist": twist_values(ep, tt / 1e9),
        "image_t": ti,
        "images": frames(ep, n_image, size),
        "steps": steps,
    }


def control_steps(d: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the importer's `previous` rule takes at tick k = k/10 s: the latest sample at or before it."""
    ticks = sample_ns(np.arange(d["steps"]), FPS)
    pick = lambda times: np.searchsorted(times, ticks, side="right") - 1
    return d["pos"][pick(d["joint_t"])], d["twist"][pick(d["twist_t"])], d["images"][pick(d["image_t"])]


def stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def write_ros2(path: Path, ep: int, d: dict) -> int:
    """One rosbag2-style MCAP (profile ros2, cdr messages, ros2msg schemas); returns its messages."""
    from mcap_ros2.writer import Writer

    base = BASE_NS + ep * 3_600_000_000_000  # each episode an hour after the last
    events: list[tuple[int, int, int]] = []  # (log_time, stream order, sample index): file order by time
    events += [(int(t), 0, i) for i, t in enumerate(d["joint_t"])]
    events += [(int(t), 1, i) for i, t in enumerate(d["twist_t"])]
    events += [(int(t), 2, i) for i, t in enumerate(d["image_t"])]
    events.sort()
    size = d["images"].shape[1]
    with open(path, "wb") as f:
        w = Writer(f)
        schemas = {name: w.register_msgdef(name, text) for name, text in DEFINITIONS.items()}
        seq = [0, 0, 0]
        for t, kind, i in events:
            log_time = base + t
            if kind == 0:
                topic, schema = TOPICS["joint"], schemas["sensor_msgs/msg/JointState"]
                msg = {
                    "header": {"stamp": stamp(log_time), "frame_id": "base_link"},
                    "name": JOINTS,
                    "position": d["pos"][i].tolist(),
                    "velocity": d["vel"][i].tolist(),
                    "effort": d["eff"][i].tolist(),
                }
            elif kind == 1:
                topic, schema = TOPICS["twist"], schemas["geometry_msgs/msg/Twist"]
                v = d["twist"][i]
                msg = {
                    "linear": {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])},
                    "angular": {"x": float(v[3]), "y": float(v[4]), "z": float(v[5])},
                }
            else:
                topic, schema = TOPICS["image"], schemas["sensor_msgs/msg/Image"]
                msg = {
                    "header": {"stamp": stamp(log_time), "frame_id": f"{CAMERA}_optical_frame"},
                    "height": size,
                    "width": size,
                    "encoding": "rgb8",
                    "is_bigendian": 0,
                    "step": size * 3,
                    "data": d["images"][i].tobytes(),
                }
            w.write_message(topic, schema, msg, log_time=log_time, publish_time=log_time, sequence=seq[kind])
            seq[kind] += 1
        w.finish()
    return len(events)


def write_collab(path: Path, ep: int, d: dict) -> None:
    """The same control steps as one collab.v1 episode, with the project's recorder."""
    from collab.record import CameraSpec, Recorder

    states, actions, imgs = control_steps(d)
    size = imgs.shape[1]
    base = BASE_NS + ep * 3_600_000_000_000
    with Recorder(path) as rec:
        rec.start_episode(
            task=TASK,
            instruction=INSTRUCTION,
            fps=float(FPS),
            robot_type="bench-arm",
            source="ros2",
            expert_kind="teleop",
            operator_id="bench",
            schedule="expert-only",
            state_dim=len(JOINTS),
            action_dim=len(TWIST_FIELDS),
            cameras=[CameraSpec(CAMERA, size, size, "png")],
            state_names=JOINTS,
            log_time=base - 1,
        )
        for k in range(d["steps"]):
            rec.step(
                states[k],
                actions[k],
                actor="expert",
                images={CAMERA: imgs[k]},
                timestamp_s=k / FPS,
                log_time=base + int(sample_ns(k, FPS)),
            )
        rec.end_episode(reason="import")


def prepare(out: Path, episodes: int, steps: int, size: int) -> dict:
    """Both sides' files under out/data-v<N>-<episodes>x<steps>-<size>/, reused when present."""
    d = out / f"data-v{DATA_VERSION}-{episodes}x{steps}-{size}"
    manifest = d / "manifest.json"
    if manifest.exists():
        m = json.loads(manifest.read_text())
        if all((d / p).exists() for p in m["ros2"] + m["collab"]):
            return {**m, "dir": d}
    shutil.rmtree(d, ignore_errors=True)
    (d / "ros2").mkdir(parents=True)
    (d / "collab").mkdir()
    (d / "mapping.toml").write_text(MAPPING)
    t = time.perf_counter()
    messages = 0
    ros2, collab = [], []
    for ep in range(episodes):
        data = episode_data(ep, steps, size)
        r, c = f"ros2/ep{ep:03d}.mcap", f"collab/ep{ep:03d}.mcap"
        messages += write_ros2(d / r, ep, data)
        write_collab(d / c, ep, data)
        ros2.append(r)
        collab.append(c)
    m = {
        "episodes": episodes,
        "steps_per_episode": steps,
        "frames": episodes * steps,
        "image_size": size,
        "ros2": ros2,
        "collab": collab,
        "ros2_messages": messages,
        "ros2_bytes": sum((d / p).stat().st_size for p in ros2),
        "collab_bytes": sum((d / p).stat().st_size for p in collab),
        "write_s": time.perf_counter() - t,
    }
    manifest.write_text(json.dumps(m, indent=2) + "\n")
    return {**m, "dir": d}


# -- timing ---------------------------------------------------------------------------------------
def collab_data_bin(dst: Path) -> Path:
    """A private copy of the binary (COLLAB_DATA_BIN or target/release/collab-data): a rebuild
    during the run does not change what is timed."""
    src = Path(os.environ.get("COLLAB_DATA_BIN", RELEASE / "collab-data"))
    if not src.exists():
        raise SystemExit(f"{src} is missing: CARGO_BUILD_JOBS=1 cargo build --release --bin collab-data")
    dst.mkdir(parents=True, exist_ok=True)
    to = dst / "collab-data"
    shutil.copy2(src, to)
    p = subprocess.run([str(to), "import", "--help"], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{src} has no `import` command: {p.stderr.strip()[-500:]}")
    return to


def timed(cmd: list[str]) -> tuple[float, dict]:
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:2])} failed ({p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}")
    return wall, json.loads(p.stdout)


def frames_added(report: dict) -> int:
    for key in ("frames_added", "frames"):
        if isinstance(report.get(key), int):
            return report[key]
    raise SystemExit(f"no frames_added in the report: {sorted(report)}")


def run_import(bin_: Path, files: list[Path], mapping: Path, ds: Path) -> dict:
    cmd = [str(bin_), "import", *map(str, files), "--mapping", str(mapping), "--dataset", str(ds), "--json", "--quiet"]
    cmd.append("--no-quarantine")  # a rejected input stays where it is (the files are reused)
    wall, r = timed(cmd)
    n = frames_added(r)
    return {"wall_s": wall, "frames": n, "episodes": r.get("episodes_added"), "fps": n / wall, "report": r}


def run_ingest(bin_: Path, files: list[Path], ds: Path) -> dict:
    cmd = [str(bin_), "ingest", *map(str, files), "--dataset", str(ds), "--json", "--quiet", "--no-quarantine"]
    wall, r = timed(cmd)
    n = frames_added(r)
    return {"wall_s": wall, "frames": n, "episodes": r.get("episodes_added"), "fps": n / wall, "report": r}


def python_decode(files: list[Path], frames: int) -> dict:
    """The official Python decoder over every message of the ROS 2 files (reading included)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    by_topic: dict[str, int] = {}
    t = time.perf_counter()
    for path in files:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, ros_msg in reader.iter_decoded_messages():
                n += 1
                by_topic[channel.topic] = by_topic.get(channel.topic, 0) + 1
                assert ros_msg is not None
    wall = time.perf_counter() - t
    return {
        "wall_s": wall,
        "messages": n,
        "messages_per_s": n / wall,
        "frames_per_s": frames / wall,
        "by_topic": by_topic,
    }


def dataset_arrays(ds: Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per episode (ordered by its first state), its states, actions and decoded frames."""
    from collab import _core

    loader = _core.FrameLoader(str(ds))
    b = loader.batch(loader.indices())
    eps = []
    for e in np.unique(b["episode_index"]):
        sel = np.flatnonzero(b["episode_index"] == e)
        sel = sel[np.argsort(b["frame_index"][sel])]
        eps.append((b["observation.state"][sel], b["action"][sel, 0], b[f"observation.images.{CAMERA}"][sel]))
    eps.sort(key=lambda x: tuple(x[0][0]))
    return eps


def check_same(ds_import: Path, ds_ingest: Path) -> dict:
    a, b = dataset_arrays(ds_import), dataset_arrays(ds_ingest)
    if len(a) != len(b):
        raise SystemExit(f"the datasets differ: {len(a)} vs {len(b)} episodes")
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        for name, u, v in zip(("state", "action", "frames"), x, y, strict=True):
            if u.shape != v.shape or not np.array_equal(u, v):
                raise SystemExit(
                    f"episode {i}: {name} differs between the import and the ingest ({u.shape} vs {v.shape})"
                )
    return {"episodes": len(a), "frames": int(sum(len(x[0]) for x in a)), "same": True}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=OUT_DEFAULT, help="work folder (git-ignored)")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "ros2_import.json")
    ap.add_argument("--episodes", type=int, default=16, help="episodes = files on each side")
    ap.add_argument("--seconds", type=int, default=60, help="seconds per episode (10 control steps each)")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs, each on a fresh dataset")
    ap.add_argument("--no-check", action="store_true", help="skip the check that both datasets hold the same steps")
    ap.add_argument("--keep", action="store_true", help="keep the datasets")
    ap.add_argument("--quick", action="store_true", help="4 episodes of 10 s, 2 repeats")
    args = ap.parse_args()
    if args.quick:
        for k, v in {"episodes": 4, "seconds": 10, "repeats": 2}.items():
            if getattr(args, k) == ap.get_default(k):
                setattr(args, k, v)
    install_sigterm_exit()
    args.out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()

    steps = args.seconds * FPS
    data = prepare(args.out, args.episodes, steps, args.image_size)
    d = data["dir"]
    ros2 = [d / p for p in data["ros2"]]
    collab = [d / p for p in data["collab"]]
    for f in ros2 + collab:
        f.read_bytes()  # warm the page cache for both sides alike
    print(
        f"{args.episodes} episodes x {steps} steps = {data['frames']} frames; ROS 2 {data['ros2_messages']} "
        f"messages, {data['ros2_bytes'] / 2**20:.1f} MiB; collab.v1 {data['collab_bytes'] / 2**20:.1f} MiB "
        f"(written in {data['write_s']:.1f} s)",
        flush=True,
    )

    tmp = Path(tempfile.mkdtemp(prefix="run-", dir=args.out))
    try:
        bin_ = collab_data_bin(tmp / "bin")
        imports, ingests = [], []
        check = None
        for r in range(args.repeats):
            # Alternate which side goes first, so neither always runs on a warmer machine.
            order = ("import", "ingest") if r % 2 == 0 else ("ingest", "import")
            for side in order:
                ds = tmp / f"{side}-{r}" / "ds"
                if side == "import":
                    imports.append(run_import(bin_, ros2, d / "mapping.toml", ds))
                else:
                    ingests.append(run_ingest(bin_, collab, ds))
                x = (imports if side == "import" else ingests)[-1]
                print(
                    f"run {r + 1}/{args.repeats} {side:<7} {x['fps']:>8.0f} frames/s "
                    f"({x['frames']} frames, {x['wall_s']:.2f} s)",
                    flush=True,
                )
                if x["frames"] != data["frames"]:
                    raise SystemExit(f"{side} added {x['frames']} frames, expected {data['frames']}")
            if r == 0 and not args.no_check:
                check = check_same(tmp / "import-0" / "ds", tmp / "ingest-0" / "ds")
                print(
                    f"check: both datasets hold the same {check['episodes']} episodes, {check['frames']} frames "
                    "(states, actions, decoded pixels)",
                    flush=True,
                )
            if not args.keep:
                for side in ("import", "ingest"):
                    shutil.rmtree(tmp / f"{side}-{r}", ignore_errors=True)
        decode = python_decode(ros2, data["frames"])
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)

    best_import = max(imports, key=lambda x: x["fps"])
    best_ingest = max(ingests, key=lambda x: x["fps"])
    ratio = best_import["fps"] / best_ingest["fps"]
    report = best_import["report"]
    results = {
        "benchmark": "ros2_import",
        "machine": machine_info(),
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "settings": {
            "episodes": args.episodes,
            "seconds_per_episode": args.seconds,
            "fps": FPS,
            "image_size": args.image_size,
            "repeats": args.repeats,
            "streams": {
                TOPICS["joint"]: {"schema": "sensor_msgs/msg/JointState", "hz": JOINT_HZ, "joints": len(JOINTS)},
                TOPICS["image"]: {"schema": "sensor_msgs/msg/Image", "hz": IMAGE_HZ, "encoding": "rgb8"},
                TOPICS["twist"]: {"schema": "geometry_msgs/msg/Twist", "hz": TWIST_HZ},
            },
            "mapping": MAPPING,
        },
        "frames": data["frames"],
        "ros2_messages": data["ros2_messages"],
        "ros2_bytes": data["ros2_bytes"],
        "collab_bytes": data["collab_bytes"],
        "same_steps": check,
        "frames_per_s": {
            "import": best_import["fps"],
            "ingest": best_ingest["fps"],
            "python_decode": decode["frames_per_s"],
        },
        "ratio": ratio,
        "target_ratio": 0.5,
        "import": {
            "best": {k: v for k, v in best_import.items() if k != "report"},
            "runs": [{k: v for k, v in x.items() if k != "report"} for x in imports],
            # What the importer says about one file (every file is alike): topics, staleness, cameras.
            "report_first_file": (report.get("recordings") or [{}])[0].get("import"),
        },
        "ingest": {
            "best": {k: v for k, v in best_ingest.items() if k != "report"},
            "runs": [{k: v for k, v in x.items() if k != "report"} for x in ingests],
        },
        "python_decode": decode,
    }
    print()
    print(f"{'':<34}{'frames/s':>10}{'wall s':>9}")
    print(f"{'collab-data import (ROS 2)':<34}{best_import['fps']:>10.0f}{best_import['wall_s']:>9.2f}")
    print(f"{'collab-data ingest (collab.v1)':<34}{best_ingest['fps']:>10.0f}{best_ingest['wall_s']:>9.2f}")
    print(
        f"{'mcap_ros2 Python decode only':<34}{decode['frames_per_s']:>10.0f}{decode['wall_s']:>9.2f}"
        f"   ({decode['messages_per_s']:.0f} messages/s)"
    )
    print(f"import / ingest = {ratio:.2f} (target >= 0.50)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
