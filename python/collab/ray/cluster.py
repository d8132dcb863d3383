"""`LocalCluster`: a one-node Ray cluster on loopback for tests and benchmarks.

``ray start --head --node-ip-address 127.0.0.1 --port 0 --num-cpus K
--include-dashboard=false --disable-usage-stats --temp-dir /tmp/rayXXXX``: every server of
the node binds 127.0.0.1 (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, else Ray swaps loopback for
the machine's outside address), and everything it writes (sockets, logs, the address) is under
a private temp dir with a short path (Ray's unix sockets need paths under 108 bytes).

`stop` ends this cluster only: ``ray stop`` would end every Ray process on the machine (other
users' clusters too), so the processes whose command line names this temp dir are killed,
with every process under them (the workers), and waited for.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _ray_cli() -> str:
    here = Path(sys.executable).with_name("ray")
    return str(here) if here.exists() else (shutil.which("ray") or "ray")


class LocalCluster:
    """``with LocalCluster(num_cpus=2) as c: c.address``; ``c.env`` is the environment it was
    started with (the workers inherit it)."""

    def __init__(self, num_cpus: int = 2, *, env: dict[str, str] | None = None,
                 object_store_bytes: int = 256 << 20, start_timeout_s: float = 120.0) -> None:
        self.num_cpus = num_cpus
        self.env = {**os.environ, **(env or {}), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
        self.object_store_bytes = object_store_bytes
        self.start_timeout_s = start_timeout_s
        self.temp_dir: Path | None = None
        self.address = ""

    def start(self) -> LocalCluster:
        self.temp_dir = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))
        cmd = [
            _ray_cli(), "start", "--head", "--node-ip-address", "127.0.0.1", "--port", "0",
            "--num-cpus", str(self.num_cpus), "--num-gpus", "0", "--include-dashboard=false",
            "--disable-usage-stats", "--object-store-memory", str(self.object_store_bytes),
            "--temp-dir", str(self.temp_dir),
        ]
        try:
            p = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=self.start_timeout_s)
        except subprocess.TimeoutExpired as e:
            self.stop()
            raise RuntimeError(f"ray start did not finish in {self.start_timeout_s:.0f} s") from e
        marker = self.temp_dir / "ray_current_cluster"
        if p.returncode != 0 or not marker.exists():
            self.stop()
            raise RuntimeError(f"ray start failed ({p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")
        self.address = marker.read_text().strip()
        return self

    def processes(self) -> list:
        """This cluster's processes (psutil), the workers under them included."""
        import psutil

        if self.temp_dir is None:
            return []
        key = str(self.temp_dir)
        roots = []
        for p in psutil.process_iter(["cmdline"]):
            try:
                if any(key in a for a in (p.info["cmdline"] or [])):
                    roots.append(p)
            except psutil.Error:
                continue
        found = {p.pid: p for p in roots}
        for p in roots:
            try:
                for c in p.children(recursive=True):
                    found.setdefault(c.pid, c)
            except psutil.Error:
                continue
        return list(found.values())

    def stop(self, timeout_s: float = 30.0) -> None:
        """Kills this cluster's processes (SIGKILL, as ``ray stop --force``) and waits for them;
        removes the temp dir."""
        import psutil

        procs = self.processes()
        for p in procs:
            try:
                p.send_signal(signal.SIGKILL)
            except psutil.Error:
                pass
        deadline = time.monotonic() + timeout_s
        _, alive = psutil.wait_procs(procs, timeout=max(0.0, deadline - time.monotonic()))
        if self.temp_dir is not None:
            shutil.rmtree(self.temp_dir, ignore_errors=True)
            self.temp_dir = None
        if alive:
            raise RuntimeError(f"Ray processes survived SIGKILL: {[p.pid for p in alive]}")

    def __enter__(self) -> LocalCluster:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


__all__ = ["LocalCluster"]
