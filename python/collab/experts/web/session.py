"""One operator's session: its own environment, policy, episodes and recordings.

An `OperatorSession` runs its episodes on a thread of its own through the runner's
`EpisodeWorker` (the same loop and recording as ``collab run``), with

- `WebExpert` as the expert: at the person's turn it publishes the turn and blocks until the
  page sends a key for it;
- `TakeOverSchedule` as the schedule (fixed-interval:N, and take-over);
- `SessionObserver` as the episode observer: it publishes each new frame, ends the episode
  as ``abandoned`` when the page has gone silent, and writes the session's events on the
  diagnostics channel ``/collab/teleop``.

Everything the server's threads and the episode's thread share is guarded by one condition
variable (``cond``); a change bumps ``version`` and wakes the page's long poll.

Decision latency: from the moment the page is *told* it is the person's turn (the state
reply carrying the turn is about to be written) to the arrival of the key for that turn, on
one clock (``time.perf_counter``). A key the page sends for a turn it was not told of — the
policy's turn, an earlier turn, a turn already answered — is ignored and counted.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import traceback
import uuid
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ...record import images as _images
from ...runner.config import RunConfig
from ...runner.core import EndEpisode, EpisodeObserver, EpisodeWorker
from ...types import Observation
from ..base import Expert, ExpertAnswer
from . import keys as K
from .config import TeleopConfig
from .plan import EpisodePlan
from .schedule import TakeOverSchedule

#: The diagnostics channel of teleoperation events (JSON; ingest ignores it).
TELEOP_TOPIC = "/collab/teleop"
#: Frames kept per session for ``/frame.png`` (the page fetches the newest; a few back are
#: kept so a fetch that races the next step still gets the frame it asked for).
FRAMES_KEPT = 16
#: Session states; the last four are final.
STARTING, RUNNING, DONE, ABANDONED, STOPPED, FAILED = "starting", "running", "done", "abandoned", "stopped", "error"
FINAL = (DONE, ABANDONED, STOPPED, FAILED)


class WebExpert(Expert):
    """The person at the page, as a synchronous expert (kind ``web``)."""

    kind = "web"

    def __init__(self, session: OperatorSession) -> None:
        self.session = session
        self.operator_id = session.operator

    def act(self, observation: Observation) -> ExpertAnswer | None:
        return self.session.await_key(observation)


class SessionObserver(EpisodeObserver):
    def __init__(self, session: OperatorSession, worker: EpisodeWorker) -> None:
        self.session, self.worker = session, worker

    def episode_started(self, spec, episode_uid, env, observation) -> None:
        self.session.on_episode_started(spec, episode_uid, env, observation)

    def step_done(self, k, actor, action, result) -> None:
        self.session.on_step(k, actor, action, result, self._write)

    def episode_ending(self, reason: str) -> None:
        self.session.on_episode_ending(reason, self._write)

    def _write(self, events: list[dict[str, Any]]) -> None:
        rec = self.worker.recorder
        if rec is None or not rec.in_episode:
            return
        for e in events:
            rec.diagnostic(TELEOP_TOPIC, {"episode_uid": rec.episode_uid, **e})


class OperatorSession:
    """``start()`` runs the session's episodes on its own thread; the server calls
    `snapshot`, `press`, `set_take_over` and `frame` from its request threads."""

    def __init__(
        self,
        config: TeleopConfig,
        run_config: RunConfig,
        plan: EpisodePlan,
        suite,
        operator: str,
        *,
        on_finished: Callable[[OperatorSession], None] | None = None,
    ) -> None:
        self.config = config
        self.operator = operator
        self.id = uuid.uuid4().hex  # also the session cookie's value: unguessable
        self.plan, self.suite = plan, suite
        self.on_finished = on_finished
        self.schedule = TakeOverSchedule(config.n)
        self.expert = WebExpert(self)
        self.run_config = dataclasses.replace(run_config, schedule=self.schedule, expert=lambda: self.expert)
        self.cond = threading.Condition()
        self.finished = threading.Event()
        self.created_at = time.time()
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self.created_at))
        self.stem = f"teleop-{operator}-{stamp}-{self.id[:8]}"
        self.version = 0
        self.status = STARTING
        self.error: str | None = None
        self.traceback: str | None = None
        self.closing = False
        self.last_seen = time.perf_counter()
        # the episode in progress
        self.number = 0  # 1-based episode number within the session
        self.episode: dict[str, Any] | None = None
        self.step = 0  # steps done = the index of the observation on screen
        self.frames: OrderedDict[tuple[int, int], bytes] = OrderedDict()
        self.turn = "none"  # "policy" | "person" | "none"
        self.turn_id = 0
        self.turn_kind = ""
        self.turn_started = 0.0
        self.told_at: float | None = None
        self.key: str | None = None
        self.key_at = 0.0
        self.gripper = K.OPEN
        self.ignored_keys = 0
        self.ignored_total = 0
        self.take_over_steps = 0
        self.latencies: list[float] = []
        self.events: list[dict[str, Any]] = []
        self.results: list[dict[str, Any]] = []
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> OperatorSession:
        self._thread = threading.Thread(target=self._run, name=f"teleop-{self.operator}", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float | None = 30.0) -> None:
        """Stop: a running episode ends ``stopped`` at its next step or turn (its steps are
        kept) and the session's recordings are finalised."""
        with self.cond:
            self.closing = True
            self._changed()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def final(self) -> bool:
        return self.status in FINAL

    def _changed(self) -> None:  # holding cond
        self.version += 1
        self.cond.notify_all()

    def _touch(self) -> None:  # holding cond
        self.last_seen = time.perf_counter()

    def _silent_for(self) -> float:
        return time.perf_counter() - self.last_seen

    def _run(self) -> None:
        worker = None
        try:
            worker = EpisodeWorker(self.run_config)
            with self.cond:
                self.status = RUNNING
                self._changed()
            for number in range(1, self.config.episodes + 1):
                with self.cond:
                    if self.closing:
                        self.status = STOPPED
                    elif self._silent_for() > self.config.disconnect_s:
                        self.status = ABANDONED  # gone between episodes: start no other
                    if self.final:
                        self._changed()
                        break
                spec = self.plan.take()
                variant = self.suite.variant(spec.task, spec.variant)
                path = Path(self.config.out) / f"{self.stem}-e{number}.mcap"
                worker.record_to(str(path))
                with self.cond:
                    self.number = number
                result = worker.run_episode(spec, variant, observer=SessionObserver(self, worker))
                worker.record_to(None)  # closes the file: this episode's recording is final
                summary = self._episode_result(result, path if path.exists() else None)
                if summary["recording"] and self.config.upload:
                    self._upload(summary)
                with self.cond:
                    self.results.append(summary)
                    self.episode = None
                    self.turn = "none"
                    if result.reason == "abandoned":
                        self.status = ABANDONED
                    elif result.reason == "stopped":
                        self.status = STOPPED
                    self._changed()
                if self.final:
                    break
            with self.cond:
                if not self.final:
                    self.status = DONE
                self._changed()
        except BaseException as e:  # the session ends; the server and the other sessions go on
            with self.cond:
                self.status = FAILED
                self.error = f"{type(e).__name__}: {e}"
                self.traceback = traceback.format_exc()
                self._changed()
        finally:
            if worker is not None:
                try:
                    worker.close()  # finalises a recording left open by an error
                except Exception as e:  # pragma: no cover - best effort
                    with self.cond:
                        self.error = self.error or f"closing: {type(e).__name__}: {e}"
            self.finished.set()
            if self.on_finished is not None:
                self.on_finished(self)

    def _episode_result(self, result, path: Path | None) -> dict[str, Any]:
        with self.cond:
            return {
                **result.to_dict(),
                "number": self.number,
                "operator": self.operator,
                "ignored_keys": self.ignored_keys,
                "take_over_steps": self.take_over_steps,
                "latencies_s": list(self.latencies),
                "recording": str(path) if path is not None else None,
                "upload": None,
                "upload_error": None,
            }

    def _upload(self, summary: dict[str, Any]) -> None:
        from ...service.client import Client, CollabdError

        c = self.config
        client = Client(c.upload, c.upload_token or "")
        try:
            summary["upload"] = client.upload(c.dataset, summary["recording"])
        except (CollabdError, OSError) as e:  # kept on disk; the page and the summary say so
            summary["upload_error"] = f"{type(e).__name__}: {e}"
        finally:
            client.close()

    # ------------------------------------------------------------------ episode thread
    def on_episode_started(self, spec, episode_uid: str, env, observation: Observation) -> None:
        with self.cond:
            self.episode = {
                "number": self.number,
                "uid": episode_uid,
                "task": spec.task,
                "variant": spec.variant,
                "seed": spec.seed,
                "instruction": env.instruction,
                "max_steps": self.config.max_steps,
            }
            self.step = 0
            self.gripper = K.OPEN
            self.ignored_keys = self.take_over_steps = 0
            self.latencies = []
            self.events = []  # what arrived between episodes belongs to neither
            self.turn = "policy"
            self._frame(observation)
            self._changed()

    def on_step(self, k: int, actor: str, action: np.ndarray, result, write) -> None:
        with self.cond:
            self.step = k + 1
            self.gripper = K.gripper_of(action)
            self._frame(result.observation)
            self._changed()
            events, self.events = self.events, []
            closing, silent = self.closing, self._silent_for()
        write(events)
        if closing:
            raise EndEpisode("stopped")
        if silent > self.config.disconnect_s:
            self._abandon(silent, write)

    def _abandon(self, silent: float, write) -> None:
        write([{"event": "disconnected", "step": self.step, "silent_s": silent}])
        raise EndEpisode("abandoned")

    def on_episode_ending(self, reason: str, write) -> None:
        with self.cond:
            events, self.events = self.events, []
            self.turn = "none"
            self._changed()
            end = {
                "event": "end",
                "reason": reason,
                "steps": self.step,
                "ignored_keys": self.ignored_keys,
                "take_over_steps": self.take_over_steps,
            }
        write([*events, end])

    def _frame(self, observation: Observation) -> None:  # holding cond
        if not observation.images:
            return
        name = sorted(observation.images)[0]
        self.frames[(self.number, self.step)] = _images.encode(observation.images[name], "png")
        while len(self.frames) > FRAMES_KEPT:
            self.frames.popitem(last=False)

    def await_key(self, observation: Observation) -> ExpertAnswer | None:
        """The person's turn (called by `WebExpert.act` on the episode's thread): publish it,
        wait for its key. Raises `EndEpisode` when the page goes silent (``abandoned``) or the
        server stops (``stopped``); returns None when a take-over turn is handed back."""
        limit = self.config.disconnect_s
        with self.cond:
            self.turn_id += 1
            self.turn = "person"
            self.turn_kind = "take-over" if self.schedule.last_was_take_over else "scheduled"
            self.turn_started = time.perf_counter()
            self.told_at = None
            self.key = None
            self._changed()
            try:
                while self.key is None:
                    if self.closing:
                        raise EndEpisode("stopped")
                    silent = self._silent_for()
                    if silent > limit:
                        self.events.append({"event": "disconnected", "step": self.step, "silent_s": silent})
                        raise EndEpisode("abandoned")
                    if self.turn_kind == "take-over" and not self.schedule.take_over:
                        self.schedule.declined()
                        self.events.append({"event": "declined", "turn": self.turn_id, "step": self.step})
                        return None
                    # Woken by a key, a take-over change or closing; else in time to see silence.
                    self.cond.wait(timeout=max(0.01, min(0.5, limit - silent + 0.01)))
                key, latency = self.key, self.key_at - self.told_at
                action = K.action_for_key(key, self.gripper, self.config.key_step)
                self.latencies.append(latency)
                self.take_over_steps += self.turn_kind == "take-over"
                self.events.append(
                    {
                        "event": "turn",
                        "turn": self.turn_id,
                        "step": self.step,
                        "kind": self.turn_kind,
                        "key": key,
                        "latency_s": latency,
                        "told_after_s": self.told_at - self.turn_started,
                    }
                )
                return ExpertAnswer(action=action, latency_s=latency, info={"key": key, "turn": self.turn_id})
            finally:
                self.turn = "policy"
                self._changed()

    # ------------------------------------------------------------------ request threads
    def snapshot(self, since: int | None, hold_s: float) -> dict[str, Any]:
        """The page's view, once ``version`` differs from ``since`` (a long poll: at most
        ``hold_s`` seconds). Each call is the page's heartbeat."""
        with self.cond:
            self._touch()
            deadline = time.perf_counter() + hold_s
            while since is not None and since == self.version and not self.final:
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                self.cond.wait(left)
            self._touch()
            if self.turn == "person" and self.told_at is None:
                self.told_at = time.perf_counter()  # the reply that tells the page is written next
            return self._view()

    def _view(self) -> dict[str, Any]:  # holding cond
        person = self.turn == "person"
        frame = None
        if self.frames:
            (number, step) = next(reversed(self.frames))
            frame = {"episode": number, "step": step, "url": f"/frame.png?episode={number}&step={step}"}
        return {
            "operator": self.operator,
            "status": self.status,
            "error": self.error,
            "version": self.version,
            "n": self.config.n,
            "take_over_allowed": self.schedule.uses_policy,
            "episodes": self.config.episodes,
            "episode": dict(self.episode) if self.episode else None,
            "step": self.step,
            "turn": self.turn,
            "turn_id": self.turn_id if person else None,
            "turn_kind": self.turn_kind if person else None,
            "policy_steps_until_turn": 0 if person else self.schedule.policy_steps_until_turn(),
            "take_over": bool(self.schedule.take_over),
            "gripper": "closed" if self.gripper == K.CLOSED else "open",
            "ignored_keys": self.ignored_keys,
            "ignored_keys_total": self.ignored_total,
            "expert_steps": len(self.latencies),
            "last_latency_s": self.latencies[-1] if self.latencies else None,
            "frame": frame,
            "results": [_brief(r) for r in self.results],
            "disconnect_s": self.config.disconnect_s,
        }

    def press(self, key: str, turn: int | None) -> dict[str, Any]:
        """A key from the page, for the turn ``turn`` it was shown (None: it was shown none).
        Only a key for the current, told, unanswered turn is taken; any other is ignored
        and counted (never recorded as an action)."""
        if key not in K.STEP_KEYS:
            raise ValueError(f"unknown key {key!r}")
        with self.cond:
            self._touch()
            now = time.perf_counter()
            why = None
            if self.status != RUNNING or self.episode is None:
                why = "no episode running"
            elif self.turn != "person" or self.told_at is None:
                why = "not the person's turn"
            elif turn != self.turn_id:
                why = "for another turn"
            elif self.key is not None:
                why = "turn already answered"
            if why is None:
                self.key, self.key_at = key, now
                self.cond.notify_all()  # the episode's thread, waiting in await_key
                return {"accepted": True, "turn": self.turn_id, "ignored_keys": self.ignored_keys}
            self.ignored_keys += 1
            self.ignored_total += 1
            self.events.append({"event": "ignored_key", "key": key, "step": self.step, "turn": turn, "why": why})
            self._changed()
            return {"accepted": False, "why": why, "ignored_keys": self.ignored_keys}

    def set_take_over(self, on: bool) -> dict[str, Any]:
        with self.cond:
            self._touch()
            if not self.schedule.uses_policy:
                raise ValueError("take-over needs a policy to hand back to (--n 0 is the person alone)")
            if bool(self.schedule.take_over) != on:
                self.schedule.take_over = on
                self.events.append({"event": "take_over", "on": on, "step": self.step})
                self._changed()
            return {"take_over": on}

    def frame(self, number: int | None, step: int | None) -> tuple[int, int, bytes] | None:
        """The frame of (episode number, step) if it is still kept, else the newest one."""
        with self.cond:
            if not self.frames:
                return None
            key = (number, step)
            if key not in self.frames:
                key = next(reversed(self.frames))
            return (*key, self.frames[key])


def _brief(r: dict[str, Any]) -> dict[str, Any]:
    keep = ("number", "task", "variant", "success", "reason", "steps", "expert_steps", "ignored_keys",
            "take_over_steps", "episode_uid", "upload_error")
    out = {k: r.get(k) for k in keep}
    out["uploaded"] = r.get("upload") is not None
    return out


__all__ = ["FINAL", "TELEOP_TOPIC", "OperatorSession", "SessionObserver", "WebExpert"]
