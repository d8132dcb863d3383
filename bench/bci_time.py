"""Time efficiency of pure BCI control against BCI + policy (the paper's comparison).

    PYTHONPATH=python .venv/bin/python bench/bci_time.py            # full size (about 45 min, 10 workers)
    PYTHONPATH=python .venv/bin/python bench/bci_time.py --quick    # 2 tasks x 2 episodes (about 5 min)

Runs `collab bci compare` (python/collab/experts/bci/compare.py): on the same MT10 episodes
(eval-v1 seeds), the simulated SSVEP user alone (expert-only: the robot waits one decision
window per step), the user with the policy on fixed-interval:16 (asynchronous: the policy
acts while a decision is pending) and the policy alone; 2 s windows, -10 dB per channel,
FBCCA, 8 targets, a 10 Hz control loop in every arm (a robot's pace; unpaced, the simulator
would flatter the arms with a policy). A decision waits on the clock, not on the CPU, so the
full run spreads episodes over many worker processes.

Writes bench/results/bci_time.json (the whole `compare` result plus the command line) and
bench/results/bci_time.png (mean wall time per episode and success, per task and arm).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

QUICK = {"tasks": ["reach-v3", "drawer-close-v3"], "episodes": 2, "workers": 2}
FULL = {"tasks": None, "episodes": 5, "workers": 10}  # tasks: all of MT10


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(result["per_task"])
    arms = ["bci", "bci+policy", "policy"]
    colors = {"bci": "#c0504d", "bci+policy": "#4f81bd", "policy": "#9bbb59"}
    x = np.arange(len(tasks))
    w = 0.27
    fig, ax = plt.subplots(figsize=(max(6, 1.4 * len(tasks) + 2), 4.2))
    for i, arm in enumerate(arms):
        vals = [result["per_task"][t][arm]["mean_wall_time_s"] for t in tasks]
        bars = ax.bar(x + (i - 1) * w, vals, w, label=arm, color=colors[arm])
        for b, t in zip(bars, tasks, strict=True):
            sr = result["per_task"][t][arm]["success_rate"]
            ax.annotate(
                f"{sr:.0%}", (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", va="bottom", fontsize=7
            )
    c = result["config"]
    ax.set_xticks(x, [t.removesuffix("-v3") for t in tasks], rotation=30, ha="right")
    ax.set_ylabel("wall time per episode (s), decisions included")
    ax.set_yscale("log")
    ax.set_title(
        f"pure BCI vs BCI + policy (N={c['n']}): {c['bci_window']:g} s windows, {c['bci_snr_db']:g} dB, "
        f"{c['control_hz']:g} Hz control; labels: success",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help=f"small size: {QUICK}")
    ap.add_argument("--tasks", nargs="+")
    ap.add_argument("--episodes", type=int)
    ap.add_argument("--workers", type=int)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--bci-window", type=float, default=2.0)
    ap.add_argument("--bci-snr-db", type=float, default=-10.0)
    ap.add_argument("--bci-decoder", default="fbcca", choices=("fbcca", "cca"))
    ap.add_argument("--control-hz", type=float, default=10.0)
    ap.add_argument("--noise-std", type=float, default=0.5)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    a = ap.parse_args()

    from collab.experts.bci import BCICompareConfig
    from collab.experts.bci.compare import compare, table

    size = dict(QUICK if a.quick else FULL)
    if size["tasks"] is None:
        from collab.envs.suites import suite_task_names

        size["tasks"] = suite_task_names("MT10")
    for k in ("tasks", "episodes", "workers"):
        if getattr(a, k) is not None:
            size[k] = getattr(a, k)
    cfg = BCICompareConfig(
        tasks=size["tasks"],
        episodes=size["episodes"],
        workers=size["workers"],
        n=a.n,
        bci_window=a.bci_window,
        bci_snr_db=a.bci_snr_db,
        bci_decoder=a.bci_decoder,
        control_hz=a.control_hz,
        noise_std=a.noise_std,
    )
    t0 = time.perf_counter()
    result = compare(cfg, progress=True)
    result["bench"] = {
        "command": " ".join(["bench/bci_time.py", *sys.argv[1:]]),
        "size": "quick" if a.quick else "full",
        "wall_time_s": time.perf_counter() - t0,
        "cpu": f"{os.cpu_count()} cores",
    }
    print(table(result))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "bci_time.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    plot(result, a.out / "bci_time.png")
    print(f"wrote {a.out / 'bci_time.json'} and {a.out / 'bci_time.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
