"""``collab teleop``: serve the page until interrupted (or ``--exit-after`` sessions)."""

from __future__ import annotations

import json
import signal
import sys
import threading

from .config import TeleopConfig


def run_command(config: TeleopConfig, *, as_json: bool = False) -> int:
    from ...policies import PolicySpecError
    from .server import TeleopServer

    server = TeleopServer(config)
    try:
        server.start()
    except (PolicySpecError, ValueError, OSError) as e:  # a bad --policy / --tasks, a port in use
        print(f"collab teleop: error: {e}", file=sys.stderr)
        return 2
    env = server.run_config.env
    who = ", ".join(config.operator) if config.operator else "any name (login form)"
    print(
        f"collab teleop: {server.url}  operators: {who}; {config.schedule_name}, {config.episodes} episode(s) per "
        f"session, {env.image_size}px frames; recordings in {config.out}"
        + (f", uploaded to {config.upload} dataset {config.dataset}" if config.upload else ""),
        flush=True,
    )
    stop = threading.Event()
    # SIGTERM stops as Ctrl-C does: running episodes end `stopped`, recordings are finalised.
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.5):  # a short wait: Ctrl-C and SIGTERM are handled between waits
            if config.exit_after is not None and server.wait_ended(config.exit_after, timeout=0):
                break
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.close()
    results = [r for s in server.sessions.values() for r in s.results]
    if as_json:
        print(json.dumps({"url": server.url, "episodes": results}, indent=2, default=str))
    else:
        for r in results:
            state = "success" if r["success"] else r["reason"]
            up = f", upload failed: {r['upload_error']}" if r["upload_error"] else (", uploaded" if r["upload"] else "")
            print(
                f"{r['operator']}: {r['task']} variant {r['variant']}: {state}, {r['steps']} steps "
                f"({r['expert_steps']} by the person, {r['ignored_keys']} ignored keys) -> {r['recording']}{up}"
            )
    return 0


__all__ = ["run_command"]
