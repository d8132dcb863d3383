"""`Daemon`: runs `collabd` from Python — `collabd init` once (its tokens kept in
``DIR/tokens.json``, mode 0600, so a later `Daemon` on the same folder can talk to it), then
`collabd serve` on a loopback port, stopped with SIGTERM (or killed, for crash tests)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path
from typing import Any

from .client import Client


def collabd_binary() -> Path:
    """$COLLABD_BIN, else `collabd` on PATH, else the workspace's target/release/collabd."""
    env = os.environ.get("COLLABD_BIN")
    if env:
        return Path(env)
    on_path = shutil.which("collabd")
    if on_path:
        return Path(on_path)
    return Path(__file__).resolve().parents[3] / "target" / "release" / "collabd"


class Daemon:
    """``Daemon(dir, models_toml=..., settings=...)``: ``start()``, ``client(scope)``,
    ``stop()``, ``kill()``.

    ``models_toml`` (``[[models]]`` tables) is appended to the config `collabd init` wrote and
    ``settings`` replace its top-level keys (``{"collab": [...], "poll_s": 0.5}``);
    ``replace_models`` rewrites both for a later start."""

    def __init__(
        self,
        dir: str | os.PathLike,
        models_toml: str = "",
        settings: dict[str, Any] | None = None,
        env: dict[str, str] | None = None,
    ):
        self.dir = Path(dir)
        self.config = self.dir / "collabd.toml"
        self.env = env
        self.proc: subprocess.Popen | None = None
        self.url = ""
        self.stderr_path = self.dir / "collabd.stderr.log"
        self._init(models_toml, settings or {})

    def _init(self, models_toml: str, settings: dict[str, Any]) -> None:
        tokens = self.dir / "tokens.json"
        if self.config.exists():
            self.tokens = json.loads(tokens.read_text())
            return
        out = subprocess.run(
            [str(collabd_binary()), "init", "--json", "--dir", str(self.dir)], capture_output=True, text=True
        )
        if out.returncode != 0:
            raise RuntimeError(f"collabd init --dir {self.dir}: {out.stderr.strip()}")
        self.tokens = json.loads(out.stdout)["tokens"]
        fd = os.open(tokens, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump(self.tokens, f)
        (self.dir / "collabd.base.toml").write_text(self.config.read_text())
        self.replace_models(models_toml, settings)

    def replace_models(self, models_toml: str, settings: dict[str, Any] | None = None) -> None:
        """Rewrites the config as `collabd init` wrote it, with ``settings`` for its top-level
        keys and ``models_toml`` appended (takes effect at the next start)."""
        lines = (self.dir / "collabd.base.toml").read_text().splitlines()
        for key, value in (settings or {}).items():
            # JSON strings, numbers, booleans and lists of them are TOML too.
            line = f"{key} = {json.dumps(value)}"
            at = next((i for i, v in enumerate(lines) if re.match(rf"{re.escape(key)}\s*=", v)), None)
            if at is None:
                lines.insert(0, line)
            else:
                lines[at] = line
        self.config.write_text("\n".join(lines) + "\n\n" + models_toml)

    def start(self) -> Daemon:
        if self.proc is not None and self.proc.poll() is None:
            raise RuntimeError("collabd is already running")
        err = open(self.stderr_path, "ab")
        self.proc = subprocess.Popen(
            [str(collabd_binary()), "serve", "--listen", "127.0.0.1:0", "--config", str(self.config)],
            stdout=subprocess.PIPE,
            stderr=err,
            env=self.env,
        )
        err.close()
        line = self.proc.stdout.readline().decode()
        try:
            self.url = "http://" + json.loads(line)["listening"]
        except (ValueError, KeyError):
            code = self.proc.wait()
            tail = self.stderr_path.read_text(errors="replace")[-2000:]
            raise RuntimeError(f"collabd serve exited ({code}) before listening:\n{tail}") from None
        return self

    def client(self, scope: str = "admin") -> Client:
        return Client(self.url, self.tokens[scope])

    def stop(self, timeout: float = 60.0) -> int:
        """SIGTERM, then wait: the service finishes requests in flight and exits 0."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout)
        self.proc = None
        return code

    def kill(self) -> None:
        """SIGKILL (a crash): nothing is cleaned up, jobs it started are left running."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None

    def __enter__(self) -> Daemon:
        return self.start()

    def __exit__(self, *exc) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.stop()
