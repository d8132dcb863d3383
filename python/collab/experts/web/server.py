"""`TeleopServer`: the teleoperation page and its JSON API, on the standard library's
`ThreadingHTTPServer` (one thread per request; the page's long poll holds one).

Routes (docs/teleop.md, "HTTP"):

    GET  /                      the page for this browser's session, else the login form
    GET  /?operator=NAME        log in: a new session for NAME, its cookie, redirect to /
    GET  /api/state?since=V     the session's view once its version differs from V (long poll)
    POST /api/key               {"key": "w", "turn": 3}  (JSON) -> accepted or ignored
    POST /api/take-over         {"on": true}
    GET  /frame.png?episode=E&step=K   the camera frame after K steps of episode E

A session is found by its cookie (``collab_teleop``, an unguessable id, HttpOnly,
SameSite=Strict) and by nothing else: one operator's requests never reach another's session.
POSTs must be JSON, which a cross-site form cannot send without a CORS preflight this server
never answers.
"""

from __future__ import annotations

import html
import json
import threading
import urllib.parse
from http import HTTPStatus
from http.cookies import CookieError, SimpleCookie
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any

from .config import TeleopConfig, check_operator
from .session import FINAL, OperatorSession

COOKIE = "collab_teleop"
MAX_BODY = 4096


def _page() -> bytes:
    return resources.files(__package__).joinpath("page.html").read_bytes()


LOGIN = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>collab teleop: log in</title>
<link rel="icon" href="data:,">
<style>body {{ font: 15px system-ui, sans-serif; margin: 12vh auto; max-width: 26em; color: #1d232a; }}
input, button {{ font: inherit; padding: 6px 10px; }} .error {{ color: #9c2a1f; }}</style></head>
<body><h1>collab teleop</h1>
<p>You play the expert: the policy acts, and every {n} policy steps it is your turn.</p>
{error}<form method="get" action="/" id="login">
<label>Operator name <input name="operator" id="operator" required pattern="[A-Za-z0-9_\\-]{{1,64}}"
 autocomplete="username" autofocus></label> <button type="submit">Start</button></form></body></html>
"""


class TeleopServer:
    """``TeleopServer(config).start()``; ``url``; ``sessions`` (id -> `OperatorSession`);
    ``close()`` stops every session (their running episodes end ``stopped``, recorded) and
    the HTTP server."""

    def __init__(self, config: TeleopConfig) -> None:
        self.config = config
        self.sessions: dict[str, OperatorSession] = {}
        self._lock = threading.Condition()
        self.ended = 0
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self.url = ""
        self.run_config = None
        self.page = _page()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> TeleopServer:
        from ...envs.suites import suite_for
        from ...runner.config import EnvConfig, RecordConfig, RunConfig
        from ...runner.core import apply_policy_env
        from .plan import EpisodePlan

        c = self.config
        env = EnvConfig(suite=c.suite) if c.image_size is None else EnvConfig(suite=c.suite, image_size=c.image_size)
        base = RunConfig(
            env=env,
            record=RecordConfig(out=c.out, round=c.round),
            seed_set=c.seed_set,
            tasks=c.tasks,
            salt=c.salt,
            schedule=c.schedule_name,
            policy=c.policy,
            expert=None,  # each session's own `WebExpert`
            max_steps=c.max_steps,
            control_period_s=c.policy_step_s,  # the visible pace; an expert step waits for the person anyway
        )
        # A checkpoint brings the camera size and state it was trained on; an --image-size that
        # disagrees is a PolicySpecError, as in `collab run`.
        self.run_config = apply_policy_env(base, () if c.image_size is None else ("env.image_size",))
        self.plan = EpisodePlan(c.seed_set, c.suite, c.tasks, c.salt)  # unknown tasks fail here
        self.suite = suite_for(c.seed_set, c.suite)
        Path(c.out).mkdir(parents=True, exist_ok=True)
        handler = type("TeleopHandler", (_Handler,), {"app": self})
        self._httpd = ThreadingHTTPServer((c.host, c.port), handler)
        self._httpd.daemon_threads = True
        host, port = self._httpd.server_address[:2]
        self.url = f"http://{host}:{port}/"
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="teleop-http", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        with self._lock:
            sessions = list(self.sessions.values())
        for s in sessions:  # all at once: each ends its episode at its next step or turn
            with s.cond:
                s.closing = True
                s.cond.notify_all()
        for s in sessions:
            s.close()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self) -> TeleopServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def wait_ended(self, count: int, timeout: float | None = None) -> bool:
        """Blocks until ``count`` sessions have ended (True), or ``timeout`` passes (False)."""
        with self._lock:
            return self._lock.wait_for(lambda: self.ended >= count, timeout)

    def _ended(self, session: OperatorSession) -> None:
        with self._lock:
            self.ended += 1
            self._lock.notify_all()

    # ------------------------------------------------------------------ sessions
    def session_for(self, sid: str | None) -> OperatorSession | None:
        with self._lock:
            return self.sessions.get(sid) if sid else None

    def by_operator(self, operator: str) -> list[OperatorSession]:
        with self._lock:
            return [s for s in self.sessions.values() if s.operator == operator]

    def login(self, operator: str, current: OperatorSession | None) -> OperatorSession:
        """The session ``operator`` gets: this browser's own live one, else a new one. Raises
        `PermissionError` for a name not allowed, `FileExistsError` while the operator has a
        live session in another browser."""
        check_operator(operator)
        allowed = self.config.operator
        if allowed and operator not in allowed:
            raise PermissionError(f"operator {operator!r} may not log in here (allowed: {', '.join(allowed)})")
        with self._lock:
            if current is not None and current.operator == operator and not current.final:
                return current
            live = [s for s in self.sessions.values() if s.operator == operator and not s.final]
            if live:
                raise FileExistsError(f"operator {operator} already has a session running in another browser")
            s = OperatorSession(self.config, self.run_config, self.plan, self.suite, operator, on_finished=self._ended)
            self.sessions[s.id] = s
        return s.start()


class _Handler(BaseHTTPRequestHandler):
    app: TeleopServer
    server_version = "collab-teleop"

    def log_message(self, format: str, *args: Any) -> None:
        pass  # one line per poll would drown the terminal

    # ------------------------------------------------------------------ helpers
    def _send(self, status: int, body: bytes, ctype: str, headers: dict[str, str] | None = None) -> None:
        try:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the browser went away; the session notices by its silence

    def _json(self, status: int, obj: Any) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"error": {"code": HTTPStatus(status).phrase.lower().replace(" ", "_"), "message": message}})

    def _html(self, status: int, body: str | bytes, headers: dict[str, str] | None = None) -> None:
        data = body.encode() if isinstance(body, str) else body
        self._send(status, data, "text/html; charset=utf-8", headers)

    def _login_form(self, status: int = 200, error: str = "") -> None:
        err = f'<p class="error" id="error">{html.escape(error)}</p>' if error else ""
        self._html(status, LOGIN.format(n=self.app.config.n, error=err))

    def _cookie_session(self) -> OperatorSession | None:
        raw = self.headers.get("Cookie")
        if not raw:
            return None
        try:
            jar = SimpleCookie(raw)
        except CookieError:
            return None
        morsel = jar.get(COOKIE)
        return self.app.session_for(morsel.value) if morsel else None

    def _url(self) -> tuple[str, dict[str, str]]:
        u = urllib.parse.urlsplit(self.path)
        return u.path, {k: v[-1] for k, v in urllib.parse.parse_qs(u.query).items()}

    def _body(self) -> dict[str, Any] | None:
        """The JSON object sent, or None after answering the error."""
        ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype != "application/json":
            self._error(415, "send JSON (Content-Type: application/json)")
            return None
        try:
            n = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            n = -1
        if not 0 <= n <= MAX_BODY:
            self._error(413 if n > MAX_BODY else 400, f"a body of at most {MAX_BODY} bytes")
            return None
        try:
            obj = json.loads(self.rfile.read(n) or b"{}")
        except ValueError as e:
            self._error(400, f"not JSON: {e}")
            return None
        if not isinstance(obj, dict):
            self._error(400, "send a JSON object")
            return None
        return obj

    # ------------------------------------------------------------------ routes
    def do_GET(self) -> None:  # http.server dispatches on these names
        path, q = self._url()
        if path == "/":
            return self._index(q)
        if path == "/favicon.ico":
            return self._send(204, b"", "image/x-icon")
        session = self._cookie_session()
        if session is None:
            return self._error(401, "no session: open / and log in")
        if path == "/api/state":
            try:
                since = int(q["since"]) if "since" in q else None
            except ValueError:
                return self._error(400, "since must be an integer")
            hold = min(1.0, self.app.config.disconnect_s / 4)
            return self._json(200, session.snapshot(since, hold))
        if path == "/frame.png":
            try:
                number = int(q["episode"]) if "episode" in q else None
                step = int(q["step"]) if "step" in q else None
            except ValueError:
                return self._error(400, "episode and step must be integers")
            got = session.frame(number, step)
            if got is None:
                return self._error(404, "no frame yet")
            number, step, png = got
            return self._send(200, png, "image/png", {"X-Collab-Episode": str(number), "X-Collab-Step": str(step)})
        return self._error(404, f"no route {path}")

    def do_POST(self) -> None:
        path, _ = self._url()
        session = self._cookie_session()
        if session is None:
            return self._error(401, "no session: open / and log in")
        body = self._body()
        if body is None:
            return None
        if path == "/api/key":
            key, turn = body.get("key"), body.get("turn")
            if not isinstance(key, str) or not (turn is None or (isinstance(turn, int) and not isinstance(turn, bool))):
                return self._error(400, 'send {"key": "w", "turn": 3} (turn: the turn shown, or null)')
            try:
                return self._json(200, session.press(key, turn))
            except ValueError as e:
                return self._error(400, str(e))
        if path == "/api/take-over":
            on = body.get("on")
            if not isinstance(on, bool):
                return self._error(400, 'send {"on": true} or {"on": false}')
            try:
                return self._json(200, session.set_take_over(on))
            except ValueError as e:
                return self._error(409, str(e))
        return self._error(404, f"no route {path}")

    def _index(self, q: dict[str, str]) -> None:
        current = self._cookie_session()
        operator = q.get("operator")
        allowed = self.app.config.operator or []
        if operator is None and current is not None:
            return self._html(200, self.app.page)
        if operator is None and len(allowed) == 1:
            operator = allowed[0]  # the one operator this server is for: no form
        if operator is None:
            return self._login_form()
        try:
            s = self.app.login(operator, current)
        except ValueError as e:
            return self._login_form(400, str(e))
        except PermissionError as e:
            return self._login_form(403, str(e))
        except FileExistsError as e:
            return self._login_form(409, str(e))
        cookie = f"{COOKIE}={s.id}; Path=/; HttpOnly; SameSite=Strict"
        self._send(303, b"", "text/plain", {"Location": "/", "Set-Cookie": cookie})


__all__ = ["COOKIE", "FINAL", "TeleopServer"]
