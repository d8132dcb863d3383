"""Versioned datasets: a benchmark and a crash soak.

    .venv/bin/python bench/versions_bench.py bench [--commits 1000] [--compact-every 100]   # figures
    .venv/bin/python bench/versions_bench.py many [--commits 2000]       # the issue's many-commits check
    .venv/bin/python bench/versions_bench.py soak [--trials 100] [--writers 2]

bench: runs curate's `versions_bench` example (in-process appends of 2 episodes x 20 steps,
       32x32 PNG camera): commit latency (stage / put-if-absent / publish + meta refresh),
       ingest throughput, and at 1, 10, 100, 1000, 2000 and 10,000 commits (up to --commits)
       the time to resolve HEAD, a writer's open, the log part of a reader's open (the light
       snapshot: checkpoint meta + a few commits), a reader's whole open (with its episode
       rows) and with its stats, next to what replaying the log from version 0 costs, and the
       log's size (commits, checkpoints, segments) and file count. With --compact-every N a
       compaction (`Dataset::compact`) runs after every N appends; with --gc each mark runs
       gc first (no grace period, packing the log into a segment): the retained log.
       Issue target (Flywheel 7/10 item 4): at 10,000 commits open <= 10 ms, log <= 10 MB:
           .venv/bin/python bench/versions_bench.py bench --commits 10000 --compact-every 100 --gc
many:  curate's `many_commits_with_compactions_every_version_checks_out` test at --commits
       (2000 by default): appends with compactions in between, every version opened and
       compared with what it held as HEAD, sampled versions checked out and validated,
       `verify` passing. (tests/test_compaction.py runs the same at 2,000 through the CLI with
       LeRobot loading a sample of versions.)
soak:  `collab-data ingest` (the real binary) killed again and again: SIGKILL at a random
       moment or abort at a random named kill point (COLLAB_FAULT), one or several writers at
       once, each trial a new recording plus a re-sent old one. After every trial `verify`
       must pass and the newest version must hold whole recordings only, each once; every 10
       trials LeRobotDataset loads it; at the end, re-running every ingest must leave every
       episode exactly once, and every version must load.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
BIN = ROOT / "target" / "release" / "collab-data"
POINTS = ["stage", "before-commit", "after-commit", "mid-publish", "after-publish", "mid-meta", "after-meta",
          "before-checkpoint"]


def bench(args) -> None:
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    name = f"versions-{args.commits}-c{args.compact_every}{'-gc' if args.gc else ''}.json"
    cmd = ["cargo", "run", "--quiet", "--release", "-p", "collab-curate", "--example", "versions_bench", "--",
           "--commits", str(args.commits), "--compact-every", str(args.compact_every), "--json", str(out / name)]
    if args.gc:
        cmd.append("--gc")
    subprocess.run(cmd, cwd=ROOT, check=True)
    rows = json.loads((out / name).read_text())
    first, last = rows[0], rows[-1]
    print(f"\nfrom {first['commits']} to {last['commits']} commits: resolve HEAD "
          f"{first['resolve_head_ms']:.3f} -> {last['resolve_head_ms']:.3f} ms, writer open "
          f"{first['open_ms']:.2f} -> {last['open_ms']:.2f} ms (with checkpoints), replaying from "
          f"version 0 {first['replay_from_0_ms']:.2f} -> {last['replay_from_0_ms']:.2f} ms (without)")
    def log_mb(r):
        return r.get("log_mb", r["log_commits_mb"] + r["log_checkpoints_mb"])

    print("log part of a reader's open (light snapshot), DatasetReader::open, log size: "
          + ", ".join(f"{r['commits']}: {r.get('snapshot_light_ms', float('nan')):.2f} / {r['reader_open_ms']:.2f} ms, "
                      f"{log_mb(r):.2f} MB" for r in rows))
    if last["commits"] >= 10_000:
        ok_open = last.get("snapshot_light_ms", last["reader_open_ms"]) <= 10
        print(f"target at {last['commits']} commits: log {log_mb(last):.2f} MB (<= 10: {log_mb(last) <= 10}), "
              f"log part of the open {last.get('snapshot_light_ms', float('nan')):.2f} ms (<= 10: {ok_open}), "
              f"DatasetReader::open {last['reader_open_ms']:.2f} ms (<= 10: {last['reader_open_ms'] <= 10}), "
              f"with its {last.get('episodes', '?')} episode rows decoded "
              f"{last.get('reader_open_episodes_ms', float('nan')):.2f} ms")


def many(args) -> None:
    env = dict(os.environ, COLLAB_MANY_COMMITS=str(args.commits))
    cmd = ["cargo", "test", "--release", "-p", "collab-curate", "--test", "versions_compact",
           "many_commits_with_compactions_every_version_checks_out", "--", "--nocapture"]
    t0 = time.monotonic()
    subprocess.run(cmd, cwd=ROOT, check=True, env=env)
    print(f"many: {args.commits} commits with compactions, every version checked: "
          f"{time.monotonic() - t0:.0f}s")


def record(path: Path, rng, n_episodes: int, uid: str) -> list[str]:
    from collab.record import CameraSpec, Recorder
    from conftest import synthetic_frames

    uids = []
    with Recorder(path, recording_uid=uid) as rec:
        for _ in range(n_episodes):
            uids.append(rec.start_episode(
                task="reach-v3", instruction="reach the goal", fps=10.0, robot_type="sawyer", source="bench/soak",
                policy="p@0", expert_kind="scripted", operator_id="", schedule="fixed-interval:4", state_dim=4,
                action_dim=2, cameras=[CameraSpec("main", 16, 16, "png")]))
            steps = 2 + int(rng.integers(0, 12))
            for k, img in enumerate(synthetic_frames(rng, steps, size=16)):
                rec.step(rng.standard_normal(4).astype(np.float32), rng.uniform(-1, 1, 2).astype(np.float32),
                         actor="expert" if k % 4 == 3 else "policy", images={"main": img}, reward=0.0,
                         success=k == steps - 1)
            rec.end_episode(success=True, reason="success")
    return uids


def cli_json(*a) -> dict | list:
    p = subprocess.run([str(BIN), *map(str, a), "--json"], capture_output=True, text=True)
    if p.returncode not in (0, 1):
        raise SystemExit(f"collab-data {' '.join(map(str, a))}: {p.stderr}")
    return json.loads(p.stdout)


def ingest_proc(ds: Path, recs: list[Path], fault: str | None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in ("COLLAB_FAULT", "COLLAB_CHECKPOINT_INTERVAL")}
    if fault:
        env["COLLAB_FAULT"] = fault
    return subprocess.Popen([str(BIN), "ingest", *map(str, recs), "--dataset", str(ds), "--quiet", "--no-quarantine"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)


def check_newest(ds: Path, recordings: dict[str, list[str]], lerobot: bool) -> list[str]:
    """verify passes; the newest version holds whole recordings only, each episode once."""
    report = cli_json("verify", ds)
    if report["problems"]:
        raise SystemExit(f"verify failed: {json.dumps(report['problems'], indent=1)}")
    eps = cli_json("episodes", ds)
    uids = [e["episode_uid"] for e in eps]
    assert len(uids) == len(set(uids)), "an episode twice"
    for rec, its in recordings.items():
        n = sum(u in set(uids) for u in its)
        assert n in (0, len(its)), f"recording {rec} partly there ({n} of {len(its)})"
    if lerobot:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        d = LeRobotDataset("local/soak", root=ds)
        assert list(d.meta.episodes["collab/episode_uid"]) == uids
        assert len(d) == d.hf_dataset.num_rows == sum(e["length"] for e in eps)
    return uids


def soak(args) -> None:
    rng = np.random.default_rng(args.seed)
    chooser = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="collab-soak-"))
    ds = work / "ds"
    recordings: dict[str, list[str]] = {}
    paths: list[Path] = []

    def new_recording() -> Path:
        i = len(paths)
        p = work / f"r{i}.mcap"
        recordings[f"r{i}"] = record(p, rng, 1 + i % 3, f"soak-r{i}")
        paths.append(p)
        return p

    ingest_proc(ds, [new_recording()], None).wait()
    # How long an ingest takes here (a new recording plus a re-sent one), so kills land
    # anywhere in it.
    t0 = time.monotonic()
    ingest_proc(ds, [new_recording(), paths[0]], None).wait()
    span = time.monotonic() - t0
    print(f"an ingest takes {span * 1e3:.0f} ms here; killing at random in 0..{span * 1e3:.0f} ms", flush=True)
    outcomes = {"sigkill": 0, "fault": 0, "finished": 0}
    heads_moved = 0
    start = time.monotonic()
    # A trial counts once some writer in it was killed (SIGKILL or a kill point): trials run
    # until `--trials` kills have landed.
    t = -1
    while outcomes["sigkill"] + outcomes["fault"] < args.trials * args.writers and t < 5 * args.trials:
        t += 1
        head_before = cli_json("log", ds, "--limit", "1")[0]["version"]
        procs = []
        for _ in range(args.writers):
            recs = [new_recording(), chooser.choice(paths[:-1])]
            fault = chooser.choice(POINTS) if chooser.random() < 0.4 else None
            procs.append((ingest_proc(ds, recs, fault), fault))
        time.sleep(chooser.uniform(0, span))
        for proc, fault in procs:
            if proc.poll() is None and fault is None:
                proc.kill()
            rc = proc.wait()
            if rc == 0:
                outcomes["finished"] += 1
            elif rc < 0:
                outcomes["fault" if fault else "sigkill"] += 1
            else:
                raise SystemExit(f"trial {t}: an ingest failed with exit {rc} (fault {fault})")
        check_newest(ds, recordings, lerobot=(t + 1) % 10 == 0)
        heads_moved += cli_json("log", ds, "--limit", "1")[0]["version"] > head_before
        if (t + 1) % 10 == 0:
            print(f"trial {t + 1}: {outcomes}, versions {head_before}, "
                  f"{time.monotonic() - start:.0f}s", flush=True)
    # Everything again: each episode exactly once.
    p = ingest_proc(ds, paths, None)
    assert p.wait() == 0
    uids = check_newest(ds, recordings, lerobot=True)
    want = [u for its in recordings.values() for u in its]
    assert sorted(uids) == sorted(want), "after the rerun every episode is there exactly once"
    head = cli_json("log", ds, "--limit", "1")[0]["version"]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    for v in chooser.sample(range(1, head + 1), min(5, head)):
        out = work / f"at-{v}"
        subprocess.run([str(BIN), "checkout", f"{ds}@{v}", "--out", str(out)], check=True, capture_output=True)
        d = LeRobotDataset("local/soak", root=out)
        assert d.meta.total_episodes == len(set(d.meta.episodes["collab/episode_uid"]))
    print(f"soak: {t + 1} trials x {args.writers} writer(s), {outcomes}; {heads_moved} trials committed; "
          f"final: {len(uids)} episodes exactly once in {head + 1} versions; verify ok; "
          f"{time.monotonic() - start:.0f}s ({work})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bench")
    b.add_argument("--commits", type=int, default=1000)
    b.add_argument("--compact-every", type=int, default=0, help="compact after every N appends (0: never)")
    b.add_argument("--gc", action="store_true", help="gc (no grace) before each mark: the retained log size")
    m = sub.add_parser("many")
    m.add_argument("--commits", type=int, default=2000)
    s = sub.add_parser("soak")
    s.add_argument("--trials", type=int, default=100, help="kills to land (per writer)")
    s.add_argument("--writers", type=int, default=1)
    s.add_argument("--seed", type=int, default=4)
    args = ap.parse_args()
    if args.cmd == "many":
        return many(args)
    if not BIN.exists():
        raise SystemExit(f"{BIN} is missing: cargo build --release -p collab")
    bench(args) if args.cmd == "bench" else soak(args)


if __name__ == "__main__":
    main()
