"""The deployment query, collabd vs MLflow's model registry, same run, same client.

    .venv/bin/python bench/deploy_query_vs_mlflow.py [--quick] [--rates 50,100,...] [--step-s 3]

What is timed: `GET /v1/models/NAME@production` on collabd (the registry's resolve: version, uri,
sha256, dataset@version, metrics; the artifact's seal checked) against MLflow's REST equivalent
of `MlflowClient.get_model_version_by_alias`, `GET /api/2.0/mlflow/registered-models/alias?
name=NAME&alias=production`, on `mlflow server --backend-store-uri sqlite:///...` (its default
4 uvicorn workers; its job runner off: MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false, since its 8 idle
huey consumers poll at ~6% of a core each; --mlflow-jobs keeps it). Both on 127.0.0.1, each over
ONE persistent HTTP/1.1 connection (keep-alive, TCP_NODELAY) of the same minimal client
(bench/_service.py KeepAlive; reconnections are counted and reported).

Open loop: at each target rate, request i is scheduled at t0 + i/rate; it is sent at that time
or, when the previous reply came late, at once; its latency runs from the SCHEDULED time to the
end of the reply (no coordinated omission: a stall shows up in the latencies of every request
it delayed). A step lasts --step-s seconds (cut at 2x that plus 2 s, the unsent requests
counting as not achieved). A step passes when every reply is 200, the achieved rate is >= 95%
of the target and p99 <= --p99-limit-ms (50); a failing step is run again up to --trials times
in all (other tenants' load only ever adds latency). Rates run interleaved (collabd, then
MLflow, at each rate); a server's ladder stops after --stop-after consecutive failing steps;
then --refine bisection steps between its highest passing and lowest failing rate. The highest
sustained rate is the highest passing rate.

At each ladder rate collabd's /healthz runs paced too (the floor: this client, the kernel and
the machine's scheduling, no handler work), reported per rate.

Also, closed loop (back to back, --seq-s seconds): the deployment query on each server,
collabd's /healthz (no auth, no blocking pool) and /readyz (auth, the blocking pool, a registry
read) and MLflow's /health (the floors of this client + each HTTP stack), `Registry.resolve`
in process through collab._core, and `MlflowClient().get_model_version_by_alias` itself (the
Python client, in MLflow's venv). collabd's own request histogram of the route is read from
/metrics at the end.

Setup: a tiny checkpoint (`collab train --steps 3` on a 4-episode synthetic dataset; cached in
OUT/ckpt), registered with `collab-data registry register` and forced to production in a fresh
collabd data dir; MLflow gets one experiment run, one registered model, one version (source in
the run's artifacts) and the alias. MLflow is installed by this script into its own venv,
bench/out/.venv-mlflow (`pip install mlflow==3.18.*`; bench/out is git-ignored), never into the
project's .venv. Binaries are copied from target/release first (others rebuild them).

Writes bench/results/deploy_query_vs_mlflow.json (or --json PATH). Targets (issue 10): collabd
p99 <= 1 ms, sustained rate >= 10x MLflow's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _service import (
    ROOT,
    KeepAlive,
    Proc,
    copy_binaries,
    free_port,
    install_sigterm_exit,
    machine_info,
    pct,
)

OUT_ROOT = ROOT / "bench" / "out"
DEFAULT_OUT = OUT_ROOT / "deploy_query"
MLFLOW_VENV = OUT_ROOT / ".venv-mlflow"
MLFLOW_SPEC = "mlflow==3.18.*"
MODEL = "bench-policy"
TARGET_P99_MS = 1.0
TARGET_RATIO = 10.0
TINY = ["--model-arg", "d_model=32", "encoder_widths=[8,16]", "encoder_pool=2", "encoder_out_dim=32", "head_hidden=64"]


# ------------------------------------------------------------------------------------------ setup


def ensure_mlflow(venv: Path, spec: str) -> tuple[Path, str, str | None]:
    """MLflow in its own venv (created with this interpreter); returns (python, version, note)."""
    py = venv / "bin" / "python"
    if not py.exists():
        print(f"creating {venv} ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)

    def version() -> str | None:
        p = subprocess.run([str(py), "-c", "import mlflow; print(mlflow.__version__)"], capture_output=True, text=True)
        return p.stdout.strip() if p.returncode == 0 else None

    want = spec.split("==", 1)[1].rstrip(".*") if "==" in spec else ""
    have = version()
    note = None
    if have is None or (want and not have.startswith(want)):
        print(f"pip install {spec} into {venv} (a few minutes the first time) ...", flush=True)
        p = subprocess.run([str(py), "-m", "pip", "install", "-q", spec])
        if p.returncode != 0:
            note = f"`pip install {spec}` failed: took the newest 3.x instead"
            print(note, flush=True)
            subprocess.run([str(py), "-m", "pip", "install", "-q", "mlflow>=3,<4"], check=True)
        have = version()
        if have is None:
            raise SystemExit(f"mlflow does not import in {venv}")
    return py, have, note


def tiny_checkpoint(out: Path, collab_data: Path, retrain: bool) -> Path:
    """A checkpoint from `collab train --steps 3` on 4 synthetic episodes (cached)."""
    ckpt = out / "ckpt" / "run" / "checkpoint"
    if ckpt.exists() and not retrain:
        return ckpt
    import numpy as np

    from collab.record import CameraSpec, Recorder

    work = out / "ckpt"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:16, 0:16]
    base = np.stack([x * 16, y * 16, np.full_like(x, 96)], axis=-1).astype(np.uint8)
    with Recorder(work / "r.mcap", recording_uid="deploy-bench") as rec:
        for _ in range(4):
            rec.start_episode(
                task="reach-v3",
                instruction="reach the goal",
                fps=10.0,
                state_dim=4,
                action_dim=4,
                cameras=[CameraSpec("main", 16, 16, "png")],
            )
            for k in range(12):
                img = base.copy()
                img[k : k + 4, k : k + 4] = rng.integers(0, 256, size=3, dtype=np.uint8)
                s = rng.uniform(-1, 1, 4).astype(np.float32)
                rec.step(s, np.tanh(s).astype(np.float32), actor="expert", images={"main": img})
            rec.end_episode(reason="max_steps")
    subprocess.run(
        [str(collab_data), "ingest", str(work / "r.mcap"), "--dataset", str(work / "ds"), "--quiet"], check=True
    )
    print("collab train --steps 3 (tiny checkpoint) ...", flush=True)
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "collab",
            "train",
            "--dataset",
            f"{work / 'ds'}@1",
            "--model",
            "vla-continuous",
            "--steps",
            "3",
            "--batch",
            "4",
            "--out",
            str(work / "run"),
            "--no-progress",
            *TINY,
        ],
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        raise SystemExit(f"collab train failed:\n{p.stderr[-3000:]}")
    return ckpt


def setup_collabd(bins: dict, work: Path, ckpt: Path) -> tuple[Proc, int, str, dict]:
    data = work / "collabd"
    reg = data / "registry"

    def registry(*args: str) -> str:
        p = subprocess.run(
            [str(bins["collab-data"]), "registry", "--registry", str(reg), *args], capture_output=True, text=True
        )
        if p.returncode != 0:
            raise SystemExit(f"collab-data registry {' '.join(args)}: {p.stderr}")
        return p.stdout

    # init first (it refuses an existing config, not an existing folder), then the registry.
    proc, port, tokens = None, None, None
    init = subprocess.run([str(bins["collabd"]), "init", "--json", "--dir", str(data)], capture_output=True, text=True)
    if init.returncode != 0:
        raise SystemExit(f"collabd init: {init.stderr}")
    tokens = json.loads(init.stdout)["tokens"]
    v = json.loads(registry("register", MODEL, "--checkpoint", str(ckpt), "--json"))
    registry("promote", f"{MODEL}@{v['version']}", "--to", "production", "--force", "--reason", "benchmark")
    cfg = data / "collabd.toml"
    proc = Proc(
        [str(bins["collabd"]), "serve", "--config", str(cfg), "--listen", "127.0.0.1:0"],
        data / "serve.log",
        stdout_pipe=True,
    )
    try:
        addr = json.loads(proc.first_line(60))["listening"]
        port = int(addr.rsplit(":", 1)[1])
        conn = KeepAlive(port)
        raw = KeepAlive.get_request(
            f"/v1/models/{MODEL}@production", port, {"Authorization": f"Bearer {tokens['read']}"}
        )
        status, body = conn.request(raw)
        conn.close()
        if status != 200:
            raise SystemExit(f"collabd deployment query: {status} {body[:500]!r}")
        got = json.loads(body)
        if got.get("version") != v["version"]:
            raise SystemExit(f"collabd resolved an unexpected record: {body[:500]!r}")
    except BaseException:
        proc.stop()
        raise
    return proc, port, tokens["read"], got


def setup_mlflow(mlflow_bin: Path, work: Path, workers: int | None, jobs: bool) -> tuple[Proc, int, dict]:
    import httpx

    port = free_port()
    db = work / "mlflow.db"
    cmd = [
        str(mlflow_bin),
        "server",
        "--backend-store-uri",
        f"sqlite:///{db}",
        "--default-artifact-root",
        str(work / "mlartifacts"),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
    ]
    if workers:
        cmd += ["--workers", str(workers)]
    # MLflow 3.18 starts a job runner by default: 8 huey consumers that poll and take about 6% of a core
    # each, all the time. A registry serving deployment queries needs none of it, and on 2 shared cores
    # it would slow both servers; --mlflow-jobs keeps it.
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "true" if jobs else "false"}
    proc = Proc(cmd, work / "mlflow.log", env=env)
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 180
        with httpx.Client(base_url=base, timeout=30) as c:
            while True:
                if not proc.alive():
                    raise SystemExit(f"mlflow server exited: see {work / 'mlflow.log'}")
                try:
                    if c.get("/health").status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline:
                    raise SystemExit(f"mlflow server not up after 180 s: see {work / 'mlflow.log'}")
                time.sleep(0.5)

            def post(path: str, body: dict) -> dict:
                r = c.post(f"/api/2.0/mlflow/{path}", json=body)
                if r.status_code != 200:
                    raise SystemExit(f"mlflow {path}: {r.status_code} {r.text[:500]}")
                return r.json()

            run = post("runs/create", {"experiment_id": "0", "run_name": "bench"})["run"]["info"]
            post("runs/log-metric", {"run_id": run["run_id"], "key": "success_rate", "value": 0.5, "timestamp": 0})
            post("registered-models/create", {"name": MODEL})
            mv = post(
                "model-versions/create",
                {"name": MODEL, "source": f"{run['artifact_uri']}/model", "run_id": run["run_id"]},
            )["model_version"]
            post("registered-models/alias", {"name": MODEL, "alias": "production", "version": mv["version"]})
            r = c.get("/api/2.0/mlflow/registered-models/alias", params={"name": MODEL, "alias": "production"})
            if r.status_code != 200 or r.json()["model_version"]["version"] != mv["version"]:
                raise SystemExit(f"mlflow alias query: {r.status_code} {r.text[:500]}")
            got = r.json()
    except BaseException:
        proc.stop()
        raise
    return proc, port, got


# ---------------------------------------------------------------------------------------- timing


def tight_timer_slack() -> bool:
    """prctl(PR_SET_TIMERSLACK, 1 ns) for this process: sleeps end on time rather than up to 50 µs late."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def summarize(lat_s: list[float]) -> dict:
    ms = sorted(x * 1e3 for x in lat_s)
    return {
        "n": len(ms),
        "p50_ms": pct(ms, 50),
        "p90_ms": pct(ms, 90),
        "p99_ms": pct(ms, 99),
        "p999_ms": pct(ms, 99.9),
        "max_ms": ms[-1] if ms else float("nan"),
        "mean_ms": sum(ms) / len(ms) if ms else float("nan"),
    }


def paced_step(conn: KeepAlive, raw: bytes, rate: float, step_s: float, p99_limit_ms: float) -> dict:
    """One open-loop step at `rate` requests/s (latency from each request's scheduled time)."""
    conn.request(raw)  # untimed: reopens a connection the server closed while idle (uvicorn: after 5 s)
    n = max(1, round(rate * step_s))
    interval = 1.0 / rate
    hard_stop = 2 * step_s + 2.0
    lat, svc = [], []
    errors = 0
    perf = time.perf_counter
    connects0 = conn.connects
    t0 = perf() + 0.005
    for i in range(n):
        ts = t0 + i * interval
        now = perf()
        if now < ts:
            if ts - now > 0.0003:  # sleep, then spin only the last 0.2 ms (a spinning client would take a core)
                time.sleep(ts - now - 0.0002)
            while perf() < ts:
                pass
        elif now - t0 > hard_stop:
            break
        s = perf()
        status, _ = conn.request(raw)
        e = perf()
        if status != 200:
            errors += 1
        lat.append(e - ts)
        svc.append(e - s)
    t_end = perf()
    ok = len(lat) - errors
    achieved = ok / max(t_end - t0, step_s)
    out = {
        "target_rps": rate,
        "scheduled": n,
        "sent": len(lat),
        "errors": errors,
        "achieved_rps": achieved,
        "reconnects_during_step": conn.connects - connects0,
        "loadavg_1m_after": os.getloadavg()[0],
        **summarize(lat),
        "service_p50_ms": summarize(svc)["p50_ms"],
        "service_p99_ms": summarize(svc)["p99_ms"],
    }
    out["passed"] = bool(errors == 0 and len(lat) == n and achieved >= 0.95 * rate and out["p99_ms"] <= p99_limit_ms)
    return out


def step_with_trials(conn: KeepAlive, raw: bytes, rate: float, step_s: float, p99_limit_ms: float, trials: int) -> dict:
    """Up to `trials` runs of a step, stopping at the first that passes (noise from other tenants only ever
    adds latency); the step's figures are that run's, or the failing run with the lowest p99."""
    runs = []
    for _ in range(max(1, trials)):
        runs.append(paced_step(conn, raw, rate, step_s, p99_limit_ms))
        if runs[-1]["passed"]:
            break
    best = runs[-1] if runs[-1]["passed"] else min(runs, key=lambda r: r["p99_ms"])
    return {**best, "trials": len(runs), "trial_p99_ms": [r["p99_ms"] for r in runs]}


def closed_loop(conn: KeepAlive, raw: bytes, seconds: float, max_n: int = 200_000) -> dict:
    """Back to back for `seconds`: the sequential rate of one connection."""
    lat, errors = [], 0
    perf = time.perf_counter
    t0 = perf()
    while len(lat) < max_n:
        s = perf()
        status, _ = conn.request(raw)
        e = perf()
        errors += status != 200
        lat.append(e - s)
        if e - t0 >= seconds:
            break
    wall = perf() - t0
    return {"rps": len(lat) / wall, "errors": errors, "seconds": wall, **summarize(lat)}


MLFLOW_CLIENT_SNIPPET = r"""
import json, sys, time
import mlflow
from mlflow import MlflowClient
uri, name, alias, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
c = MlflowClient(tracking_uri=uri, registry_uri=uri)
for _ in range(20):
    mv = c.get_model_version_by_alias(name, alias)
ns = []
t0 = time.perf_counter()
while len(ns) < 100000:
    t = time.perf_counter_ns()
    mv = c.get_model_version_by_alias(name, alias)
    ns.append(time.perf_counter_ns() - t)
    if time.perf_counter() - t0 >= seconds:
        break
print(json.dumps({"ns": ns, "wall_s": time.perf_counter() - t0, "version": mv.version, "mlflow": mlflow.__version__}))
"""


def mlflow_client_loop(py: Path, port: int, seconds: float) -> dict:
    p = subprocess.run(
        [str(py), "-c", MLFLOW_CLIENT_SNIPPET, f"http://127.0.0.1:{port}", MODEL, "production", str(seconds)],
        capture_output=True,
        text=True,
        timeout=seconds * 4 + 120,
        env={**os.environ, "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0"},
    )
    if p.returncode != 0:
        return {"error": p.stderr[-1500:]}
    got = json.loads(p.stdout.strip().splitlines()[-1])
    lat = [x / 1e9 for x in got["ns"]]
    return {"rps": len(lat) / got["wall_s"], "version": got["version"], **summarize(lat)}


def inprocess_resolve(registry_dir: Path, seconds: float) -> dict:
    """`Registry.resolve` through the Python binding (collab._core) on the same registry: the registry's
    own share of a deployment query (plus the pyo3 conversion to a dict), no HTTP."""
    from collab import _core

    try:
        reg = _core.Registry(str(registry_dir))
        ref = f"{MODEL}@production"
        for _ in range(200):
            reg.resolve(ref)
    except Exception as e:  # e.g. a binding older than the binaries (a schema it does not know)
        return {"error": f"{type(e).__name__}: {e}"}
    lat = []
    perf = time.perf_counter
    t0 = perf()
    while len(lat) < 200_000 and perf() - t0 < seconds:
        s = perf()
        reg.resolve(ref)
        lat.append(perf() - s)
    return {"rps": len(lat) / (perf() - t0), **summarize(lat)}


def collabd_server_side(conn: KeepAlive, port: int, auth: dict) -> dict:
    """collabd's own histogram of the deployment route (its axum middleware: handler time, no socket)."""
    status, body = conn.request(KeepAlive.get_request("/metrics", port, auth))
    out: dict = {}
    if status != 200:
        return {"error": f"/metrics answered {status}"}
    buckets = []
    for line in body.decode().splitlines():
        if not line.startswith("collab_http_request_duration_seconds") or 'route="/v1/models/{model}"' not in line:
            continue
        name, value = line.rsplit(" ", 1)
        if name.startswith("collab_http_request_duration_seconds_sum"):
            out["sum_s"] = float(value)
        elif name.startswith("collab_http_request_duration_seconds_count"):
            out["count"] = int(float(value))
        elif 'le="' in name:
            buckets.append((name.split('le="', 1)[1].split('"', 1)[0], int(float(value))))
    if out.get("count"):
        out["mean_ms"] = out["sum_s"] / out["count"] * 1e3
        out["buckets_le_s"] = dict(buckets)
        out["share_le_1ms"] = out["buckets_le_s"].get("0.001", 0) / out["count"]
    return out


def wait_quiet(max_load: float, max_wait_s: float) -> dict:
    """Waits (up to max_wait_s) for the 1-minute load average to drop to max_load (others share the cores)."""
    t0 = time.monotonic()
    first = os.getloadavg()[0]
    while os.getloadavg()[0] > max_load and time.monotonic() - t0 < max_wait_s:
        time.sleep(5)
    return {
        "max_load": max_load,
        "load_at_start": first,
        "load_when_started": os.getloadavg()[0],
        "waited_s": time.monotonic() - t0,
        "quiet": os.getloadavg()[0] <= max_load,
    }


def geometric_mid(lo: float, hi: float) -> float:
    m = math.sqrt(lo * hi)
    return float(round(m, -1) if m >= 200 else round(m))


# ------------------------------------------------------------------------------------------ main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="work folder (servers' data; git-ignored)")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "deploy_query_vs_mlflow.json")
    ap.add_argument(
        "--rates",
        default="50,100,200,500,1000,2000,3000,5000,7000,10000,15000,20000",
        help="the ladder of target rates, requests/s",
    )
    ap.add_argument("--step-s", type=float, default=3.0, help="seconds per rate step")
    ap.add_argument("--seq-s", type=float, default=3.0, help="seconds per closed-loop measurement")
    ap.add_argument("--warmup", type=int, default=300, help="untimed requests per server first")
    ap.add_argument("--refine", type=int, default=3, help="bisection steps after the ladder, per server")
    ap.add_argument("--trials", type=int, default=2, help="runs of a failing step before it counts as failed")
    ap.add_argument("--stop-after", type=int, default=2, help="consecutive failing steps that end a server's ladder")
    ap.add_argument("--p99-limit-ms", type=float, default=50.0, help="a step with a higher p99 does not pass")
    ap.add_argument("--mlflow-spec", default=MLFLOW_SPEC)
    ap.add_argument("--mlflow-jobs", action="store_true", help="leave MLflow's job runner on (its default; off here)")
    ap.add_argument("--mlflow-workers", type=int, default=None, help="mlflow server --workers (default: its own, 4)")
    ap.add_argument(
        "--quiet-load",
        type=float,
        default=float(os.cpu_count() or 2),
        help="wait for the 1-minute load average to drop to this before timing (default: the core count)",
    )
    ap.add_argument("--quiet-wait-s", type=float, default=120.0, help="wait at most this long for --quiet-load")
    ap.add_argument("--retrain", action="store_true", help="train the tiny checkpoint again")
    ap.add_argument("--keep", action="store_true", help="keep the servers' data folders")
    ap.add_argument("--quick", action="store_true", help="1 s steps, short ladder, 1 refine step (about a minute)")
    args = ap.parse_args()
    if args.quick:
        args.step_s, args.seq_s, args.warmup, args.refine, args.trials = 1.0, 1.0, 100, 1, 1
        if args.rates == ap.get_default("rates"):
            args.rates = "100,200,1000,3000,10000"
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    install_sigterm_exit()
    slack = tight_timer_slack()
    args.out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    t_start = time.monotonic()

    py_mlflow, mlflow_version, mlflow_note = ensure_mlflow(MLFLOW_VENV, args.mlflow_spec)
    tmp = Path(tempfile.mkdtemp(prefix="run-", dir=args.out))
    servers: list[Proc] = []
    conns: list[KeepAlive] = []
    try:
        bins = copy_binaries(tmp / "bin")
        ckpt = tiny_checkpoint(args.out, bins["collab-data"], args.retrain)
        c_proc, c_port, c_token, c_body = setup_collabd(bins, tmp, ckpt)
        servers.append(c_proc)
        m_proc, m_port, m_body = setup_mlflow(py_mlflow.parent / "mlflow", tmp, args.mlflow_workers, args.mlflow_jobs)
        servers.append(m_proc)
        print(f"collabd on 127.0.0.1:{c_port}, mlflow {mlflow_version} on 127.0.0.1:{m_port}", flush=True)

        quiet = wait_quiet(args.quiet_load, args.quiet_wait_s)
        print(f"load average {quiet['load_when_started']:.2f} (waited {quiet['waited_s']:.0f} s)", flush=True)
        auth = {"Authorization": f"Bearer {c_token}"}
        targets = {
            "collabd": (c_port, KeepAlive.get_request(f"/v1/models/{MODEL}@production", c_port, auth)),
            "mlflow": (
                m_port,
                KeepAlive.get_request(f"/api/2.0/mlflow/registered-models/alias?name={MODEL}&alias=production", m_port),
            ),
        }
        floors = {
            "collabd /healthz": (c_port, KeepAlive.get_request("/healthz", c_port)),
            "collabd /readyz": (c_port, KeepAlive.get_request("/readyz", c_port, auth)),
            "mlflow /health": (m_port, KeepAlive.get_request("/health", m_port)),
        }
        conn = {}
        body_bytes = {}
        for name, (port, raw) in targets.items():
            conn[name] = KeepAlive(port)
            conns.append(conn[name])
            for _ in range(args.warmup):
                status, body = conn[name].request(raw)
                if status != 200:
                    raise SystemExit(f"{name}: warm-up request answered {status}: {body[:300]!r}")
            body_bytes[name] = len(body)

        # 1. closed loop (sequential)
        sequential = {}
        for name, (_, raw) in targets.items():
            sequential[name] = closed_loop(conn[name], raw, args.seq_s)
            print(
                f"sequential {name:<18} {sequential[name]['rps']:>9.0f} req/s  p50 {sequential[name]['p50_ms']:.3f} ms"
                f"  p99 {sequential[name]['p99_ms']:.3f} ms",
                flush=True,
            )
        for name, (port, raw) in floors.items():
            k = KeepAlive(port)
            conns.append(k)
            for _ in range(50):
                k.request(raw)
            sequential[name] = closed_loop(k, raw, args.seq_s)
            k.close()
            print(
                f"sequential {name:<18} {sequential[name]['rps']:>9.0f} req/s  p50 {sequential[name]['p50_ms']:.3f} ms",
                flush=True,
            )
        sequential["in-process Registry.resolve (collab._core)"] = inprocess_resolve(
            tmp / "collabd" / "registry", args.seq_s
        )
        sequential["MlflowClient.get_model_version_by_alias"] = mlflow_client_loop(py_mlflow, m_port, args.seq_s)
        mc = sequential["MlflowClient.get_model_version_by_alias"]
        if "rps" in mc:
            print(
                f"sequential MlflowClient.get_model_version_by_alias {mc['rps']:.0f} req/s  p50 {mc['p50_ms']:.3f} ms",
                flush=True,
            )

        # 2. open loop, interleaved ladder; at each rate collabd's /healthz too (no auth, no
        # registry, no handler work): the floor this machine's scheduling and this client
        # put under every latency at that rate.
        floor_conn = KeepAlive(c_port)
        conns.append(floor_conn)
        floor_raw = floors["collabd /healthz"][1]
        floor_steps: list[dict] = []
        steps: dict[str, list[dict]] = {n: [] for n in targets}
        fails = dict.fromkeys(targets, 0)
        for rate in rates:
            for name, (_, raw) in targets.items():
                if fails[name] >= args.stop_after:
                    continue
                r = step_with_trials(conn[name], raw, rate, args.step_s, args.p99_limit_ms, args.trials)
                r["phase"] = "ladder"
                steps[name].append(r)
                fails[name] = 0 if r["passed"] else fails[name] + 1
                print(
                    f"{name:<8} {rate:>8.0f}/s achieved {r['achieved_rps']:>8.0f}/s  p50 {r['p50_ms']:>8.3f} ms"
                    f"  p99 {r['p99_ms']:>8.3f} ms  {'ok' if r['passed'] else 'FAIL'}",
                    flush=True,
                )
            if steps["collabd"] and steps["collabd"][-1]["target_rps"] == rate:  # collabd ran at this rate
                f = paced_step(floor_conn, floor_raw, rate, args.step_s, args.p99_limit_ms)
                floor_steps.append(f)
                print(
                    f"{'/healthz':<8} {rate:>8.0f}/s achieved {f['achieved_rps']:>8.0f}/s  p50 {f['p50_ms']:>8.3f} ms"
                    f"  p99 {f['p99_ms']:>8.3f} ms  (floor)",
                    flush=True,
                )
            if all(f >= args.stop_after for f in fails.values()):
                break
        for name, (_, raw) in targets.items():
            for _ in range(args.refine):
                passed = [s["target_rps"] for s in steps[name] if s["passed"]]
                lo = max(passed) if passed else 0.0
                failed = [s["target_rps"] for s in steps[name] if not s["passed"] and s["target_rps"] > lo]
                if not failed or lo == 0:
                    break
                hi = min(failed)
                mid = geometric_mid(lo, hi)
                if mid <= lo or mid >= hi:
                    break
                r = step_with_trials(conn[name], raw, mid, args.step_s, args.p99_limit_ms, args.trials)
                r["phase"] = "refine"
                steps[name].append(r)
                print(
                    f"{name:<8} {mid:>8.0f}/s achieved {r['achieved_rps']:>8.0f}/s  p50 {r['p50_ms']:>8.3f} ms"
                    f"  p99 {r['p99_ms']:>8.3f} ms  {'ok' if r['passed'] else 'FAIL'} (refine)",
                    flush=True,
                )
        reconnects = {n: c.connects - 1 for n, c in conn.items()}
        alive = {"collabd": c_proc.alive(), "mlflow": m_proc.alive()}
        server_side = collabd_server_side(conn["collabd"], c_port, auth)
    finally:
        for k in conns:
            k.close()
        for s in servers:
            s.stop()
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)

    # 3. figures
    sustained = {}
    for name, ss in steps.items():
        passed = [s for s in ss if s["passed"]]
        best = max(passed, key=lambda s: s["target_rps"]) if passed else None
        first_fail = min((s["target_rps"] for s in ss if not s["passed"]), default=None)
        sustained[name] = {
            "rps": best["target_rps"] if best else 0.0,
            "step": best,
            "lowest_failing_rps": first_fail,
            "ladder_topped_out": first_fail is None,
        }
    c_sus, m_sus = sustained["collabd"]["rps"], sustained["mlflow"]["rps"]
    ratio = c_sus / m_sus if m_sus else None
    p99_1ms = [s["target_rps"] for s in steps["collabd"] if s["passed"] and s["p99_ms"] <= TARGET_P99_MS]
    # collabd's step at the lowest rate it ran at or above MLflow's sustained rate
    c_at_m = min((s for s in steps["collabd"] if s["target_rps"] >= m_sus), key=lambda s: s["target_rps"], default=None)
    common = sorted(
        {s["target_rps"] for s in steps["collabd"] if s["passed"]}
        & {s["target_rps"] for s in steps["mlflow"] if s["passed"]}
    )
    p50_ratio = {}
    for r in common:
        cs = next(s for s in steps["collabd"] if s["target_rps"] == r and s["passed"])
        ms_ = next(s for s in steps["mlflow"] if s["target_rps"] == r and s["passed"])
        p50_ratio[str(int(r))] = {
            "mlflow_over_collabd_p50": ms_["p50_ms"] / cs["p50_ms"],
            "mlflow_over_collabd_p99": ms_["p99_ms"] / cs["p99_ms"],
        }
    results = {
        "benchmark": "deployment query: collabd GET /v1/models/NAME@production vs MLflow "
        "GET /api/2.0/mlflow/registered-models/alias (REST equivalent of get_model_version_by_alias)",
        "client": "one persistent HTTP/1.1 connection per server (keep-alive, TCP_NODELAY), "
        "bench/_service.py KeepAlive; open loop, latency from the scheduled send time",
        "mlflow": {
            "version": mlflow_version,
            "note": mlflow_note,
            "venv": str(MLFLOW_VENV),
            "server": "mlflow server, sqlite backend, uvicorn, workers="
            + (str(args.mlflow_workers) if args.mlflow_workers else "default (4)")
            + f", job runner {'on' if args.mlflow_jobs else 'off (MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false)'}",
            "response_bytes": body_bytes.get("mlflow"),
            "response": m_body,
        },
        "collabd": {"response_bytes": body_bytes.get("collabd"), "response": c_body},
        "settings": {
            "rates": rates,
            "step_s": args.step_s,
            "seq_s": args.seq_s,
            "warmup": args.warmup,
            "refine": args.refine,
            "trials": args.trials,
            "stop_after": args.stop_after,
            "p99_limit_ms": args.p99_limit_ms,
            "pass_rule": "all 200, achieved >= 95% of target, p99 <= p99_limit_ms",
            "timer_slack_1ns": slack,
            "quick": args.quick,
        },
        "sequential": sequential,
        "steps": steps,
        "sustained": sustained,
        "ratio_sustained_collabd_over_mlflow": ratio,
        "ratio_sequential_collabd_over_mlflow": sequential["collabd"]["rps"] / sequential["mlflow"]["rps"],
        "latency_ratio_at_common_rates": p50_ratio,
        "reconnects": reconnects,
        "collabd_server_side_deploy_route": server_side,
        "quiet_wait": quiet,
        "servers_alive_at_end": alive,
        "targets": {
            "p99_ms": TARGET_P99_MS,
            "collabd_highest_rate_with_p99_le_1ms": max(p99_1ms) if p99_1ms else None,
            "collabd_p99_at_or_above_mlflow_sustained_rate": (
                {"rps": c_at_m["target_rps"], "p50_ms": c_at_m["p50_ms"], "p99_ms": c_at_m["p99_ms"]}
                if c_at_m
                else None
            ),
            "collabd_sequential_p99_ms": sequential["collabd"]["p99_ms"],
            "collabd_healthz_floor_by_rate": {
                str(int(f["target_rps"])): {"p50_ms": f["p50_ms"], "p99_ms": f["p99_ms"]} for f in floor_steps
            },
            "p99_met_up_to_10x_mlflow": bool(p99_1ms) and m_sus > 0 and max(p99_1ms) >= TARGET_RATIO * m_sus,
            "ratio": TARGET_RATIO,
            "ratio_met": ratio is not None and ratio >= TARGET_RATIO,
            "issue_mlflow_reference": "p50 9.0 ms, p99 10.1 ms, ~110 req/s sequential",
        },
        "machine": {**machine_info(), "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
        "runtime_s": time.monotonic() - t_start,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2) + "\n")

    # tables
    print(f"\nopen loop, one keep-alive connection each, {args.step_s:g} s per step, latency from the scheduled time")
    hdr = (
        f"{'target/s':>9} | {'collabd got/s':>13} {'p50 ms':>8} {'p99 ms':>8} {'':>4} | "
        f"{'mlflow got/s':>12} {'p50 ms':>8} {'p99 ms':>8} {'':>4}"
    )
    print(hdr)
    print("-" * len(hdr))
    all_rates = sorted({s["target_rps"] for ss in steps.values() for s in ss})

    def cell(name: str, r: float, w: int) -> str:
        s = next((s for s in steps[name] if s["target_rps"] == r), None)
        if s is None:
            return f"{'-':>{w}} {'-':>8} {'-':>8} {'':>4}"
        return (
            f"{s['achieved_rps']:>{w}.0f} {s['p50_ms']:>8.3f} {s['p99_ms']:>8.3f} {'ok' if s['passed'] else 'FAIL':>4}"
        )

    for r in all_rates:
        print(f"{r:>9.0f} | {cell('collabd', r, 13)} | {cell('mlflow', r, 12)}")
    print(f"\n{'closed loop (sequential)':<44} {'req/s':>9} {'p50 ms':>8} {'p99 ms':>8}")
    for name, s in sequential.items():
        if "rps" in s:
            print(f"{name:<44} {s['rps']:>9.0f} {s['p50_ms']:>8.3f} {s['p99_ms']:>8.3f}")
    print(
        f"\nhighest sustained rate (achieved >= 95%, p99 <= {args.p99_limit_ms:g} ms): collabd {c_sus:.0f}/s"
        f"{' (ladder top: not reached its limit)' if sustained['collabd']['ladder_topped_out'] else ''}, "
        f"mlflow {m_sus:.0f}/s -> ratio {ratio:.1f}x (target >= {TARGET_RATIO:g}x: "
        f"{'met' if results['targets']['ratio_met'] else 'NOT met'})"
        if ratio
        else ""
    )
    hp = results["targets"]["collabd_highest_rate_with_p99_le_1ms"]
    print(
        f"collabd p99 <= {TARGET_P99_MS:g} ms up to {hp or 0:.0f}/s (target: at >= 10x MLflow's rate: "
        f"{'met' if results['targets']['p99_met_up_to_10x_mlflow'] else 'NOT met'})"
    )
    if server_side.get("mean_ms") is not None:
        b, n = server_side["buckets_le_s"], server_side["count"]
        print(
            f"collabd's own histogram of the route (time inside the server): mean {server_side['mean_ms']:.3f} ms "
            f"over {n} requests; <= 0.25 ms {b.get('0.00025', 0) / n:.1%}, <= 1 ms {b.get('0.001', 0) / n:.1%}"
        )
    print(
        f"mlflow {mlflow_version}; reconnects {reconnects}; loadavg {load_before[0]:.2f} -> {os.getloadavg()[0]:.2f} "
        f"on {os.cpu_count()} shared cores (other builds run here: expect noise)"
    )
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
