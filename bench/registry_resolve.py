"""Model registry: how long `resolve NAME@production` takes, in-process and as a whole process.

    .venv/bin/python bench/registry_resolve.py [--out bench/out/registry_resolve] [--iters 100000] [--calls 200]

1. builds collab-registry's `resolve_bench` example and runs it: it builds the fixture the first time
   (OUT/registry: 100 models x 1,000 versions, 10,000 alias moves in the audit log; a few real
   checkpoints registered through `Registry::register`, the bulk rows in one SQLite transaction,
   the last move through `Registry::force`) and times in-process `Registry::resolve` /
   `Registry::version` / the artifact row / the seal check / `Registry::open` + resolve, over random
   models (target: resolve p99 <= 50 µs);
2. times the whole process `collab-data registry resolve model-042@production --registry DIR --json`
   --calls times (wall clock per call from Python's subprocess.run; target: <= 5 ms), next to the floor
   of starting any process (/bin/true) and `collab-data --version` (exec + the binary's own start);
3. if mlflow is importable (it is not installed by this project), times
   `MlflowClient().get_model_version_by_alias` on a sqlite backend and reports the ratio.

Writes OUT/results.json (and OUT/inprocess.json, the example's figures). Pass --rebuild to build
the fixture again, --no-build to skip `cargo build`. Builds use CARGO_BUILD_JOBS=1 unless it is set.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT / "target" / "release" / "collab-data"
EXAMPLE = ROOT / "target" / "release" / "examples" / "resolve_bench"
TARGET_INPROCESS_P99_US = 50.0
TARGET_PROCESS_MS = 5.0


def pct(sorted_values: list[float], p: float) -> float:
    """Nearest-rank percentile of already sorted values (as the Rust example computes it)."""
    n = len(sorted_values)
    k = min(max(int(-(-p * n // 100)), 1), n) - 1
    return sorted_values[k]


def summary_ms(ns: list[int]) -> dict:
    ms = sorted(x / 1e6 for x in ns)
    return {"n": len(ms), "p50_ms": pct(ms, 50), "p90_ms": pct(ms, 90), "p99_ms": pct(ms, 99), "max_ms": ms[-1],
            "mean_ms": sum(ms) / len(ms)}


def cargo_build(args: list[str]) -> None:
    env = dict(os.environ)
    env.setdefault("CARGO_BUILD_JOBS", "1")
    cmd = ["cargo", "build", "--release", *args]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, env=env, check=True)


def time_process(cmd: list[str], calls: int, warm: int = 5) -> list[int]:
    """Wall clock of `calls` runs of `cmd` (after `warm` untimed ones), each checked for exit 0."""
    for _ in range(warm):
        subprocess.run(cmd, capture_output=True, check=True)
    ns = []
    for _ in range(calls):
        t = time.perf_counter_ns()
        p = subprocess.run(cmd, capture_output=True)
        ns.append(time.perf_counter_ns() - t)
        if p.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)}: exit {p.returncode}: {p.stderr.decode(errors='replace')}")
    return ns


def mlflow_figures(calls: int) -> dict | None:
    """MlflowClient().get_model_version_by_alias on a sqlite backend, or None without mlflow."""
    try:
        import mlflow  # noqa: F401
        from mlflow import MlflowClient
    except ImportError:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        uri = f"sqlite:///{tmp}/mlflow.db"
        client = MlflowClient(tracking_uri=uri, registry_uri=uri)
        name = "model-042"
        client.create_registered_model(name)
        src = Path(tmp) / "ckpt"
        src.mkdir()
        for _ in range(3):
            mv = client.create_model_version(name, source=src.as_uri(), run_id=None)
        client.set_registered_model_alias(name, "production", mv.version)
        for _ in range(max(calls // 10, 5)):
            client.get_model_version_by_alias(name, "production")
        ns = []
        for _ in range(calls):
            t = time.perf_counter_ns()
            client.get_model_version_by_alias(name, "production")
            ns.append(time.perf_counter_ns() - t)
    us = sorted(x / 1e3 for x in ns)
    return {"n": len(us), "p50_us": pct(us, 50), "p99_us": pct(us, 99), "versions": 3,
            "note": "one registered model with 3 versions (a far smaller registry than the fixture)"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "registry_resolve")
    ap.add_argument("--registry", type=Path, default=None, help="the fixture registry (default OUT/registry)")
    ap.add_argument("--models", type=int, default=100)
    ap.add_argument("--versions", type=int, default=1000)
    ap.add_argument("--moves", type=int, default=10_000)
    ap.add_argument("--iters", type=int, default=100_000, help="in-process iterations per measured call")
    ap.add_argument("--calls", type=int, default=200, help="whole-process runs")
    ap.add_argument("--model", default="model-042")
    ap.add_argument("--rebuild", action="store_true", help="delete and rebuild the fixture registry")
    ap.add_argument("--no-build", action="store_true", help="use the binaries already in target/release")
    args = ap.parse_args()
    out = args.out if args.out.is_absolute() else Path.cwd() / args.out
    out.mkdir(parents=True, exist_ok=True)
    reg = args.registry or out / "registry"
    if args.rebuild and reg.exists():
        shutil.rmtree(reg)
    load_before = os.getloadavg()

    if not args.no_build:
        cargo_build(["-p", "collab-registry", "--example", "resolve_bench"])
        cargo_build(["--bin", "collab-data"])

    # 1. in-process (and the fixture)
    inproc_json = out / "inprocess.json"
    cmd = [str(EXAMPLE), "--registry", str(reg), "--models", str(args.models), "--versions", str(args.versions),
           "--moves", str(args.moves), "--iters", str(args.iters), "--json", str(inproc_json)]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    inproc = json.loads(inproc_json.read_text())

    # 2. the whole process
    ref = f"{args.model}@production"
    resolve_cmd = [str(BIN), "registry", "resolve", ref, "--registry", str(reg), "--json"]
    process = floor = startup = None
    cli_note = None
    if not BIN.exists():
        cli_note = f"{BIN} is not built: no process figures"
    else:
        probe = subprocess.run(resolve_cmd, capture_output=True, text=True)
        if probe.returncode != 0:
            cli_note = f"`{' '.join(resolve_cmd)}` failed (exit {probe.returncode}): {probe.stderr.strip()[:300]}"
        else:
            got = json.loads(probe.stdout)
            if got.get("model") != args.model or "production" not in got.get("aliases", []):
                raise SystemExit(f"resolve {ref} printed an unexpected record: {probe.stdout[:500]}")
            print(f"\ntiming {args.calls} runs of: {' '.join(resolve_cmd)}", flush=True)
            floor = summary_ms(time_process(["/bin/true"], args.calls))
            startup = summary_ms(time_process([str(BIN), "--version"], args.calls))
            process = summary_ms(time_process(resolve_cmd, args.calls))
            process["resolved_version"] = got.get("version")
    if cli_note:
        print(f"\nNOTE: {cli_note}", flush=True)

    # 3. mlflow, if present
    mlflow = mlflow_figures(min(args.calls * 10, 2000))
    mlflow_note = None
    if mlflow is None:
        mlflow_note = "mlflow is not importable in this environment: no MLflow comparison (not installed on purpose)"
        print(f"NOTE: {mlflow_note}", flush=True)
    else:
        mlflow["ratio_p50_vs_inprocess_resolve"] = mlflow["p50_us"] / inproc["resolve"]["p50_us"]

    load_after = os.getloadavg()
    results = {
        "fixture": {"registry": str(reg), "models": args.models, "versions_per_model": args.versions,
                    "moves": args.moves, **inproc["fixture"]},
        "inprocess_us": {k: inproc[k] for k in ("version", "artifact_row", "verify", "resolve", "open_resolve",
                                                "version_qpsg", "resolve_qpsg")},
        "process_ms": process,
        "process_floor_bin_true_ms": floor,
        "process_collab_data_version_ms": startup,
        "process_command": resolve_cmd,
        "process_note": cli_note,
        "mlflow": mlflow,
        "mlflow_note": mlflow_note,
        "targets": {
            "inprocess_resolve_p99_us": TARGET_INPROCESS_P99_US,
            "inprocess_met": inproc["resolve"]["p99_us"] <= TARGET_INPROCESS_P99_US,
            "process_ms": TARGET_PROCESS_MS,
            "process_met": None if process is None else process["p99_ms"] <= TARGET_PROCESS_MS,
        },
        "machine": {"cpus": os.cpu_count(), "loadavg_before": load_before, "loadavg_after": load_after,
                    "platform": platform.platform(), "python": sys.version.split()[0]},
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    w = 42
    print(f"\n{'':<{w}} {'p50':>10} {'p90':>10} {'p99':>10} {'max':>10}")
    for label, key in [("version() (no artifact check)", "version"), ("resolve()", "resolve"),
                       ("  of which the artifact row", "artifact_row"), ("  of which the seal check", "verify"),
                       ("Registry::open + resolve", "open_resolve"), ("version() with QPSG", "version_qpsg"),
                       ("resolve() with QPSG", "resolve_qpsg")]:
        s = inproc[key]
        print(f"{'in-process ' + label:<{w}} {s['p50_us']:>8.2f}µs {s['p90_us']:>8.2f}µs {s['p99_us']:>8.2f}µs "
              f"{s['max_us']:>8.1f}µs")
    for label, s in [("process: /bin/true (floor)", floor), ("process: collab-data --version", startup),
                     ("process: registry resolve --json", process)]:
        if s is not None:
            print(f"{label:<{w}} {s['p50_ms']:>8.2f}ms {s['p90_ms']:>8.2f}ms {s['p99_ms']:>8.2f}ms "
                  f"{s['max_ms']:>8.2f}ms")
    if mlflow is not None:
        print(f"{'mlflow get_model_version_by_alias':<{w}} {mlflow['p50_us']:>8.1f}µs {'':>10} "
              f"{mlflow['p99_us']:>8.1f}µs  ({mlflow['ratio_p50_vs_inprocess_resolve']:.0f}x in-process resolve p50)")
    t = results["targets"]
    print(f"\ntargets: in-process resolve p99 <= {TARGET_INPROCESS_P99_US:g} µs: "
          f"{'met' if t['inprocess_met'] else 'MISSED'} ({inproc['resolve']['p99_us']:.1f} µs); "
          f"process p99 <= {TARGET_PROCESS_MS:g} ms: "
          + ("n/a" if process is None else f"{'met' if t['process_met'] else 'MISSED'} ({process['p99_ms']:.2f} ms)"))
    print(f"fixture: built in {inproc['fixture'].get('total_s', 0):.2f} s" if inproc["fixture"].get("built")
          else "fixture: reused (pass --rebuild to time its build)")
    print(f"load average {load_before[0]:.2f} -> {load_after[0]:.2f} on {os.cpu_count()} CPUs; "
          f"wrote {out / 'results.json'}")


if __name__ == "__main__":
    main()
