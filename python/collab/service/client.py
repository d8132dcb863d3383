"""`Client`: collabd's HTTP API from Python (standard library only, one keep-alive
connection per client)."""

from __future__ import annotations

import http.client
import json
import os
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import Any


class CollabdError(RuntimeError):
    """A request collabd answered with an error: ``status``, ``code`` and ``message`` are its
    JSON error body's."""

    def __init__(self, method: str, path: str, status: int, code: str, message: str):
        super().__init__(f"{method} {path}: {status} {code}: {message}")
        self.status, self.code, self.message = status, code, message


class Client:
    """``Client("http://127.0.0.1:7878", token)``; every method returns the reply's JSON."""

    def __init__(self, url: str, token: str, timeout: float = 120.0):
        u = urllib.parse.urlsplit(url)
        if u.scheme != "http" or not u.hostname:
            raise ValueError(f"{url!r}: expected http://HOST:PORT (collabd serves plain HTTP on loopback)")
        self.url, self.token, self.timeout = url.rstrip("/"), token, timeout
        self._host, self._port = u.hostname, u.port or 80
        self._conn: http.client.HTTPConnection | None = None

    def _connection(self) -> http.client.HTTPConnection:
        if self._conn is None:
            self._conn = http.client.HTTPConnection(self._host, self._port, timeout=self.timeout)
        return self._conn

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def request(self, method: str, path: str, body: bytes | None = None, *, raw: bool = False) -> Any:
        headers = {"Authorization": f"Bearer {self.token}"}
        if body is not None and body[:1] == b"{":
            headers["Content-Type"] = "application/json"
        for attempt in (0, 1):
            conn = self._connection()
            try:
                conn.request(method, path, body=body, headers=headers)
                resp = conn.getresponse()
                data = resp.read()
                break
            except (ConnectionError, http.client.HTTPException):
                # A keep-alive connection the server closed: reconnect once.
                self.close()
                if attempt:
                    raise
        if resp.status >= 400:
            try:
                err = json.loads(data)["error"]
                code, message = err["code"], err["message"]
            except (ValueError, KeyError, TypeError):
                code, message = "http", data.decode(errors="replace")[:500]
            raise CollabdError(method, path, resp.status, code, message)
        if raw:
            return data.decode(errors="replace")
        return json.loads(data) if data else None

    # -- uploads -----------------------------------------------------------------------------
    def upload(self, dataset: str, recording: str | os.PathLike) -> dict:
        """POSTs one MCAP recording; returns the ingest result (``version``, ``episodes_added``,
        ``episodes_skipped``, ``status``, ``replayed``)."""
        return self.request("POST", f"/v1/datasets/{dataset}/recordings", Path(recording).read_bytes())

    # -- reads -------------------------------------------------------------------------------
    def dataset(self, name: str) -> dict:
        return self.request("GET", f"/v1/datasets/{name}")

    def scheduler(self, model: str) -> dict:
        return self.request("GET", f"/v1/scheduler/{model}")

    def jobs(self, model: str | None = None) -> list[dict]:
        q = f"?model={urllib.parse.quote(model)}" if model else ""
        return self.request("GET", f"/v1/jobs{q}")

    def job_log(self, job: str, stream: str = "stderr", tail: int = 65536) -> str:
        return self.request("GET", f"/v1/jobs/{job}/logs?stream={stream}&tail={tail}", raw=True)

    def model(self, ref: str) -> dict:
        """``NAME``: the model and its versions; ``NAME@ALIAS`` / ``NAME@N``: the deployment
        query (version, path, sha256, dataset, metrics)."""
        return self.request("GET", f"/v1/models/{ref}")

    def evaluations(self, ref: str) -> list[dict]:
        return self.request("GET", f"/v1/models/{ref}/evaluations")

    def decision(self, id: int) -> dict:
        return self.request("GET", f"/v1/decisions/{id}")

    # -- waiting -----------------------------------------------------------------------------
    def wait_for(
        self, what: str, check: Callable[[], Any], timeout: float, on_tick: Callable[[], None] | None = None
    ) -> Any:
        """Polls ``check()`` (every 0.2 s, at most ``timeout`` s) until it returns something
        truthy, and returns it; raises TimeoutError naming ``what``."""
        deadline = time.monotonic() + timeout
        while True:
            got = check()
            if got:
                return got
            if on_tick is not None:
                on_tick()
            if time.monotonic() > deadline:
                raise TimeoutError(f"waited {timeout:.0f} s for {what}")
            time.sleep(0.2)

    def wait_round(self, model: str, rounds: int, timeout: float, on_tick: Callable[[], None] | None = None) -> dict:
        """Waits until ``model``'s scheduler has completed ``rounds`` rounds and is collecting
        again; returns its scheduler view."""

        def done():
            s = self.scheduler(model)
            st = s["state"]
            return s if st["rounds"] >= rounds and st["phase"] == "collecting" else None

        return self.wait_for(f"{model} to finish round {rounds}", done, timeout, on_tick)
