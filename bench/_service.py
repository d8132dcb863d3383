"""Shared parts of the collabd benchmarks (deploy_query_vs_mlflow.py, upload_ingest.py).

Private copies of the binaries, servers started in their own process group on 127.0.0.1 and
killed as a group, a minimal keep-alive HTTP/1.1 client over one socket, percentiles, the
machine's description."""

from __future__ import annotations

import json
import os
import platform
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RELEASE = ROOT / "target" / "release"


def copy_binaries(dst: Path, names: tuple[str, ...] = ("collabd", "collab-data"), wait_s: float = 300.0) -> dict:
    """Copies target/release/NAME to dst/NAME (others rebuild them: a copy keeps this run on one build).
    A copy that fails or does not run (a build writing it) is retried every 30 s, up to wait_s."""
    dst.mkdir(parents=True, exist_ok=True)
    out = {}
    for name in names:
        src, to = RELEASE / name, dst / name
        deadline = time.monotonic() + wait_s
        while True:
            try:
                if not src.exists():
                    raise FileNotFoundError(
                        f"{src} is missing: CARGO_BUILD_JOBS=1 cargo build --release --bin collabd --bin collab-data"
                    )
                shutil.copy2(src, to)
                subprocess.run([str(to), "--version"], capture_output=True, check=True, timeout=30)
                break
            except (OSError, subprocess.SubprocessError) as e:
                if time.monotonic() > deadline:
                    raise SystemExit(f"could not copy {src}: {e}") from None
                print(f"copying {src} failed ({e}); retrying in 30 s", flush=True)
                time.sleep(30)
        out[name] = to
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A server process in its own session; stop() ends its whole process group (TERM, then KILL)."""

    def __init__(self, cmd: list[str], log: Path, stdout_pipe: bool = False, env: dict | None = None) -> None:
        self.cmd = cmd
        self.log = log
        self._logf = open(log, "wb")
        self.p = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE if stdout_pipe else self._logf,
            stderr=self._logf,
            start_new_session=True,
            env=env,
        )

    def first_line(self, timeout_s: float) -> str:
        """The first stdout line (stdout_pipe=True), within timeout_s."""
        assert self.p.stdout is not None
        buf = b""
        deadline = time.monotonic() + timeout_s
        fd = self.p.stdout.fileno()
        while b"\n" not in buf:
            left = deadline - time.monotonic()
            if left <= 0 or self.p.poll() is not None:
                raise SystemExit(f"{self.cmd[0]} printed no first line (exit {self.p.poll()}); log: {self.log}")
            r, _, _ = select.select([fd], [], [], min(left, 0.5))
            if r:
                chunk = os.read(fd, 4096)
                if not chunk:
                    continue
                buf += chunk
        return buf.split(b"\n", 1)[0].decode()

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self) -> None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        try:  # whatever is left of the group (workers of a server whose parent exited first)
            os.killpg(self.p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if self.p.poll() is None:
            self.p.wait(timeout=10)
        self._logf.close()


def start_collabd(collabd: Path, data_dir: Path, edit=None) -> tuple[Proc, int, dict]:
    """`collabd init --dir data_dir --json` (config edited by `edit(text)` if given), then
    `collabd serve` on a free loopback port. Returns (process, port, tokens)."""
    init = subprocess.run([str(collabd), "init", "--json", "--dir", str(data_dir)], capture_output=True, text=True)
    if init.returncode != 0:
        raise SystemExit(f"collabd init failed: {init.stderr}")
    got = json.loads(init.stdout)
    cfg = Path(got["config"])
    if edit is not None:
        cfg.write_text(edit(cfg.read_text()))
    proc = Proc(
        [str(collabd), "serve", "--config", str(cfg), "--listen", "127.0.0.1:0"],
        data_dir / "collabd.log",
        stdout_pipe=True,
    )
    try:
        line = proc.first_line(60)
        addr = json.loads(line)["listening"]
    except BaseException:
        proc.stop()
        raise
    host, port = addr.rsplit(":", 1)
    if host != "127.0.0.1":
        proc.stop()
        raise SystemExit(f"collabd listens on {addr}, not loopback")
    return proc, int(port), got["tokens"]


class KeepAlive:
    """One persistent HTTP/1.1 connection (TCP_NODELAY) sending pre-built requests and reading
    Content-Length or chunked replies. Cheaper per request than http.client, so the client
    costs as little as Python allows; the same client for every server measured."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout: float = 30.0) -> None:
        self.addr = (host, port)
        self.timeout = timeout
        self.sock: socket.socket | None = None
        self.buf = b""
        self.connects = 0
        self._connect()

    def _connect(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.sock = socket.create_connection(self.addr, timeout=self.timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""
        self.connects += 1

    @staticmethod
    def get_request(path: str, port: int, headers: dict[str, str] | None = None) -> bytes:
        lines = [f"GET {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", "Accept: application/json"]
        lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
        return ("\r\n".join(lines) + "\r\n\r\n").encode()

    def request(self, raw: bytes) -> tuple[int, bytes]:
        """Sends raw and returns (status, body); a connection the server closed is opened again
        (counted in `connects`) and the request sent once more."""
        for attempt in (0, 1):
            try:
                self.sock.sendall(raw)
                return self._read()
            except (ConnectionError, BrokenPipeError):
                if attempt:
                    raise
                self._connect()
        raise AssertionError("unreachable")

    def _fill(self) -> None:
        chunk = self.sock.recv(65536)
        if not chunk:
            raise ConnectionError("server closed the connection")
        self.buf += chunk

    def _read(self) -> tuple[int, bytes]:
        while (i := self.buf.find(b"\r\n\r\n")) < 0:
            self._fill()
        head, self.buf = self.buf[:i], self.buf[i + 4 :]
        lines = head.split(b"\r\n")
        status = int(lines[0].split(b" ", 2)[1])
        length, chunked, close = None, False, False
        for h in lines[1:]:
            k, _, v = h.partition(b":")
            k = k.strip().lower()
            if k == b"content-length":
                length = int(v)
            elif k == b"transfer-encoding" and b"chunked" in v.lower():
                chunked = True
            elif k == b"connection" and b"close" in v.lower():
                close = True
        if chunked:
            body = b""
            while True:
                while (j := self.buf.find(b"\r\n")) < 0:
                    self._fill()
                size = int(self.buf[:j].split(b";")[0], 16)
                self.buf = self.buf[j + 2 :]
                while len(self.buf) < size + 2:
                    self._fill()
                body += self.buf[:size]
                self.buf = self.buf[size + 2 :]
                if size == 0:
                    break
        elif length is not None:
            while len(self.buf) < length:
                self._fill()
            body, self.buf = self.buf[:length], self.buf[length:]
        else:  # until close
            try:
                while True:
                    self._fill()
            except ConnectionError:
                pass
            body, self.buf, close = self.buf, b"", True
        if close:
            self._connect()
        return status, body

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


def pct(sorted_values: list[float], p: float) -> float:
    """Nearest-rank percentile of already sorted values."""
    n = len(sorted_values)
    if n == 0:
        return float("nan")
    k = min(max(int(-(-p * n // 100)), 1), n) - 1
    return sorted_values[k]


def machine_info() -> dict:
    return {
        "cpus": os.cpu_count(),
        "loadavg": os.getloadavg(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "processor": platform.processor() or platform.machine(),
        "note": "2 shared cores: other sessions build and test on the same machine during the run, so "
        "figures carry noise (see loadavg before/after)",
    }


def install_sigterm_exit() -> None:
    """SIGTERM raises SystemExit so `finally` blocks stop the servers."""
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
