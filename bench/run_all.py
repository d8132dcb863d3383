"""Every benchmark of the project in one go, one table: our figure, the peer's figure measured in
the same run, the ratio.

    bench/run [--only NAME ...] [--list] [--quick] [--out bench/results] [--work bench/out/run] [--verbose]

(`bench/run` runs this file with the project's .venv Python.) Each benchmark is one of the
existing bench scripts, run as its own process with its usual CLI plus ``--json PATH``; its
figures are read from that JSON (never from its printed text) and it can still be run alone,
by its own script or with ``bench/run --only NAME``:

    ingest    bench/ingest_vs_lerobot.py       frames/s, collab-data ingest vs LeRobot's writer
    loader    bench/loader_vs_lerobot.py       frames/s, FrameLoader vs LeRobotDataset (random; history+chunk)
    overhead  bench/runtime_bench.py (overhead) steps/s, the runner's episode loop vs a bare env loop
    render    bench/runtime_bench.py (render)  frames/s at 64 px, our fast settings vs MuJoCo's default quality
    train     bench/train_throughput.py        samples/s, a VLA head fed by FrameLoader vs LeRobotDataset+DataLoader
    deploy    bench/deploy_query_vs_mlflow.py  req/s, collabd's deployment query vs MLflow's registry
    upload    bench/upload_ingest.py           frames/s, 4 clients uploading to collabd vs local collab-data ingest
    ray       bench/ray_eval.py                episodes/s, MT10 evaluation on Ray (2 CPUs) vs 2 local workers
    s3        bench/s3_io.py                   frames/s, ingest and random reads on S3 (moto) vs local disk
    ros2      bench/ros2_import.py             frames/s, collab-data import of ROS 2 MCAP vs ingest of collab.v1

Writes OUT/bench_run.json (machine, date, git commit, mode; per row: benchmark, metric, unit,
ours, peer, peer_value, ratio, wall_s, command, status ok / failed / skipped with its reason
or error tail) and OUT/bench_run.md (the table under a machine + date header). ``ratio`` is
ours / peer; every metric is higher-is-better, so a ratio above 1 means ours is ahead (for
``overhead``, ``upload`` and ``ray`` the peer is our own baseline: 1.0 would be no cost at all). A
failing benchmark is reported as failed and the rest still run; the exit status is 1 if any
failed. The benchmarks' own JSON and logs stay under --work (git-ignored).

For other documents: ``markdown_table(results)`` renders the table (only) from a loaded
bench_run.json dict or its path, ``markdown_report(results)`` the whole bench_run.md:

    from run_all import markdown_table          # with bench/ on sys.path
    print(markdown_table("bench/results/bench_run.json"))
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
PYTHON = ROOT / ".venv" / "bin" / "python"
RELEASE = ROOT / "target" / "release"
FORMAT = "collab.bench_run.v1"

Row = dict[str, Any]


@dataclass
class Bench:
    name: str
    title: str
    script: str
    args: list[str]  # full size (the default of bench/run)
    quick: list[str]  # --quick
    extract: Callable[[dict], list[Row]]
    metrics: list[str]  # the rows it reports (shown as failed / skipped when it does not run)
    needs: list[str] = field(default_factory=list)  # target/release binaries
    timeout_s: float = 900.0
    quick_timeout_s: float = 420.0
    note: str = ""


def row(metric: str, unit: str, ours: float, peer: str, peer_value: float, **details: Any) -> Row:
    return {"metric": metric, "unit": unit, "ours": ours, "peer": peer, "peer_value": peer_value,
            "ratio": ours / peer_value if ours is not None and peer_value else None, "details": details}


# -- reading each benchmark's JSON ------------------------------------------------------------
def x_ingest(j: dict) -> list[Row]:
    f = j["frames_per_s"]
    return [row("ingest frames/s", "frames/s", f["collab_data_ingest"], "LeRobotDataset writer", f["lerobot_writer"],
                frames=j["frames"], images=j["images"], recorder_mcap_write_frames_per_s=f["recorder_mcap_write"],
                note="ours: collab-data ingest of the recorder's MCAP (PNG already encoded by the recorder); "
                "peer: add_frame + save_episode + finalize of uint8 frames (it PNG-encodes them)")]


def x_loader(j: dict) -> list[Row]:
    out = []
    for key, metric in (("random", "random access frames/s"), ("window", "history + chunk frames/s")):
        w = j["workloads"][key]
        out.append(row(metric, "frames/s", w["ours_frames_per_s"], "LeRobotDataset[i]", w["lerobot_frames_per_s"],
                       workload=w["name"], batch=j["batch"], frames=j["episodes"] * j["frames_per_episode"],
                       ours_one_frame_per_call=w["ours_one_per_call_frames_per_s"]))
    return out


def x_overhead(j: dict) -> list[Row]:
    o = j["overhead"]
    bare = o["bare"]["steps_per_s"]
    return [
        row("runner steps/s (no recording)", "steps/s", o["runner_no_recording"]["steps_per_s"],
            "bare env.step + render loop", bare, overhead_pct=o["runner_no_recording"]["overhead_pct"],
            steps=o["bare"]["steps"]),
        row("runner steps/s (recording MCAP)", "steps/s", o["runner_recording"]["steps_per_s"],
            "bare env.step + render loop", bare, overhead_pct=o["runner_recording"]["overhead_pct"],
            bytes_per_step=o["runner_recording"]["bytes_per_step"]),
    ]


def x_render(j: dict) -> list[Row]:
    r = j["render_fps"]
    return [row("render fps, 64 px", "frames/s", r["fast_64"], "mujoco.Renderer, default visual quality",
                r["default_64"], fast_96=r["fast_96"], fast_128=r["fast_128"], fast_224=r["fast_224"])]


def x_train(j: dict) -> list[Row]:
    b = j["lerobot_best"]
    return [row("training samples/s (vla-continuous)", "samples/s", j["ours"]["samples_per_s"],
                f"LeRobotDataset + DataLoader (num_workers={b['workers']})", b["samples_per_s"],
                batch=j["batch"], steps=j["steps"], ours_data_wait_share=j["ours"]["data_wait_share"],
                peer_data_wait_share=b["data_wait_share"],
                peer_all={str(p["workers"]): p["samples_per_s"] for p in j["lerobot"]})]


def x_deploy(j: dict) -> list[Row]:
    s, q = j["sustained"], j["sequential"]
    mlflow = f"MLflow {j['mlflow']['version']}"
    mc = q.get("MlflowClient.get_model_version_by_alias", {})
    return [
        row("deployment query, sustained req/s", "req/s", s["collabd"]["rps"], f"{mlflow} server (REST alias)",
            s["mlflow"]["rps"], collabd_ladder_topped_out=s["collabd"]["ladder_topped_out"],
            collabd_p99_ms=(s["collabd"]["step"] or {}).get("p99_ms"),
            mlflow_p99_ms=(s["mlflow"]["step"] or {}).get("p99_ms"), p99_limit_ms=j["settings"]["p99_limit_ms"]),
        row("deployment query, sequential req/s", "req/s", q["collabd"]["rps"], f"{mlflow} server (REST alias)",
            q["mlflow"]["rps"], collabd_p50_ms=q["collabd"]["p50_ms"], mlflow_p50_ms=q["mlflow"]["p50_ms"]),
        row("registry resolve from Python, calls/s", "calls/s",
            q["in-process Registry.resolve (collab._core)"]["rps"], f"{mlflow} MlflowClient.get_model_version_by_alias",
            mc.get("rps"), note="ours in process (collab._core); MLflow's client over HTTP to its server"),
    ]


def x_upload(j: dict) -> list[Row]:
    f = j["frames_per_s"]
    c = j["recordings"]["clients"]
    return [row(f"upload ingest frames/s ({c} clients)", "frames/s", f["collabd"], "local collab-data ingest",
                f["local"], frames=j["recordings"]["frames"], files=j["recordings"]["files"],
                all_frames_landed=j["all_frames_landed"])]


def x_ray(j: dict) -> list[Row]:
    e = j["episodes_per_s"]
    s = j["settings"]
    return [row(f"evaluation episodes/s on Ray ({s['ray_cpus']} CPUs)", "episodes/s", e["ray"],
                f"local worker processes ({s['workers']})", e["local"], episodes=j["episodes"],
                same_outcomes=j["same_outcomes"],
                projected_episodes_per_s={n: p["episodes_per_s"] for n, p in j["projection"].items()},
                note="one node; N machines: arithmetic (N x the one-node figure), not measured")]


def x_s3(j: dict) -> list[Row]:
    i, r = j["ingest"], j["read"]
    return [
        row("ingest frames/s to S3 (moto, loopback)", "frames/s", i["s3"]["fps"], "collab-data ingest to local disk",
            i["local"]["fps"], frames=j["frames"], bytes=j["bytes"]),
        row("random-access read frames/s from S3, cold (pull included)", "frames/s", r["s3_cold"]["fps_with_open"],
            "FrameLoader on local disk (open included)", r["local"]["fps_with_open"], batch=r["batch"],
            batches=r["batches"], pull_s=r["s3_cold"]["open_s"]),
        row("random-access read frames/s from S3, warm mirror", "frames/s", r["s3_warm"]["fps"],
            "FrameLoader on local disk", r["local"]["fps"], batch=r["batch"], batches=r["batches"]),
    ]


def x_ros2(j: dict) -> list[Row]:
    f = j["frames_per_s"]
    return [row("ROS 2 import frames/s (mapping, 10 Hz)", "frames/s", f["import"],
                "collab-data ingest of the same episodes (collab.v1)", f["ingest"], frames=j["frames"],
                ros2_messages=j["ros2_messages"], python_decode_frames_per_s=f["python_decode"],
                python_decode_messages_per_s=j["python_decode"]["messages_per_s"], target_ratio=j["target_ratio"],
                note="JointState 100 Hz + 64x64 rgb8 Image 30 Hz + Twist 50 Hz per episode file, written with "
                "mcap_ros2's writer; python_decode: mcap_ros2's decoder alone on the same files")]

BENCHES = [
    Bench("ingest", "ingest vs LeRobot's writer", "ingest_vs_lerobot.py",
          ["--episodes", "100", "--frames", "200"], ["--episodes", "10", "--frames", "100"],
          x_ingest, ["ingest frames/s"], needs=["collab-data"]),
    Bench("loader", "loader vs LeRobotDataset", "loader_vs_lerobot.py",
          [], ["--episodes", "10", "--frames", "100", "--lerobot-samples", "300", "--lerobot-window-samples", "100",
               "--ours-samples", "4096"],
          x_loader, ["random access frames/s", "history + chunk frames/s"], needs=["collab-data"]),
    Bench("overhead", "runner overhead vs a bare loop", "runtime_bench.py",
          ["--skip", "render", "encode", "collect", "--collect-episodes-per-task", "0", "--overhead-repeats", "5"],
          ["--skip", "render", "encode", "collect", "--collect-episodes-per-task", "0",
           "--overhead-tasks", "reach-v3", "pick-place-v3", "--overhead-episodes-per-task", "1",
           "--overhead-repeats", "2"],
          x_overhead, ["runner steps/s (no recording)", "runner steps/s (recording MCAP)"]),
    Bench("render", "render fps", "runtime_bench.py",
          ["--skip", "encode", "overhead", "collect", "--collect-episodes-per-task", "0"],
          ["--skip", "encode", "overhead", "collect", "--collect-episodes-per-task", "0", "--render-frames", "60",
           "--default-quality-frames", "4"],
          x_render, ["render fps, 64 px"]),
    Bench("train", "training samples/s", "train_throughput.py",
          [], ["--episodes", "4", "--frames", "100", "--steps", "8", "--batch", "32", "--lerobot-workers", "0"],
          x_train, ["training samples/s (vla-continuous)"], needs=["collab-data"]),
    Bench("deploy", "deployment query vs MLflow", "deploy_query_vs_mlflow.py",
          ["--quiet-wait-s", "60"], ["--quick", "--quiet-wait-s", "20"],
          x_deploy, ["deployment query, sustained req/s", "deployment query, sequential req/s",
                     "registry resolve from Python, calls/s"], needs=["collab-data", "collabd"],
          note="MLflow is installed by the script into bench/out/.venv-mlflow on first use"),
    Bench("upload", "upload ingest vs local ingest", "upload_ingest.py",
          ["--frames", "120000", "--files-per-client", "4", "--no-per-file"], ["--quick", "--no-per-file"],
          x_upload, ["upload ingest frames/s (4 clients)"], needs=["collab-data", "collabd"]),
    Bench("ray", "MT10 evaluation on Ray vs local", "ray_eval.py", [], ["--quick"],
          x_ray, ["evaluation episodes/s on Ray (2 CPUs)"],
          note="starts its own one-node Ray cluster on loopback (ray start --head, private temp dir)"),
    Bench("s3", "datasets on S3 vs local disk", "s3_io.py", [], ["--quick"],
          x_s3, ["ingest frames/s to S3 (moto, loopback)", "random-access read frames/s from S3, cold (pull included)",
                 "random-access read frames/s from S3, warm mirror"], needs=["collab-data"],
          note="starts moto's S3 server on 127.0.0.1 (no network: what the protocol costs, not a bucket's latency)"),
    Bench("ros2", "ROS 2 import vs collab.v1 ingest", "ros2_import.py", [], ["--quick"],
          x_ros2, ["ROS 2 import frames/s (mapping, 10 Hz)"], needs=["collab-data"]),
]
BY_NAME = {b.name: b for b in BENCHES}


# -- running ------------------------------------------------------------------------------------
def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "python"), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
    env.setdefault("TQDM_DISABLE", "1")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def tail(path: Path, lines: int = 25) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.replace("\r", "\n").splitlines()[-lines:])


def stop_group(proc: subprocess.Popen) -> None:
    """TERM the benchmark's process group (its servers stop on TERM), then KILL what is left."""
    for sig, wait in ((signal.SIGTERM, 20.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def run_one(b: Bench, quick: bool, work: Path, verbose: bool) -> dict:
    jpath = work / "json" / f"{b.name}.json"
    log = work / "logs" / f"{b.name}.log"
    jpath.parent.mkdir(parents=True, exist_ok=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    jpath.unlink(missing_ok=True)
    cmd = [str(PYTHON), str(BENCH / b.script), *(b.quick if quick else b.args), "--json", str(jpath)]
    if b.name in ("ingest", "loader", "train"):
        cmd += ["--out", str(work / b.name)]
    shown = " ".join(os.path.relpath(c, ROOT) if c.startswith(str(ROOT)) else c for c in cmd)
    res: dict[str, Any] = {"name": b.name, "title": b.title, "command": shown, "json": str(jpath), "log": str(log)}
    missing = [n for n in b.needs if not (RELEASE / n).exists()]
    if missing:
        return {**res, "status": "skipped", "wall_s": 0.0,
                "reason": f"target/release/{', '.join(missing)} missing (cargo build --release)", "rows": []}
    timeout = b.quick_timeout_s if quick else b.timeout_s
    t0 = time.monotonic()
    with open(log, "w") as f:
        f.write(f"$ {shown}\n")
        f.flush()
        proc = subprocess.Popen(cmd, cwd=ROOT, env=child_env(), stdin=subprocess.DEVNULL,
                                stdout=None if verbose else f, stderr=subprocess.STDOUT if not verbose else None,
                                start_new_session=True)
        try:
            rc = proc.wait(timeout)
            reason = None if rc == 0 else f"exit status {rc}"
        except subprocess.TimeoutExpired:
            stop_group(proc)
            rc, reason = None, f"timed out after {timeout:.0f} s"
        except BaseException:
            stop_group(proc)
            raise
    res["wall_s"] = time.monotonic() - t0
    if reason is None:
        try:
            rows = b.extract(json.loads(jpath.read_text()))
            return {**res, "status": "ok", "rows": rows}
        except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
            reason = f"reading {jpath.name}: {type(e).__name__}: {e}"
    return {**res, "status": "failed", "reason": reason, "error_tail": tail(log), "rows": []}


# -- the record ---------------------------------------------------------------------------------
def git_commit() -> dict:
    def git(*a: str) -> str:
        p = subprocess.run(["git", "--no-optional-locks", *a], cwd=ROOT, capture_output=True, text=True, timeout=30)
        return p.stdout.strip() if p.returncode == 0 else ""

    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    return {"commit": git("rev-parse", "HEAD") or None, "dirty": dirty}


def machine() -> dict:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        kb = next(line for line in Path("/proc/meminfo").read_text().splitlines() if line.startswith("MemTotal"))
        mem = round(int(kb.split()[1]) / 2**20, 1)
    except (OSError, StopIteration, ValueError):
        pass
    versions = {}
    for pkg in ("torch", "lerobot", "mujoco", "numpy"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return {"cpus": os.cpu_count(), "cpu_model": model, "memory_gib": mem, "platform": platform.platform(),
            "python": sys.version.split()[0], "gpu": None, "packages": versions}


def flat_rows(done: list[dict]) -> list[dict]:
    """One entry per table row: the row's figures with its benchmark's status, wall time and command."""
    out = []
    for r in done:
        b = BY_NAME.get(r["name"])
        rows = r.get("rows") or [{"metric": m, "unit": None, "ours": None, "peer": None, "peer_value": None,
                                  "ratio": None, "details": {}} for m in (b.metrics if b else ["-"])]
        for x in rows:
            out.append({"benchmark": r["name"], **x, "status": r["status"], "reason": r.get("reason"),
                        "wall_s": r.get("wall_s"), "command": r.get("command")})
    return out


def _num(v: float | None, unit: str | None = None) -> str:
    if v is None:
        return "-"
    s = f"{v:,.0f}" if abs(v) >= 100 else f"{v:.1f}" if abs(v) >= 10 else f"{v:.2f}"
    return f"{s} {unit}" if unit else s


def _load(results: dict | str | os.PathLike) -> dict:
    return results if isinstance(results, dict) else json.loads(Path(results).read_text())


def markdown_table(results: dict | str | os.PathLike) -> str:
    """The table `benchmark | metric | ours | peer | peer value | ratio` of a bench_run.json
    (a loaded dict or its path); a failed or skipped benchmark shows its status in `ours`."""
    res = _load(results)
    lines = ["| benchmark | metric | ours | peer | peer value | ratio |", "| --- | --- | ---: | --- | ---: | ---: |"]
    for r in res["rows"]:
        if r["status"] != "ok":
            ours = f"**{r['status']}**" + (f": {r['reason']}" if r.get("reason") else "")
            lines.append(f"| {r['benchmark']} | {r['metric']} | {ours.replace('|', '/')} | - | - | - |")
            continue
        ratio = f"{r['ratio']:.2f}x" if r["ratio"] is not None else "-"
        lines.append(f"| {r['benchmark']} | {r['metric']} | {_num(r['ours'], r['unit'])} | {r['peer']} "
                     f"| {_num(r['peer_value'], r['unit'])} | {ratio} |")
    return "\n".join(lines) + "\n"


def markdown_report(results: dict | str | os.PathLike) -> str:
    """bench_run.md: a machine + date header, `markdown_table`, each benchmark's wall time and command."""
    res = _load(results)
    m, g = res["machine"], res["git"]
    commit = (g["commit"] or "unknown")[:12] + (" (with uncommitted changes)" if g["dirty"] else "")
    la = res["loadavg_before"], res["loadavg_after"]
    out = [
        f"# Benchmarks ({'quick' if res['quick'] else 'default'} size)\n",
        f"- date: {res['date']}; commit {commit}; whole run {res['wall_s']:.0f} s",
        f"- machine: {m['cpus']} CPUs ({m['cpu_model'] or m['platform']}), {m['memory_gib']} GiB, no GPU; "
        f"Python {m['python']}, " + ", ".join(f"{k} {v}" for k, v in m["packages"].items()),
        f"- load average (1 min) {la[0][0]:.2f} before, {la[1][0]:.2f} after: the cores are shared with other "
        "work, so figures carry noise; each ours/peer pair ran in the same process or right after each other",
        "- ratio = ours / peer; every metric is higher-is-better. For `overhead` and `upload` the peer is our "
        "own baseline (a bare loop, a local ingest), so 1.0 means no cost.\n",
        markdown_table(res),
        "| benchmark | status | wall s | command |",
        "| --- | --- | ---: | --- |",
    ]
    for b in res["benchmarks"]:
        out.append(f"| {b['name']} | {b['status']} | {b.get('wall_s') or 0:.0f} | `{b['command']}` |")
    failed = [b for b in res["benchmarks"] if b["status"] == "failed"]
    for b in failed:
        out.append(f"\n{b['name']} failed ({b['reason']}):\n\n```\n{b.get('error_tail', '')}\n```")
    out.append("\nWritten by `bench/run` (bench/run_all.py) from each benchmark's own JSON.")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/run", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", metavar="NAME", choices=list(BY_NAME), help="run only these benchmarks")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and their commands, run nothing")
    ap.add_argument("--quick", action="store_true", help="small sizes (a few minutes in all)")
    ap.add_argument("--out", type=Path, default=BENCH / "results", help="where bench_run.json / .md go")
    ap.add_argument("--work", type=Path, default=ROOT / "bench" / "out" / "run",
                    help="the benchmarks' own JSON, logs and data (git-ignored)")
    ap.add_argument("--verbose", action="store_true", help="show each benchmark's output instead of logging it")
    a = ap.parse_args(argv)
    chosen = [BY_NAME[n] for n in a.only] if a.only else BENCHES
    if a.list:
        for b in chosen:
            print(f"{b.name:<9} {b.title:<32} bench/{b.script} {' '.join(b.quick if a.quick else b.args)}")
        return 0
    work = a.work.resolve()
    t_run, load_before = time.monotonic(), os.getloadavg()
    date = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    print(f"bench/run: {len(chosen)} benchmark(s), {'quick' if a.quick else 'default'} size; logs in "
          f"{os.path.relpath(work / 'logs', ROOT)}", flush=True)
    done = []
    for i, b in enumerate(chosen, 1):
        print(f"[{i}/{len(chosen)}] {b.name:<9} started  {dt.datetime.now().strftime('%H:%M:%S')}  ({b.title})",
              flush=True)
        r = run_one(b, a.quick, work, a.verbose)
        done.append(r)
        if r["status"] == "ok":
            figs = "; ".join(f"{x['metric']}: {_num(x['ours'])} vs {_num(x['peer_value'])}"
                             + (f" ({x['ratio']:.2f}x)" if x["ratio"] is not None else "") for x in r["rows"])
        else:
            figs = r["reason"]
        print(f"[{i}/{len(chosen)}] {b.name:<9} {r['status']:<7} {r['wall_s']:7.1f} s  {figs}", flush=True)
        if r["status"] == "failed":
            print("    " + r["error_tail"].replace("\n", "\n    ")[-3000:], flush=True)
    results = {
        "format": FORMAT,
        "date": date,
        "quick": a.quick,
        "machine": machine(),
        "git": git_commit(),
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "wall_s": time.monotonic() - t_run,
        "ratio": "ours / peer (every metric higher-is-better)",
        "benchmarks": [{k: v for k, v in r.items() if k != "rows"} for r in done],
        "rows": flat_rows(done),
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "bench_run.json").write_text(json.dumps(results, indent=2) + "\n")
    (a.out / "bench_run.md").write_text(markdown_report(results))
    print(f"\n{markdown_table(results)}\nwrote {a.out / 'bench_run.json'} and bench_run.md "
          f"({results['wall_s']:.0f} s in all)", flush=True)
    return 1 if any(r["status"] == "failed" for r in done) else 0


if __name__ == "__main__":
    sys.exit(main())
