"""The teleoperation page's own share of a decision latency, and its step rate.

    PYTHONPATH=python .venv/bin/python bench/teleop_latency.py [--operators 2] [--steps 100] [--n 4]

A script inside each page presses a key the moment the page shows the person's turn (a
MutationObserver on #turn), so the recorded ``expert_latency_s`` is what the system adds to a
person's decision: the state reply reaching the page, rendering it, and the key's POST
arriving. Several operators play at once in separate browser contexts. Prints the latency
percentiles and the steps per second of each session at ``--policy-step-s 0``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "python"), str(ROOT / "tests")]

BOT = """() => {
  const turn = document.getElementById('turn');
  let last = '';
  new MutationObserver(() => {
    const id = turn.dataset.turnId;
    if (turn.dataset.turn === 'person' && id && id !== last) {
      last = id;
      document.dispatchEvent(new KeyboardEvent('keydown', { key: 'w' }));
    }
  }).observe(turn, { attributes: true });
}"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--operators", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--n", type=int, default=4)
    a = ap.parse_args()

    import numpy as np
    from playwright.sync_api import sync_playwright

    from browser import find_chromium, launch_args
    from collab.experts.web import TeleopConfig
    from collab.experts.web.server import TeleopServer

    out = tempfile.mkdtemp(prefix="teleop-bench-")
    cfg = TeleopConfig(tasks=["reach-v3", "push-v3"], n=a.n, max_steps=a.steps, port=0, out=out,
                       policy_step_s=0.0, disconnect_s=10.0)
    server = TeleopServer(cfg).start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=find_chromium(), headless=True, args=launch_args())
            contexts = [browser.new_context() for _ in range(a.operators)]
            t0 = time.perf_counter()
            for k, ctx in enumerate(contexts):
                page = ctx.new_page()
                page.goto(server.url)
                page.fill("#operator", f"bench{k}")
                page.click("#login button[type=submit]")
                page.wait_for_selector("#turn")
                page.evaluate(BOT)
            server.wait_ended(a.operators, timeout=600)
            wall = time.perf_counter() - t0
            browser.close()
    finally:
        server.close()
    lat, rows = [], []
    for s in server.sessions.values():
        (r,) = s.results
        lat += r["latencies_s"]
        rows.append((s.operator, r["steps"], r["expert_steps"], r["wall_time_s"]))
    lat = np.asarray(lat) * 1000
    print(f"{a.operators} operators at once, N={a.n}, {a.steps} steps each, --policy-step-s 0 (wall {wall:.1f} s)")
    for op, steps, expert, t in rows:
        print(f"  {op}: {steps} steps ({expert} by the page) in {t:.2f} s = {steps / t:.0f} steps/s")
    print(f"system share of a decision latency over {lat.size} turns: median {np.median(lat):.1f} ms, "
          f"p90 {np.percentile(lat, 90):.1f} ms, max {lat.max():.1f} ms")


if __name__ == "__main__":
    main()
