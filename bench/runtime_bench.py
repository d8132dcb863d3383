"""Runtime benchmark of the Python collaboration runtime (collab.envs / collab.runner / collab.record).

    PYTHONPATH=python .venv/bin/python bench/runtime_bench.py                      # everything, full collection
    PYTHONPATH=python .venv/bin/python bench/runtime_bench.py --collect-episodes-per-task 5

Prints:
  1. render fps from the paper's camera at 64, 96, 128, 224 px (fast settings) and at 64 px
     with MuJoCo's default visual quality;
  2. PNG / JPEG encode time for a 64x64 frame (OpenCV, Pillow);
  3. steps/s of the runner's episode loop (scripted expert, with and without recording MCAP
     with 64x64 PNG frames) against a bare ``env.step`` + render loop on the same episodes and
     actions, and the overhead % (best of N interleaved repeats);
  4. wall time to collect K scripted demonstrations x MT10 (`collab collect`), with the
     extrapolation to 50 per task when K < 50.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))


def bench_render(sizes, frames: int, default_frames: int) -> dict:
    import metaworld.env_dict as d

    from collab.envs import SceneRenderer, suite_for

    suite = suite_for("eval-v1", "MT10")
    out = {}
    for size in sizes:
        env = d.ALL_V3_ENVIRONMENTS["pick-place-v3"]()
        env.set_task(suite.variant("pick-place-v3", 0))
        env.reset()
        with SceneRenderer(env.model, size, size) as r:
            r.render(env.data)  # warm-up
            t = time.perf_counter()
            for _ in range(frames):
                r.render(env.data)
            out[f"fast_{size}"] = frames / (time.perf_counter() - t)
        env.close()
    env = d.ALL_V3_ENVIRONMENTS["pick-place-v3"]()
    env.set_task(suite.variant("pick-place-v3", 0))
    env.reset()
    with SceneRenderer(env.model, 64, 64, fast=False) as r:
        r.render(env.data)
        t = time.perf_counter()
        for _ in range(default_frames):
            r.render(env.data)
        out["default_64"] = default_frames / (time.perf_counter() - t)
    env.close()
    return out


def bench_encode(n: int) -> dict:
    import io

    import cv2
    from PIL import Image

    from collab.envs import MetaWorldEnv, suite_for
    from collab.record import images as I

    suite = suite_for("eval-v1", "MT10")
    with MetaWorldEnv("pick-place-v3", image_size=64) as env:
        img = env.reset(suite.variant("pick-place-v3", 0)).images["main"]

    def t(fn):
        fn()
        t0 = time.perf_counter()
        for _ in range(n):
            data = fn()
        return (time.perf_counter() - t0) / n * 1e6, len(data)

    res = {}
    res["recorder_png (native fast)"] = t(lambda: I.encode_png(img, compression=1))
    bgr = img[..., ::-1]
    res["cv2_png_level1"] = t(lambda: cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes())
    res["cv2_png_level3"] = t(lambda: I.encode_png(img, compression=3))
    res["cv2_jpeg_q90"] = t(lambda: I.encode_jpeg(img, quality=90))

    def pil(fmt, **kw):
        b = io.BytesIO()
        Image.fromarray(img).save(b, format=fmt, **kw)
        return b.getvalue()

    res["pillow_png_default"] = t(lambda: pil("PNG"))
    res["pillow_png_level1"] = t(lambda: pil("PNG", compress_level=1))
    return {k: {"us": round(v[0], 1), "bytes": v[1]} for k, v in res.items()}


def bench_overhead(tasks, episodes_per_task: int, repeats: int = 3) -> dict:
    """Same episodes, same (scripted) actions: a bare loop vs the runner's episode loop (with
    and without recording). Environments (and the recorder) are made before timing; the
    three variants run interleaved ``repeats`` times and the fastest of each counts, which
    keeps the comparison fair on a machine shared with other work."""
    import metaworld.env_dict as d

    from collab.envs import SceneRenderer, episodes, suite_for
    from collab.experts.scripted import scripted_action
    from collab.runner import EnvConfig, EpisodeWorker, RecordConfig, RunConfig

    suite = suite_for("train-v1", "MT10")
    specs = episodes("train-v1", "MT10", tasks=tasks, episodes_per_task=episodes_per_task)
    variants = [suite.variant(s.task, s.variant) for s in specs]

    bare_envs = {}
    for t in tasks:
        e = d.ALL_V3_ENVIRONMENTS[t]()
        bare_envs[t] = (e, SceneRenderer(e.model, 64, 64))

    def bare() -> int:
        n = 0
        for s, v in zip(specs, variants, strict=True):
            env, r = bare_envs[s.task]
            env.set_task(v)
            obs, _ = env.reset()
            for _ in range(500):
                r.render(env.data)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    obs, _, _, _, info = env.step(scripted_action(s.task, obs))
                n += 1
                if info["success"]:
                    break
        return n

    tmp = tempfile.mkdtemp()
    workers = {}
    for label, out in (("runner_no_recording", None), ("runner_recording", os.path.join(tmp, "bench.mcap"))):
        cfg = RunConfig(
            env=EnvConfig(image_size=64),
            record=RecordConfig(out=tmp if out else None),
            seed_set="train-v1",
            tasks=tasks,
            schedule="expert-only",
            policy=None,
            max_envs_per_worker=len(tasks),
        )
        w = EpisodeWorker(cfg, recording_path=out)
        for t in tasks:
            w.env(t)
        _ = w.recorder
        workers[label] = w

    def runner(w) -> int:
        return sum(w.run_episode(s, v).steps for s, v in zip(specs, variants, strict=True))

    best = {"bare": float("inf"), "runner_no_recording": float("inf"), "runner_recording": float("inf")}
    steps = {}
    for _ in range(repeats):
        for label in best:
            t0 = time.perf_counter()
            n = bare() if label == "bare" else runner(workers[label])
            best[label] = min(best[label], time.perf_counter() - t0)
            steps[label] = n
    size = 0
    for w in workers.values():
        w.close()
        if w.recording_path:
            size = os.path.getsize(w.recording_path)
    for e, r in bare_envs.values():
        r.close()
        e.close()
    res = {k: {"steps": steps[k], "seconds": best[k], "steps_per_s": steps[k] / best[k]} for k in best}
    res["runner_recording"]["bytes_per_step"] = size / (steps["runner_recording"] * repeats)
    for k in ("runner_no_recording", "runner_recording"):
        assert steps[k] == steps["bare"], (k, steps[k], steps["bare"])
        res[k]["overhead_pct"] = (best[k] / best["bare"] - 1) * 100
    return res


def bench_collect(episodes_per_task: int, workers: int) -> dict:
    from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner

    with tempfile.TemporaryDirectory() as tmp:
        cfg = RunConfig(
            env=EnvConfig(suite="MT10", image_size=64),
            record=RecordConfig(out=tmp),
            seed_set="train-v1",
            episodes_per_task=episodes_per_task,
            schedule="expert-only",
            policy=None,
            workers=workers,
        )
        t0 = time.perf_counter()
        rep = Runner(cfg).run(progress=True)
        sec = time.perf_counter() - t0
        size = sum(os.path.getsize(p) for p in rep.recordings)
    n = rep.total.episodes
    return {
        "episodes": n,
        "workers": workers,
        "seconds": sec,
        "steps": rep.total.steps,
        "steps_per_s": rep.total.steps / sec,
        "success_rate": rep.success_rate,
        "bytes": size,
        "extrapolated_500_episodes_s": sec / n * 500,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--render-frames", type=int, default=200)
    ap.add_argument("--default-quality-frames", type=int, default=8)
    ap.add_argument("--encode-n", type=int, default=500)
    ap.add_argument("--overhead-tasks", nargs="+", default=["reach-v3", "pick-place-v3", "door-open-v3"])
    ap.add_argument("--overhead-episodes-per-task", type=int, default=3)
    ap.add_argument("--overhead-repeats", type=int, default=3)
    ap.add_argument("--collect-episodes-per-task", type=int, default=50, help="demos per MT10 task (0: skip)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip", nargs="*", default=[], choices=["render", "encode", "overhead", "collect"])
    ap.add_argument(
        "--json", default=None, help="also write the figures to this JSON file (e.g. bench/out/runtime.json)"
    )
    a = ap.parse_args(argv)

    res: dict = {"cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]}
    if "render" not in a.skip:
        r = res["render_fps"] = bench_render([64, 96, 128, 224], a.render_frames, a.default_quality_frames)
        fast = ", ".join(f"{s}px {r[f'fast_{s}']:.0f}" for s in (64, 96, 128, 224))
        print("render fps (paper camera, fast settings):", fast)
        print(f"render fps at 64px with MuJoCo's default quality: {r['default_64']:.1f}")
    if "encode" not in a.skip:
        e = res["encode_64x64"] = bench_encode(a.encode_n)
        print("encode a 64x64 frame:", ", ".join(f"{k} {v['us']:.0f} us / {v['bytes']} B" for k, v in e.items()))
    if "overhead" not in a.skip:
        o = res["overhead"] = bench_overhead(a.overhead_tasks, a.overhead_episodes_per_task, a.overhead_repeats)
        print(
            f"bare env.step + render: {o['bare']['steps_per_s']:.0f} steps/s ({o['bare']['steps']} steps); "
            f"runner without recording: {o['runner_no_recording']['steps_per_s']:.0f} steps/s "
            f"(+{o['runner_no_recording']['overhead_pct']:.1f}%); "
            f"runner recording 64x64 PNG: {o['runner_recording']['steps_per_s']:.0f} steps/s "
            f"(+{o['runner_recording']['overhead_pct']:.1f}%, {o['runner_recording']['bytes_per_step']:.0f} B/step)"
        )
    if a.collect_episodes_per_task and "collect" not in a.skip:
        c = res["collect"] = bench_collect(a.collect_episodes_per_task, a.workers)
        extrapolated = (
            ""
            if c["episodes"] >= 500
            else f"; extrapolated to 50/task (500 episodes): {c['extrapolated_500_episodes_s'] / 60:.1f} min"
        )
        print(
            f"collect {c['episodes']} MT10 demos ({a.collect_episodes_per_task}/task, {c['workers']} workers): "
            f"{c['seconds']:.1f} s, {c['steps_per_s']:.0f} steps/s, success {c['success_rate']:.1%}, "
            f"{c['bytes'] / 1e6:.1f} MB{extrapolated}"
        )
    res["load_avg_1m_end"] = os.getloadavg()[0]
    print(f"(load average {res['load_avg_1m']:.2f} -> {res['load_avg_1m_end']:.2f} on {res['cpus']} CPUs)")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
