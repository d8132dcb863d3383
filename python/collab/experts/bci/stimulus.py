"""`collab bci stimulus`: the SSVEP flicker page a headset user looks at.

One box per target (`TargetSet`: 8 moves on 8..15 Hz), drawn on a canvas once per display
frame. The page measures the display's refresh rate R (the median requestAnimationFrame
interval over its first frames), then shows target ``i`` on frame ``k`` at luminance
``0.5 * (1 + sin(2 pi f_i k / R + phi_i))`` (sampled sinusoidal stimulation: any frequency
below R/2 is rendered on a display that shows every frame, not only divisors of R), with
phases ``phi_i = i * phase_step * pi`` (joint frequency-phase modulation, which FBCCA
tolerates and which keeps neighbouring targets apart). Frames the browser drops are counted
on the page. Served by the standard library on loopback; the page is one static HTML file
(`stimulus.html`) with the targets filled in.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import asdict, dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

from ...dataclass_cli import option
from .ssvep import TargetSet


@dataclass
class StimulusConfig:
    """``collab bci stimulus`` (flags generated from these fields)."""

    targets: int = option(8, "SSVEP targets (one per move, 8: all of them on 8..15 Hz)")
    phase_step: float = option(0.5, "phase offset between neighbouring targets, in units of pi")
    host: str = option("127.0.0.1", "address to listen on")
    port: int = option(0, "port (0: a free one; the URL is printed)")
    warmup_frames: int = option(60, "frames the page times to measure the refresh rate first")
    log_frames: int = option(600, "frames the page keeps in window.stimulus.log (for tests and checks)")

    def __post_init__(self) -> None:
        TargetSet.default(self.targets)  # raises ValueError naming a bad target count
        if not math.isfinite(self.phase_step):
            raise ValueError(f"phase_step={self.phase_step}: need a finite number")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port={self.port}: need 0..65535")
        if self.warmup_frames < 2 or self.log_frames < 0:
            raise ValueError("warmup_frames needs >= 2 and log_frames >= 0")

    def page_config(self) -> dict:
        ts = TargetSet.default(self.targets)
        return {
            "freqs": list(ts.freqs),
            "moves": list(ts.moves),
            "phases": [i * self.phase_step * math.pi for i in range(len(ts.freqs))],
            "warmup_frames": self.warmup_frames,
            "log_frames": self.log_frames,
        }


def page(config: StimulusConfig) -> bytes:
    """The stimulus page with `config`'s targets filled in."""
    html = resources.files(__package__).joinpath("stimulus.html").read_text(encoding="utf-8")
    return html.replace("/*CONFIG*/null", json.dumps(config.page_config())).encode()


class StimulusServer:
    """``with StimulusServer(config) as s: s.url``: serves the page on its own thread."""

    def __init__(self, config: StimulusConfig) -> None:
        body = page(config)

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    self._send(HTTPStatus.OK, "text/html; charset=utf-8", body)
                elif path == "/config.json":
                    self._send(HTTPStatus.OK, "application/json", json.dumps(config.page_config()).encode())
                else:
                    self._send(HTTPStatus.NOT_FOUND, "text/plain", b"not found\n")

            def _send(self, status: HTTPStatus, ctype: str, data: bytes) -> None:
                self.send_response(status)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args) -> None:  # quiet: the page polls nothing, one GET
                pass

        self.config = config
        self.httpd = ThreadingHTTPServer((config.host, config.port), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="stimulus", daemon=True)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def __enter__(self) -> StimulusServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join()


def run(config: StimulusConfig) -> int:
    """Serves until interrupted; prints ``{"url": ..., "targets": ...}`` first."""
    with StimulusServer(config) as s:
        print(json.dumps({"url": s.url, **asdict(config), **config.page_config()}), flush=True)
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            pass
    return 0


__all__ = ["StimulusConfig", "StimulusServer", "page", "run"]
