"""Datasets on S3 vs local disk: ingest and random-access reading, frames/s and the ratio.

    .venv/bin/python bench/s3_io.py [--quick] [--frames 60000] [--batches 200] [--batch 64]

The S3 store is moto's S3 server (PyPI `moto[server]`) on 127.0.0.1, started here: a stand-in for
a real bucket that costs no network, so the ratio is what the remote protocol itself costs
(uploads, conditional PUTs, listings, downloads through the HTTP client, hashing). A real bucket
adds the network's latency and bandwidth on top; figures for one are not measured here.

The recordings: real MetaWorld episodes (`collab collect`, MT10, scripted expert, 64x64 PNG
frames; bench/upload_ingest.py's pool, cached under OUT) written into 8 recordings of --frames
frames in all. Timed, on the same files, in one run:
  ingest    `collab-data ingest FILES --dataset DIR` vs `--dataset s3://bench/ds` (a fresh mirror
            cache): frames added / wall time;
  read      FrameLoader (the training data path) of HEAD: --batches random batches of --batch
            frames, images decoded; local dataset vs the s3:// reference from a cold cache
            (`cold`: the pull of the version's files is included) and again warm (the mirror is
            local by then).
Writes bench/results/s3_io.json (or --json).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _service import ROOT, Proc, copy_binaries, free_port, install_sigterm_exit, machine_info
from upload_ingest import collect_pool, local_ingest, write_files

OUT_DEFAULT = ROOT / "bench" / "out" / "s3_io"
BUCKET = "bench"


def start_moto(log: Path) -> tuple[Proc, str]:
    port = free_port()
    server = Proc([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)], log)
    endpoint = f"http://127.0.0.1:{port}"
    import boto3

    client = boto3.client("s3", endpoint_url=endpoint, aws_access_key_id="bench", aws_secret_access_key="bench",
                          region_name="us-east-1")
    deadline = time.monotonic() + 60
    while True:
        try:
            client.create_bucket(Bucket=BUCKET)
            return server, endpoint
        except Exception:
            if not server.alive() or time.monotonic() > deadline:
                server.stop()
                raise SystemExit(f"moto's S3 server did not start; log: {log}") from None
            time.sleep(0.1)


def s3_env(endpoint: str, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("AWS_")}
    env.update(AWS_ENDPOINT_URL=endpoint, AWS_ALLOW_HTTP="true", AWS_ACCESS_KEY_ID="bench",
               AWS_SECRET_ACCESS_KEY="bench", AWS_REGION="us-east-1", COLLAB_CACHE=str(cache))
    return env


def read_run(ref: str, env: dict[str, str], batches: int, batch: int, seed: int) -> dict:
    """FrameLoader in a fresh process (its own environment): open (a pull, for s3) then random batches."""
    code = f"""
import json, sys, time
import numpy as np
from collab import _core
t0 = time.perf_counter()
loader = _core.FrameLoader({ref!r})
t_open = time.perf_counter() - t0
idx = loader.indices()
rng = np.random.default_rng({seed})
t1 = time.perf_counter()
n = 0
for _ in range({batches}):
    b = loader.batch(rng.choice(idx, size={batch}))
    n += len(b["index"])
t_read = time.perf_counter() - t1
print(json.dumps({{"open_s": t_open, "read_s": t_read, "frames": n}}))
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise SystemExit(f"read of {ref} failed: {p.stderr[-2000:]}")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    r["fps"] = r["frames"] / r["read_s"]
    r["fps_with_open"] = r["frames"] / (r["read_s"] + r["open_s"])
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=OUT_DEFAULT, help="work folder (git-ignored)")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "s3_io.json")
    ap.add_argument("--frames", type=int, default=60_000)
    ap.add_argument("--files", type=int, default=8)
    ap.add_argument("--batches", type=int, default=200)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--pool-episodes-per-task", type=int, default=5)
    ap.add_argument("--collect-workers", type=int, default=2)
    ap.add_argument("--keep", action="store_true")
    ap.add_argument("--quick", action="store_true", help="8,000 frames, 40 batches, a 1-episode-per-task pool")
    args = ap.parse_args()
    if args.quick:
        for k, v in {"frames": 8_000, "batches": 40, "pool_episodes_per_task": 1}.items():
            if getattr(args, k) == ap.get_default(k):
                setattr(args, k, v)
    install_sigterm_exit()
    args.out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()

    pool = collect_pool(args.out, "MT10", args.pool_episodes_per_task, 64, args.collect_workers)
    files_dir, manifest = write_files(args.out, pool, args.files, args.frames, 1)
    files = [files_dir / f["path"] for f in manifest["files"]]
    for f in files:
        f.read_bytes()
    print(f"{len(files)} recordings, {manifest['frames']} frames, {manifest['bytes'] / 2**20:.0f} MiB", flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="run-", dir=args.out))
    server = None
    try:
        bins = copy_binaries(tmp / "bin", names=("collab-data",))
        server, endpoint = start_moto(tmp / "moto.log")
        local_ds = tmp / "local" / "ds"
        ing_local = local_ingest(bins["collab-data"], files, local_ds)
        print(f"ingest local  {ing_local['fps']:>8.0f} frames/s ({ing_local['wall_s']:.2f} s)", flush=True)
        t = time.perf_counter()
        env = s3_env(endpoint, tmp / "cache-writer")
        cmd = [str(bins["collab-data"]), "ingest", *map(str, files), "--dataset", f"s3://{BUCKET}/ds", "--json",
               "--no-quarantine"]
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t
        if p.returncode != 0:
            raise SystemExit(f"ingest to S3 failed: {p.stderr[-2000:]}")
        frames = json.loads(p.stdout)["frames_added"]
        ing_s3 = {"wall_s": wall, "frames": frames, "fps": frames / wall}
        print(f"ingest s3     {ing_s3['fps']:>8.0f} frames/s ({wall:.2f} s)", flush=True)
        if frames != ing_local["frames"]:
            raise SystemExit(f"the two datasets differ: {frames} vs {ing_local['frames']} frames")

        read_local = read_run(str(local_ds), dict(os.environ), args.batches, args.batch, 0)
        cold_env = s3_env(endpoint, tmp / "cache-reader")
        read_cold = read_run(f"s3://{BUCKET}/ds", cold_env, args.batches, args.batch, 0)
        read_warm = read_run(f"s3://{BUCKET}/ds", cold_env, args.batches, args.batch, 0)
        for name, r in [("local", read_local), ("s3 cold", read_cold), ("s3 warm", read_warm)]:
            print(f"read {name:<8} open {r['open_s']:6.2f} s  {r['fps']:>8.0f} frames/s "
                  f"({r['fps_with_open']:.0f} with the open)", flush=True)
    finally:
        if server is not None:
            server.stop()
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)

    results = {
        "benchmark": "s3_io",
        "machine": machine_info(),
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "frames": manifest["frames"],
        "bytes": manifest["bytes"],
        "ingest": {"local": ing_local, "s3": ing_s3, "ratio": ing_s3["fps"] / ing_local["fps"]},
        "read": {
            "batches": args.batches,
            "batch": args.batch,
            "local": read_local,
            "s3_cold": read_cold,
            "s3_warm": read_warm,
            "ratio_warm": read_warm["fps"] / read_local["fps"],
            "ratio_cold_with_open": read_cold["fps_with_open"] / read_local["fps_with_open"],
        },
    }
    print(f"ingest: S3 {results['ingest']['ratio']:.2f}x local; read: warm {results['read']['ratio_warm']:.2f}x, "
          f"cold (pull included) {results['read']['ratio_cold_with_open']:.2f}x local")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
