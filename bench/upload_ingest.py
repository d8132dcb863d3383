"""Upload ingest: frames/s of 4 clients uploading to collabd vs `collab-data ingest` of the same files.

    .venv/bin/python bench/upload_ingest.py [--quick] [--clients 4] [--frames 300000] [--files-per-client 8]

The recordings: real MetaWorld episodes (`collab collect`, MT10, scripted expert, 64x64 frames
from the paper's camera, PNG) collected once into a pool (cached under OUT/pool-*), then
written again with the project's Recorder into clients x files-per-client recordings (fresh
recording and episode uids, the pool's frames, states and actions as recorded; cached under
OUT/files-*) until they hold --frames frames in all. Each client gets its own files.

Timed, on the same files, in one run:
  local      `collab-data ingest FILE... --dataset DIR --no-quarantine` (one process, all files,
             batched commits: --batch-mib 256 by default);
  per-file   `collab-data ingest FILE --dataset DIR` once per file, one after another (one commit
             per recording, as the service makes; process start included) -- a diagnostic that
             separates the cost of a commit per upload from the cost of HTTP (--no-per-file: skip);
  collabd    `collabd serve` on 127.0.0.1; --clients threads, each with its own keep-alive
             HTTP/1.1 connection (http.client), POST /v1/datasets/bench/recordings of its files
             one after another, all clients to the same dataset, started together; every reply
             checked (200, status "ingested", the file's episodes added).
frames/s = frames added / wall time (first byte sent to last reply). The datasets are checked to
hold the same frame count at the end. Target (issue 10): collabd >= 80% of local.

Files are read once before timing (page cache warm for all three). Servers and datasets live in a
fresh folder under OUT (git-ignored), removed at the end unless --keep. Binaries are copied from
target/release first (others rebuild them). Writes bench/results/upload_ingest.json (or --json).
"""

from __future__ import annotations

import argparse
import hashlib
import http.client
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _service import ROOT, KeepAlive, copy_binaries, install_sigterm_exit, machine_info, start_collabd

OUT_DEFAULT = ROOT / "bench" / "out" / "upload_ingest"
DATASET = "bench"
TARGET_RATIO = 0.80


# -------------------------------------------------------------------------------------- recordings


def collect_pool(out: Path, suite: str, per_task: int, image_size: int, workers: int) -> Path:
    """`collab collect` of real MetaWorld episodes (cached: a pool with at least per_task is reused)."""
    for d in sorted(out.glob(f"pool-{suite}-{image_size}px-*")):
        meta = d / "pool.json"
        if meta.exists() and json.loads(meta.read_text())["episodes_per_task"] >= per_task:
            return d
    d = out / f"pool-{suite}-{image_size}px-{per_task}"
    shutil.rmtree(d, ignore_errors=True)
    cmd = [
        sys.executable,
        "-m",
        "collab",
        "collect",
        "--suite",
        suite,
        "--episodes-per-task",
        str(per_task),
        "--image-size",
        str(image_size),
        "--workers",
        str(workers),
        "--out",
        str(d / "rec"),
        "--json",
    ]
    print("$", " ".join(cmd[2:]), flush=True)
    t = time.monotonic()
    p = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)  # its progress bar goes to stderr
    if p.returncode != 0:
        raise SystemExit(f"collab collect failed ({p.returncode})")
    got = json.loads(p.stdout)
    meta = {
        "suite": suite,
        "episodes_per_task": per_task,
        "image_size": image_size,
        "episodes": got["total"]["episodes"],
        "frames": got["total"]["steps"],
        "successes": got["total"]["successes"],
        "recordings": got["recordings"],
        "collect_wall_s": time.monotonic() - t,
    }
    (d / "pool.json").write_text(json.dumps(meta, indent=2) + "\n")
    return d


def read_pool(pool: Path) -> list:
    """The pool's complete episodes, as (start fields, steps), through the project's Python reader."""
    from collab.record.reader import read_recording

    episodes = []
    for path in sorted((pool / "rec").glob("*.mcap")):
        rec = read_recording(path)
        for ep in rec.complete_episodes:
            st = ep.start
            start = {
                "task": st.task,
                "instruction": st.instruction,
                "fps": st.fps,
                "robot_type": st.robot_type,
                "source": st.source,
                "policy": st.policy,
                "expert_kind": st.expert_kind,
                "operator_id": st.operator_id,
                "schedule": st.schedule,
                "state_dim": st.state_dim,
                "action_dim": st.action_dim,
                "cameras": [(c.name, c.width, c.height, c.format) for c in st.cameras],
                "reason": ep.end.reason,
            }
            steps = [
                (
                    s.state,
                    s.action,
                    s.actor,
                    dict(s.images),
                    s.msg.reward,
                    s.msg.success,
                    s.msg.expert_kind,
                    s.msg.expert_latency_s,
                    s.msg.timestamp_s,
                )
                for s in ep.steps
            ]
            episodes.append((start, steps))
    if not episodes:
        raise SystemExit(f"no complete episodes in {pool}")
    return episodes


def write_files(out: Path, pool: Path, n_files: int, frames: int, clients: int) -> tuple[Path, dict]:
    """n_files recordings holding `frames` frames in all, from the pool's episodes (cached)."""
    key = hashlib.sha256(f"{pool.name}:{n_files}:{frames}:v1".encode()).hexdigest()[:10]
    d = out / f"files-{key}"
    manifest = d / "manifest.json"
    if manifest.exists():
        return d, json.loads(manifest.read_text())
    from tqdm import tqdm

    from collab.record import CameraSpec, Recorder

    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    pool_eps = read_pool(pool)
    per_file = frames / n_files
    files = []
    k = 0
    bar = tqdm(total=frames, unit="frame", desc="writing recordings", dynamic_ncols=True)
    for j in range(n_files):
        path = d / f"client{j % clients}-{j // clients:03d}.mcap"
        n_frames = n_eps = 0
        with Recorder(path) as rec:
            while n_frames < per_file * (1 - 1e-9) or n_eps == 0:
                start, steps = pool_eps[k % len(pool_eps)]
                k += 1
                rec.start_episode(
                    task=start["task"],
                    instruction=start["instruction"],
                    fps=start["fps"],
                    robot_type=start["robot_type"],
                    source=start["source"],
                    policy=start["policy"],
                    expert_kind=start["expert_kind"],
                    operator_id=start["operator_id"],
                    schedule=start["schedule"],
                    state_dim=start["state_dim"],
                    action_dim=start["action_dim"],
                    cameras=[CameraSpec(*c) for c in start["cameras"]],
                )
                for state, action, actor, images, reward, success, ek, lat, ts in steps:
                    rec.step(
                        state,
                        action,
                        actor=actor,
                        images=images,
                        reward=reward,
                        success=success,
                        expert_kind=ek,
                        expert_latency_s=lat,
                        timestamp_s=ts,
                    )
                rec.end_episode(reason=start["reason"])
                n_frames += len(steps)
                n_eps += 1
                bar.update(len(steps))
        files.append(
            {
                "path": path.name,
                "client": j % clients,
                "episodes": n_eps,
                "frames": n_frames,
                "bytes": path.stat().st_size,
            }
        )
    bar.close()
    m = {
        "pool": pool.name,
        "files": files,
        "frames": sum(f["frames"] for f in files),
        "episodes": sum(f["episodes"] for f in files),
        "bytes": sum(f["bytes"] for f in files),
    }
    manifest.write_text(json.dumps(m, indent=2) + "\n")
    return d, m


# ------------------------------------------------------------------------------------------ timing


def local_ingest(collab_data: Path, files: list[Path], dataset: Path) -> dict:
    cmd = [str(collab_data), "ingest", *map(str, files), "--dataset", str(dataset), "--json", "--no-quarantine"]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"collab-data ingest failed ({p.returncode}): {p.stderr[-2000:]}")
    r = json.loads(p.stdout)
    return {
        "wall_s": wall,
        "frames": r["frames_added"],
        "episodes": r["episodes_added"],
        "commits": len(r.get("commits") or []),
        "fps": r["frames_added"] / wall,
    }


def per_file_ingest(collab_data: Path, files: list[Path], dataset: Path) -> dict:
    from tqdm import tqdm

    frames = episodes = 0
    t = time.perf_counter()
    for f in tqdm(files, desc="per-file ingest", unit="file", dynamic_ncols=True, leave=False):
        p = subprocess.run(
            [str(collab_data), "ingest", str(f), "--dataset", str(dataset), "--json", "--no-quarantine"],
            capture_output=True,
            text=True,
        )
        if p.returncode != 0:
            raise SystemExit(f"collab-data ingest {f} failed ({p.returncode}): {p.stderr[-2000:]}")
        r = json.loads(p.stdout)
        frames += r["frames_added"]
        episodes += r["episodes_added"]
    wall = time.perf_counter() - t
    return {"wall_s": wall, "frames": frames, "episodes": episodes, "commits": len(files), "fps": frames / wall}


def upload_all(port: int, token: str, by_client: dict[int, list[tuple[Path, dict]]], timeout_s: float) -> dict:
    """Each client uploads its files one after another on its own keep-alive connection."""
    from tqdm import tqdm

    n_files = sum(len(v) for v in by_client.values())
    bar = tqdm(total=n_files, desc=f"{len(by_client)} clients uploading", unit="file", dynamic_ncols=True)
    lock = threading.Lock()
    start = threading.Barrier(len(by_client) + 1)
    results: dict[int, list[dict]] = {c: [] for c in by_client}
    errors: list[str] = []
    deadline = [0.0]

    def client(cid: int, files: list[tuple[Path, dict]]) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout_s)
        try:
            start.wait()
            for path, meta in files:
                if time.perf_counter() > deadline[0]:
                    errors.append(f"client {cid}: stopped at the time limit ({timeout_s:.0f} s)")
                    return
                t = time.perf_counter()
                with open(path, "rb") as body:
                    conn.request(
                        "POST",
                        f"/v1/datasets/{DATASET}/recordings",
                        body=body,
                        headers={
                            "Authorization": f"Bearer {token}",
                            "Content-Type": "application/octet-stream",
                            "Content-Length": str(meta["bytes"]),
                        },
                    )
                    resp = conn.getresponse()
                    text = resp.read()
                e = time.perf_counter()
                try:
                    v = json.loads(text)
                except ValueError:
                    v = {"raw": text[:300].decode(errors="replace")}
                ok = (
                    resp.status == 200 and v.get("status") == "ingested" and v.get("episodes_added") == meta["episodes"]
                )
                if not ok:
                    errors.append(f"client {cid} {path.name}: {resp.status} {json.dumps(v)[:400]}")
                results[cid].append(
                    {
                        "file": path.name,
                        "status": resp.status,
                        "seconds": e - t,
                        "end": e,
                        "version": v.get("version"),
                        "frames": meta["frames"] if ok else 0,
                        "bytes": meta["bytes"],
                        "replayed": v.get("replayed"),
                    }
                )
                with lock:
                    bar.update(1)
        except Exception as e:  # a broken connection: reported, the run fails below
            errors.append(f"client {cid}: {type(e).__name__}: {e}")
        finally:
            conn.close()

    threads = [threading.Thread(target=client, args=(c, fs), daemon=True) for c, fs in by_client.items()]
    for th in threads:
        th.start()
    t0 = time.perf_counter()
    deadline[0] = t0 + timeout_s
    start.wait()
    for th in threads:
        th.join(timeout=max(1.0, deadline[0] + 60 - time.perf_counter()))
    bar.close()
    ups = [u for us in results.values() for u in us]
    t_end = max((u["end"] for u in ups), default=time.perf_counter())
    wall = t_end - t0
    frames = sum(u["frames"] for u in ups)
    secs = sorted(u["seconds"] for u in ups)
    return {
        "wall_s": wall,
        "frames": frames,
        "fps": frames / wall if wall > 0 else 0.0,
        "uploads": len(ups),
        "commits": len({u["version"] for u in ups if u["version"] is not None}),
        "upload_seconds_p50": secs[len(secs) // 2] if secs else None,
        "upload_seconds_max": secs[-1] if secs else None,
        "errors": errors,
        "per_client": {str(c): len(us) for c, us in results.items()},
        "still_running": [th.name for th in threads if th.is_alive()],
    }


def dataset_frames(collab_data: Path, ds: Path) -> int:
    p = subprocess.run([str(collab_data), "info", str(ds), "--json"], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"collab-data info {ds}: {p.stderr}")
    info = json.loads(p.stdout)
    return int(info.get("total_frames", info.get("info", {}).get("total_frames", -1)))


# -------------------------------------------------------------------------------------------- main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=OUT_DEFAULT, help="work folder (pool, files, datasets; git-ignored)")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "upload_ingest.json")
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--files-per-client", type=int, default=8)
    ap.add_argument("--frames", type=int, default=300_000, help="frames in all the recordings together")
    ap.add_argument("--suite", default="MT10")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--pool-episodes-per-task", type=int, default=5, help="real episodes collected per task")
    ap.add_argument("--collect-workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1, help="measure local and collabd this many times, alternating")
    ap.add_argument("--no-per-file", action="store_true", help="skip the one-ingest-per-file diagnostic")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="the uploads stop after this long")
    ap.add_argument("--keep", action="store_true", help="keep the datasets and the server's data")
    ap.add_argument("--quick", action="store_true", help="12,000 frames, 2 files per client, a 1-episode-per-task pool")
    args = ap.parse_args()
    if args.quick:
        for k, v in {"frames": 12_000, "files_per_client": 2, "pool_episodes_per_task": 1}.items():
            if getattr(args, k) == ap.get_default(k):
                setattr(args, k, v)
    install_sigterm_exit()
    args.out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    t_start = time.monotonic()

    pool = collect_pool(args.out, args.suite, args.pool_episodes_per_task, args.image_size, args.collect_workers)
    pool_meta = json.loads((pool / "pool.json").read_text())
    files_dir, manifest = write_files(args.out, pool, args.clients * args.files_per_client, args.frames, args.clients)
    files = [files_dir / f["path"] for f in manifest["files"]]
    by_client: dict[int, list] = {}
    for f in manifest["files"]:
        by_client.setdefault(f["client"], []).append((files_dir / f["path"], f))
    for f in files:  # page cache warm for every contender
        f.read_bytes()
    total = manifest["frames"]
    print(
        f"{len(files)} recordings, {manifest['episodes']} episodes, {total} frames, "
        f"{manifest['bytes'] / 2**20:.0f} MiB (pool: {pool_meta['episodes']} real episodes)",
        flush=True,
    )

    tmp = Path(tempfile.mkdtemp(prefix="run-", dir=args.out))
    runs: dict[str, list[dict]] = {"local": [], "per_file": [], "collabd": []}
    server = None
    try:
        bins = copy_binaries(tmp / "bin")
        for rep in range(args.repeats):
            ds = tmp / f"local-{rep}"
            r = local_ingest(bins["collab-data"], files, ds)
            r["dataset_frames"] = dataset_frames(bins["collab-data"], ds)
            runs["local"].append(r)
            print(
                f"local    {r['frames']:>8} frames {r['wall_s']:>7.2f} s {r['fps']:>8.0f} frames/s "
                f"({r['commits']} commits)",
                flush=True,
            )
            if not args.keep:
                shutil.rmtree(ds.parent / f"{ds.name}.collab", ignore_errors=True)
                ds.unlink(missing_ok=True)

            data = tmp / f"collabd-{rep}"
            server, port, tokens = start_collabd(bins["collabd"], data)
            try:
                conn = KeepAlive(port)
                st, _ = conn.request(
                    KeepAlive.get_request("/readyz", port, {"Authorization": f"Bearer {tokens['read']}"})
                )
                conn.close()
                if st != 200:
                    raise SystemExit(f"collabd /readyz answered {st}")
                r = upload_all(port, tokens["ingest"], by_client, args.timeout_s)
                conn = KeepAlive(port)
                st, body = conn.request(
                    KeepAlive.get_request(
                        f"/v1/datasets/{DATASET}", port, {"Authorization": f"Bearer {tokens['read']}"}
                    )
                )
                conn.close()
                r["dataset_info_status"] = st
            finally:
                server.stop()
                server = None
            r["dataset_frames"] = dataset_frames(bins["collab-data"], data / "datasets" / DATASET)
            runs["collabd"].append(r)
            print(
                f"collabd  {r['frames']:>8} frames {r['wall_s']:>7.2f} s {r['fps']:>8.0f} frames/s "
                f"({r['uploads']} uploads, {r['commits']} commits, {len(r['errors'])} errors)",
                flush=True,
            )
            for e in r["errors"][:10]:
                print(f"  error: {e}", flush=True)
            if not args.keep:
                shutil.rmtree(data, ignore_errors=True)

            if not args.no_per_file and rep == 0:
                ds = tmp / "per-file"
                r = per_file_ingest(bins["collab-data"], files, ds)
                r["dataset_frames"] = dataset_frames(bins["collab-data"], ds)
                runs["per_file"].append(r)
                print(
                    f"per-file {r['frames']:>8} frames {r['wall_s']:>7.2f} s {r['fps']:>8.0f} frames/s "
                    f"({r['commits']} commits)",
                    flush=True,
                )
    finally:
        if server is not None:
            server.stop()
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)

    def median(xs: list[float]) -> float:
        s = sorted(xs)
        return s[len(s) // 2] if len(s) % 2 else (s[len(s) // 2 - 1] + s[len(s) // 2]) / 2

    local_fps = median([r["fps"] for r in runs["local"]])
    server_fps = median([r["fps"] for r in runs["collabd"]])
    per_file_fps = median([r["fps"] for r in runs["per_file"]]) if runs["per_file"] else None
    ratio = server_fps / local_fps
    complete = all(
        r["frames"] == total and r["dataset_frames"] == total and not r.get("errors")
        for rs in runs.values()
        for r in rs
    )
    results = {
        "benchmark": f"upload ingest: {args.clients} concurrent clients POSTing recordings to collabd (one dataset) vs "
        "`collab-data ingest` of the same files locally",
        "recordings": {
            "files": len(files),
            "files_per_client": args.files_per_client,
            "clients": args.clients,
            "frames": total,
            "episodes": manifest["episodes"],
            "bytes": manifest["bytes"],
            "frames_per_file_mean": total / len(files),
            "source": f"real MetaWorld episodes (collab collect {args.suite}, scripted expert, "
            f"{args.image_size}px PNG), {pool_meta['episodes']} in the pool, re-recorded with fresh uids",
            "pool": pool_meta,
        },
        "runs": runs,
        "frames_per_s": {"local": local_fps, "collabd": server_fps, "local_one_ingest_per_file": per_file_fps},
        "ratio_collabd_over_local": ratio,
        "ratio_collabd_over_local_per_file": server_fps / per_file_fps if per_file_fps else None,
        "all_frames_landed": complete,
        "targets": {"ratio": TARGET_RATIO, "met": ratio >= TARGET_RATIO},
        "settings": {"repeats": args.repeats, "quick": args.quick, "timeout_s": args.timeout_s},
        "machine": {**machine_info(), "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
        "runtime_s": time.monotonic() - t_start,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2) + "\n")

    print(
        f"\n{total} frames in {len(files)} recordings ({manifest['bytes'] / 2**20:.0f} MiB), "
        f"{args.clients} clients x {args.files_per_client} files"
    )
    print(f"{'':<44} {'seconds':>8} {'frames/s':>10} {'MiB/s':>7} {'commits':>8} {'vs local':>9}")
    rows = [
        ("collab-data ingest (all files, one process)", runs["local"]),
        ("collab-data ingest per file (one commit each)", runs["per_file"]),
        (f"collabd, {args.clients} clients uploading", runs["collabd"]),
    ]
    for label, rs in rows:
        if not rs:
            continue
        fps = median([r["fps"] for r in rs])
        wall = median([r["wall_s"] for r in rs])
        print(
            f"{label:<44} {wall:>8.2f} {fps:>10.0f} {manifest['bytes'] / 2**20 / wall:>7.1f} "
            f"{rs[0]['commits']:>8} {fps / local_fps:>8.0%}"
        )
    print(
        f"\ncollabd / local = {ratio:.0%} (target >= {TARGET_RATIO:.0%}: "
        f"{'met' if ratio >= TARGET_RATIO else 'NOT met'}); every frame landed once: {complete}"
    )
    print(
        f"loadavg {load_before[0]:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} shared cores "
        "(other builds run here: expect noise)"
    )
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
