"""`collab teleop` (docs/teleop.md): headless Chromium plays the person on the page; the
recordings go through `collab-data ingest` (and collabd, for --upload).

Every wait is on something the page or the server shows (Playwright's expect /
wait_for_function, `TeleopServer.wait_ended`); the one deliberate pause stands for a person
thinking, and the test checks the recorded latency covers it."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from collab.experts.web import TeleopConfig
from collab.experts.web.keys import CLOSED, OPEN, action_for_key
from collab.experts.web.schedule import TakeOverSchedule
from collab.experts.web.session import TELEOP_TOPIC
from collab.record import read_recording
from conftest import collab_data_json

pytest_plugins = ["browser"]  # the `chromium` fixture (helpers imported in the tests)

ROOT = Path(__file__).resolve().parents[1]
THINK_S = 0.3  # a person's pause before one key (its recorded latency must cover it)


def _config(tmp_path: Path, **kw) -> TeleopConfig:
    base = dict(tasks=["reach-v3"], n=4, max_steps=14, port=0, host="127.0.0.1", out=str(tmp_path / "rec"),
                policy_step_s=0.0, disconnect_s=5.0)
    base.update(kw)
    return TeleopConfig(**base)


@contextlib.contextmanager
def serving(config: TeleopConfig):
    from collab.experts.web.server import TeleopServer

    server = TeleopServer(config).start()
    try:
        yield server
    finally:
        server.close()


def wait_turn(page, turn_id: int) -> str:
    """Waits until the page shows the person's turn ``turn_id`` or the session has ended;
    returns the page's session status."""
    page.wait_for_function(
        """(id) => {
            const t = document.getElementById('turn');
            return ['done', 'abandoned', 'stopped', 'error'].includes(document.body.dataset.status)
                || (t.dataset.turn === 'person' && Number(t.dataset.turnId) === id);
        }""",
        arg=turn_id,
    )
    return page.locator("body").get_attribute("data-status")


def press(page, key: str) -> None:
    page.keyboard.press(" " if key == "space" else key)


def frame_png(page) -> bytes:
    """The bytes of the frame the page shows, fetched with the page's own cookie."""
    src = page.locator("#frame").get_attribute("src")
    resp = page.context.request.get(src)
    assert resp.ok and resp.headers["content-type"] == "image/png", resp.status
    return resp.body()


def login(page, url: str, operator: str) -> None:
    page.goto(url)
    page.fill("#operator", operator)
    page.click("#login button[type=submit]")
    from playwright.sync_api import expect

    expect(page.locator("#operator")).to_have_text(operator)


def ingest(tmp_path: Path, *recordings) -> tuple[Path, list[dict]]:
    root = tmp_path / "ds"
    report = collab_data_json("ingest", *recordings, "--dataset", root)
    assert all(r["status"] == "ingested" for r in report["recordings"]), report
    return root, collab_data_json("episodes", root)


def episode_extra(root: Path) -> dict[str, dict]:
    """``collab/extra_json`` of each episode, by episode uid (the dataset's episode rows)."""
    import pyarrow.parquet as pq

    rows = {}
    for f in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        t = pq.read_table(f, columns=["collab/episode_uid", "collab/extra_json"]).to_pylist()
        rows.update({r["collab/episode_uid"]: json.loads(r["collab/extra_json"]) for r in t})
    return rows


def teleop_events(path) -> list[dict]:
    return [d.payload for d in read_recording(path).diagnostics if d.topic == TELEOP_TOPIC]


# ------------------------------------------------------------------------ no browser
def test_keys_make_the_documented_actions():
    assert action_for_key("w", OPEN).tolist() == [1, 0, 0, -1]
    assert action_for_key("s", CLOSED).tolist() == [-1, 0, 0, 1]
    assert action_for_key("a", OPEN, 0.5).tolist() == [0, 0.5, 0, -1]
    assert action_for_key("d", OPEN).tolist() == [0, -1, 0, -1]
    assert action_for_key("q", OPEN).tolist() == [0, 0, 1, -1] and action_for_key("e", OPEN).tolist() == [0, 0, -1, -1]
    assert action_for_key("space", OPEN).tolist() == [0, 0, 0, 1]  # toggles, does not move
    assert action_for_key("space", CLOSED).tolist() == [0, 0, 0, -1]
    with pytest.raises(ValueError, match="unknown key 'x'"):
        action_for_key("x", OPEN)


def test_take_over_runs_every_step_and_the_schedule_restarts_after_handing_back():
    s = TakeOverSchedule(2)
    s.reset()
    got = [s.actor(k) for k in range(6)]
    assert got == ["policy", "policy", "expert"] * 2  # fixed-interval:2 while nobody takes over
    assert s.policy_steps_until_turn() == 2
    s.take_over = True
    assert [s.actor(k) for k in range(6, 9)] == ["expert"] * 3 and s.last_was_take_over
    assert s.policy_steps_until_turn() == 0
    s.take_over = False  # handed back after an answered turn: N policy steps, then the person
    assert [s.actor(k) for k in range(9, 12)] == ["policy", "policy", "expert"]
    s.take_over = True
    assert s.actor(12) == "expert"
    s.take_over = False
    s.declined()  # handed back while that turn waited: the policy acted at step 12, the first of its N
    assert [s.actor(k) for k in range(13, 15)] == ["policy", "expert"]
    assert s.name == "fixed-interval:2"


def test_bad_teleop_flags_are_refused():
    from collab import cli

    _, a = cli.parse(["teleop", "--tasks", "reach-v3", "--operator", "alice", "--round", "3", "--port", "0",
                      "--policy-step-s", "0", "--disconnect-s", "1.5"])
    assert a["teleop"] == TeleopConfig(tasks=["reach-v3"], operator=["alice"], round=3, port=0, policy_step_s=0.0,
                                       disconnect_s=1.5)
    for bad, msg in ((dict(operator=["../x"]), "operator name"), (dict(upload="http://127.0.0.1:1"), "--dataset"),
                     (dict(disconnect_s=0), "disconnect"), (dict(n=-1), "--n")):
        with pytest.raises(ValueError, match=msg):
            TeleopConfig(**bad)
    # a policy that names nothing: exit 2 before anything listens
    assert cli.main(["teleop", "--policy", "gpt", "--port", "0", "--out", "/nonexistent/never"]) == 2


# ------------------------------------------------------------------------ in the browser (and one HTTP client)
def test_stopping_the_server_ends_a_running_episode_as_stopped_and_keeps_it(tmp_path):
    """No browser: an HTTP client with a cookie jar polls (the heartbeat) until its turn."""
    with serving(_config(tmp_path, operator=["gina"])) as server:
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
        with pytest.raises(urllib.error.HTTPError, match="Forbidden"):
            opener.open(server.url + "?operator=mallory", timeout=10)  # not on --operator
        opener.open(server.url, timeout=10).read()  # the one operator: logged in as gina
        version = None
        while True:
            view = json.loads(opener.open(server.url + "api/state" + (f"?since={version}" if version else ""),
                                          timeout=10).read())
            version = view["version"]
            if view["turn"] == "person":
                break
        server.close()  # what Ctrl-C / SIGTERM do
        (session,) = server.sessions.values()
    (r,) = session.results
    assert session.status == "stopped" and (r["reason"], r["steps"], r["expert_steps"]) == ("stopped", 4, 0)
    _, (row,) = ingest(tmp_path, r["recording"])
    assert (row["operator_id"], row["end_reason"], row["length"]) == ("gina", "stopped", 4)


def test_a_checkpoint_policy_brings_its_camera_and_state(chromium, tmp_path):
    """--policy ckpt:DIR: an untrained 32 px proprio VLA; the session renders and records at
    its size and state."""
    from playwright.sync_api import expect

    from browser import browser_page

    pytest.importorskip("torch")
    from collab.policies.vla import build_model, make_config, save_checkpoint

    stats = {
        "action": {"mean": [0.0] * 4, "std": [0.5] * 4, "min": [-1.0] * 4, "max": [1.0] * 4},
        "observation.state": {"mean": [0.0, 0.6, 0.2, 0.5], "std": [0.1, 0.1, 0.05, 0.3],
                              "min": [-0.5, 0.4, 0.05, 0.0], "max": [0.5, 0.9, 0.3, 1.0]},
    }
    vla = make_config("continuous", tasks=["reach the goal position"], state_dim=4, action_dim=4, image_size=32,
                      d_model=32, encoder_widths=[8, 16], encoder_pool=2, encoder_out_dim=32, head_hidden=32,
                      head_chunk=4)
    ckpt = save_checkpoint(tmp_path / "ckpt", build_model(vla, stats, seed=0), vla, stats, {"test": True})
    from collab.experts.web.server import TeleopServer
    from collab.policies import PolicySpecError

    with pytest.raises(PolicySpecError, match="needs --image-size 32"):
        TeleopServer(_config(tmp_path, policy=f"ckpt:{ckpt}", image_size=64)).start()
    with serving(_config(tmp_path, operator=["hana"], policy=f"ckpt:{ckpt}", max_steps=6)) as server:
        assert (server.run_config.env.image_size, server.run_config.env.state) == (32, "proprio")
        with browser_page(chromium, server.url) as run:
            assert wait_turn(run.page, 1) == "running"
            press(run.page, "w")
            expect(run.page.locator("body")).to_have_attribute("data-status", "done")
            assert run.page.locator("#frame").evaluate("i => [i.naturalWidth, i.naturalHeight]") == [32, 32]
        run.assert_no_errors()
        (session,) = server.sessions.values()
    (r,) = session.results
    (ep,) = read_recording(r["recording"]).episodes
    assert ep.start.policy.startswith("vla-continuous@") and ep.start.state_dim == 4
    assert [s.actor for s in ep.steps] == ["policy"] * 4 + ["expert", "policy"]


def test_a_person_plays_episodes_and_they_ingest_with_their_steps_and_latencies(chromium, tmp_path):
    from playwright.sync_api import expect

    from browser import browser_page

    keys = {1: ["w", "space"], 2: ["a", "q"]}  # per episode, one key per turn
    with serving(_config(tmp_path, operator=["alice"], round=7, episodes=2)) as server:
        with browser_page(chromium, server.url) as run:  # one operator: the page opens as alice
            page = run.page
            expect(page.locator("#operator")).to_have_text("alice")
            expect(page.locator("#instruction")).to_have_text("reach the goal position")
            shown, turn = [], 0
            for number, episode_keys in keys.items():
                for i, key in enumerate(episode_keys):
                    turn += 1  # turn ids count on across the session's episodes
                    assert wait_turn(page, turn) == "running"
                    step = (4, 9)[i]  # N=4: PPPPE PPPPE
                    expect(page.locator("#frame")).to_have_attribute("data-step", str(step))
                    expect(page.locator("#frame")).to_have_attribute("data-episode", str(number))
                    expect(page.locator("#step")).to_have_text(str(step))
                    expect(page.locator("#episode")).to_have_text(str(number))
                    shown.append(frame_png(page))
                    if turn == 1:
                        time.sleep(THINK_S)  # the person thinks (not synchronisation: see the latency check)
                    press(page, key)
            expect(page.locator("body")).to_have_attribute("data-status", "done")
            expect(page.locator("#results li")).to_have_count(2)
            expect(page.locator("#expert-steps")).to_have_text("2")
        run.assert_no_errors()
        (session,) = server.sessions.values()
        results = session.results
    assert len(set(shown)) == 4  # the image changed from turn to turn
    assert [r["number"] for r in results] == [1, 2] and results[0]["variant"] != results[1]["variant"]

    for r, episode_keys in zip(results, keys.values(), strict=True):
        path = r["recording"]
        (episode,) = read_recording(path).episodes  # one file per episode
        actors = [s.actor for s in episode.steps]
        assert actors == ["expert" if k in (4, 9) else "policy" for k in range(14)] and r["reason"] == "max_steps"
        expert = [s for s in episode.steps if s.actor == "expert"]
        # A move holds the gripper command of the step before; space toggles it.
        held = [CLOSED if episode.steps[k - 1].action[3] > 0 else OPEN for k in (4, 9)]
        assert [s.action.tolist() for s in expert] == [
            action_for_key(key, g).tolist() for key, g in zip(episode_keys, held, strict=True)]
        latencies = [s.msg.expert_latency_s for s in expert]
        assert latencies == pytest.approx(r["latencies_s"], rel=1e-6)
        assert all(0 < x < 30 for x in latencies)
        assert all(s.msg.expert_latency_s == 0 for s in episode.steps if s.actor == "policy")
        assert episode.start.expert_kind == "web" and episode.start.operator_id == "alice"
        turns = [e for e in teleop_events(path) if e["event"] == "turn"]
        assert [(e["step"], e["key"], e["kind"]) for e in turns] == [
            (4, episode_keys[0], "scheduled"), (9, episode_keys[1], "scheduled")]
    assert results[0]["latencies_s"][0] >= THINK_S

    root, rows = ingest(tmp_path, *(r["recording"] for r in results))
    extra = episode_extra(root)
    for r in results:
        (row,) = [x for x in rows if x["episode_uid"] == r["episode_uid"]]
        assert (row["operator_id"], row["expert_kind"], row["expert_steps"], row["length"]) == ("alice", "web", 2, 14)
        assert (row["schedule"], row["end_reason"]) == ("fixed-interval:4", "max_steps")
        assert extra[row["episode_uid"]]["round"] == 7 and extra[row["episode_uid"]]["variant"] == r["variant"]
        frames = collab_data_json("show", root, row["episode_index"])["frames"]
        assert [f["actor"] for f in frames] == ["expert" if k in (4, 9) else "policy" for k in range(14)]
        assert [f["expert_latency_s"] for f in frames if f["actor"] == "expert"] == pytest.approx(
            r["latencies_s"], rel=1e-6)


def test_two_operators_at_once_see_only_their_own_episodes(chromium, tmp_path):
    from playwright.sync_api import expect

    from browser import browser_page

    with serving(_config(tmp_path)) as server:
        url = server.url
        # No cookie, no session: nothing of anyone's is served.
        for path in ("api/state", "frame.png?episode=1&step=0"):
            with pytest.raises(urllib.error.HTTPError, match="Unauthorized") as e:
                urllib.request.urlopen(url + path, timeout=10)
            assert e.value.code == 401
        with browser_page(chromium, url) as a, browser_page(chromium, url) as b:
            login(a.page, url, "alice")
            login(b.page, url, "bob")
            # bob's browser cannot take over alice's live session by her name
            assert b.page.goto(url + "?operator=alice").status == 409
            b.page.goto(url)
            expect(b.page.locator("#operator")).to_have_text("bob")
            pages = {"alice": a.page, "bob": b.page}
            seen: dict[str, list[bytes]] = {"alice": [], "bob": []}
            for turn in (1, 2):  # interleaved: alice's turn, bob's turn, alice's, bob's
                for name, page in pages.items():
                    assert wait_turn(page, turn) == "running"
                    expect(page.locator("#operator")).to_have_text(name)
                    seen[name].append(frame_png(page))
                    press(page, "q" if name == "alice" else "e")
            for page in pages.values():
                expect(page.locator("body")).to_have_attribute("data-status", "done")
            # The same frame address gives each browser its own session's frame.
            same = "frame.png?episode=1&step=4"
            assert a.page.context.request.get(url + same).body() != b.page.context.request.get(url + same).body()
            state = {n: p.context.request.get(url + "api/state").json() for n, p in pages.items()}
        a.assert_no_errors()  # bob's 409 above was asked for; alice's page saw nothing wrong
        sessions = {s.operator: s for s in server.sessions.values()}
    assert {n: s["operator"] for n, s in state.items()} == {"alice": "alice", "bob": "bob"}
    assert seen["alice"][0] != seen["bob"][0] and seen["alice"][1] != seen["bob"][1]
    (ra,), (rb,) = sessions["alice"].results, sessions["bob"].results
    assert ra["variant"] != rb["variant"] and ra["seed"] != rb["seed"]  # different task variants
    assert ra["recording"] != rb["recording"]
    for r, key in ((ra, "q"), (rb, "e")):
        rec = read_recording(r["recording"])
        assert [e.start.operator_id for e in rec.episodes] == [r["operator"]]  # only its own operator
        (ep,) = rec.episodes
        assert [s.action[2] for s in ep.steps if s.actor == "expert"] == ([1.0, 1.0] if key == "q" else [-1.0, -1.0])
    root, rows = ingest(tmp_path, ra["recording"], rb["recording"])
    assert sorted((r["operator_id"], r["expert_steps"]) for r in rows) == [("alice", 2), ("bob", 2)]
    (only,) = collab_data_json("episodes", root, "--operator", "bob")
    assert only["episode_uid"] == rb["episode_uid"]


def test_keys_out_of_turn_are_ignored_and_counted_and_take_over_hands_back(chromium, tmp_path):
    from playwright.sync_api import expect

    from browser import browser_page

    # A visible pace (N=6 at 0.25 s a policy step), so the test can press keys while the policy acts.
    with serving(_config(tmp_path, operator=["carol"], n=6, policy_step_s=0.25, max_steps=24)) as server:
        with browser_page(chromium, server.url) as run:
            page = run.page
            expect(page.locator("#turn")).to_have_attribute("data-turn", "policy")
            expect(page.locator("#until")).to_contain_text("until your turn")
            for key in ("w", "a", "q"):  # the policy's turn: each is ignored
                press(page, key)
            expect(page.locator("#ignored")).to_have_text("3")
            assert wait_turn(page, 1) == "running"
            press(page, "d")
            press(page, "s")  # a second key for the same turn: ignored too
            expect(page.locator("#ignored")).to_have_text("4")
            page.click("#take-over")  # during the policy's steps: from the next step on, every step is carol's
            expect(page.locator("#take-over")).to_have_attribute("aria-pressed", "true")
            for turn in (2, 3):
                assert wait_turn(page, turn) == "running"
                expect(page.locator("#turn")).to_have_attribute("data-kind", "take-over")
                press(page, "q")
            assert wait_turn(page, 4) == "running"
            page.keyboard.press("t")  # hand back while take-over turn 4 waits: the policy acts instead
            expect(page.locator("#take-over")).to_have_attribute("aria-pressed", "false")
            turn = 5
            while wait_turn(page, turn) == "running":  # the schedule's turns again, to the end
                expect(page.locator("#turn")).to_have_attribute("data-kind", "scheduled")
                press(page, "e")
                turn += 1
            expect(page.locator("#results li")).to_have_count(1)
        run.assert_no_errors()
        (session,) = server.sessions.values()
        (result,) = session.results
    assert result["ignored_keys"] == 4 and result["take_over_steps"] == 2

    (episode,) = read_recording(result["recording"]).episodes
    actors = "".join("E" if s.actor == "expert" else "P" for s in episode.steps)
    expert_keys = [(int(np.argmax(np.abs(s.action[:3]))), float(np.sign(s.action[np.argmax(np.abs(s.action[:3]))])))
                   for s in episode.steps if s.actor == "expert"]
    # Exactly the accepted keys are recorded, in order: d, q, q, then e at each later turn.
    later = turn - 5
    assert expert_keys == [(1, -1.0), (2, 1.0), (2, 1.0)] + [(2, -1.0)] * later
    events = teleop_events(result["recording"])
    turns = [e for e in events if e["event"] == "turn"]
    steps = [e["step"] for e in turns]
    assert [i for i, a in enumerate(actors) if a == "E"] == steps
    assert steps[0] == 6 and steps[2] == steps[1] + 1  # the two take-over steps are consecutive
    (declined,) = [e for e in events if e["event"] == "declined"]
    assert declined["step"] == steps[2] + 1 and actors[declined["step"]] == "P"  # the handed-back step: the policy's
    if later:  # then N policy steps (the declined one first), then the person's scheduled turn
        assert steps[3] == declined["step"] + 6
    ignored = [e for e in events if e["event"] == "ignored_key"]
    assert [(e["key"], e["why"]) for e in ignored] == [
        ("w", "not the person's turn"), ("a", "not the person's turn"), ("q", "not the person's turn"),
        ("s", ignored[3]["why"]),
    ] and ignored[3]["why"] in ("turn already answered", "not the person's turn")
    assert [e["on"] for e in events if e["event"] == "take_over"] == [True, False]
    _, (row,) = ingest(tmp_path, result["recording"])
    assert row["expert_steps"] == len(turns) == 3 + later and row["length"] == 24


def test_a_browser_that_disconnects_leaves_an_abandoned_episode(chromium, tmp_path):
    from browser import browser_page

    # N=8 at 0.3 s a step: the first turn comes after 2.4 s; the page goes silent for 1 s.
    cfg = _config(tmp_path, n=8, max_steps=20, policy_step_s=0.3, disconnect_s=1.0)
    with serving(cfg) as server:
        with browser_page(chromium, server.url) as run:
            login(run.page, server.url, "dave")
            assert wait_turn(run.page, 1) == "running"
        # the context is closed: dave's browser is gone at his turn.
        # erin watches (polls) until her episode is under way, then goes silent while the policy acts.
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
        opener.open(server.url + "?operator=erin", timeout=10).read()
        version = None
        while True:
            q = "" if version is None else f"?since={version}"
            view = json.loads(opener.open(server.url + "api/state" + q, timeout=10).read())
            version = view["version"]
            if view["episode"] is not None:
                assert view["turn"] == "policy"
                break
        assert server.wait_ended(2, timeout=30)
        sessions = {s.operator: s for s in server.sessions.values()}
    (dave,), (erin,) = sessions["dave"].results, sessions["erin"].results
    assert sessions["dave"].status == sessions["erin"].status == "abandoned"
    assert (dave["reason"], dave["steps"], dave["expert_steps"]) == ("abandoned", 8, 0)  # gone at step 8, his turn
    assert erin["reason"] == "abandoned" and 1 <= erin["steps"] < 8 and erin["expert_steps"] == 0
    for r in (dave, erin):
        (gone,) = [e for e in teleop_events(r["recording"]) if e["event"] == "disconnected"]
        assert gone["silent_s"] > cfg.disconnect_s and gone["step"] == r["steps"]
    root, rows = ingest(tmp_path, dave["recording"], erin["recording"])
    got = {r["operator_id"]: (r["end_reason"], r["length"], r["success"]) for r in rows}
    assert got == {"dave": ("abandoned", 8, False), "erin": ("abandoned", erin["steps"], False)}


def test_the_command_records_and_uploads_to_collabd(chromium, tmp_path):
    """`collab teleop ... --upload`: a real collabd receives the finished recording."""
    from playwright.sync_api import expect

    from browser import browser_page
    from collab.service import Daemon

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "python"), os.environ.get("PYTHONPATH", "")]),
           "MUJOCO_GL": "egl"}
    with Daemon(tmp_path / "svc") as daemon:
        cmd = [sys.executable, "-m", "collab", "teleop", "--tasks", "reach-v3", "--operator", "frank", "--round", "3",
               "--n", "4", "--max-steps", "10", "--port", "0", "--policy-step-s", "0", "--out", str(tmp_path / "rec"),
               "--upload", daemon.url, "--dataset", "teleop", "--exit-after", "1"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**env, "COLLABD_TOKEN": daemon.tokens["ingest"]})
        try:
            first = proc.stdout.readline()
            m = re.search(r"(http://127\.0\.0\.1:\d+/)", first)
            assert m, first + proc.stderr.read()
            with browser_page(chromium, m.group(1)) as run:
                for turn in (1, 2):
                    assert wait_turn(run.page, turn) == "running"
                    press(run.page, "w")
                expect(run.page.locator("#results li")).to_contain_text("uploaded")
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, err
        assert "frank: reach-v3" in out and "2 by the person" in out and ", uploaded" in out, out
        (path,) = (tmp_path / "rec").glob("*.mcap")
        rows = collab_data_json("episodes", daemon.dir / "datasets" / "teleop")
    (row,) = rows
    assert (row["operator_id"], row["expert_kind"], row["expert_steps"], row["length"]) == ("frank", "web", 2, 10)
    assert row["recording_uid"] == read_recording(path).recording_uid
    assert episode_extra(daemon.dir / "datasets" / "teleop")[row["episode_uid"]]["round"] == 3
