"""A recorder killed (SIGKILL) mid-session leaves a file whose finished episodes read back.

The child signals progress on its stdout (one line per finished episode, written after the
episode's chunk was flushed); the parent kills it on a given line. No sleeps.
(The Rust-ingest half of this check lives with the root package's tests.)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap_protobuf.decoder import DecoderFactory

from collab.record import read_recording
from collab.record import schema as S

RECORDER_CHILD = r"""
import sys
import numpy as np
from collab.envs import MetaWorldEnv, suite_for
from collab.experts import ScriptedExpert
from collab.record import CameraSpec, Recorder

path, k, chunk_size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
suite = suite_for("train-v1", "MT10")
expert = ScriptedExpert()
with MetaWorldEnv("reach-v3", image_size=64) as env, Recorder(path, chunk_size=chunk_size) as rec:
    for ep in range(k + 1):
        obs = env.reset(suite.variant("reach-v3", ep))
        uid = rec.start_episode(task="reach-v3", instruction=env.instruction, fps=env.fps, schedule="expert-only",
                                state_dim=39, action_dim=4, cameras=[CameraSpec("main", 64, 64, "png")])
        for t in range(40):
            a = expert.act(obs).action
            r = env.step(a)
            rec.step(obs.state, a, actor="expert", images=obs.images, reward=r.reward, success=r.success)
            obs = r.observation
        if ep < k:
            rec.end_episode(reason="max_steps")  # success: whether some step succeeded
            print("ended", uid, 40, flush=True)
        else:
            print("mid", uid, flush=True)
            sys.stdin.read()  # hold the open episode until killed
"""

RUNNER_CHILD = r"""
import sys
from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner

out = sys.argv[1]
cfg = RunConfig(env=EnvConfig(image_size=64), record=RecordConfig(out=out, session="killed"), seed_set="train-v1",
                tasks=["reach-v3", "push-v3"], episodes_per_task=6, schedule="expert-only", policy=None, workers=2)
Runner(cfg).run(on_result=lambda r: print("ended", r.episode_uid, r.steps, r.recording, flush=True))
print("finished", flush=True)
"""


def _read_with_mcap(path):
    """Every message up to the cut, decoded with the official reader + protobuf decoder."""
    msgs, cut = [], False
    factory = DecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        try:
            for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                dec = decoders.get(channel.id)
                if dec is None:
                    dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                msgs.append((channel.topic, message.log_time, dec(message.data)))
        except McapError:  # EndOfFile and friends: the cut
            cut = True
    return msgs, cut


def _complete_episodes(msgs):
    eps, open_ = {}, {}
    for topic, _, m in msgs:
        if topic == S.EPISODE_TOPIC:
            if m.WhichOneof("event") == "start":
                open_[m.episode_uid] = {"steps": 0, "images": 0}
            else:
                eps[m.episode_uid] = (open_.pop(m.episode_uid), m.end)
        elif topic == S.STEP_TOPIC:
            open_[m.episode_uid]["steps"] += 1
        elif topic.startswith("/camera/"):
            for v in open_.values():
                v["images"] += 1
    return eps, open_


def _spawn(code, args, env):
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group: we kill exactly it (and its workers)
    )


@pytest.mark.parametrize("chunk_size", [4 << 20, 8 << 10], ids=["default-chunks", "tiny-chunks"])
def test_killed_recorder_keeps_finished_episodes(tmp_path, subprocess_env, chunk_size):
    path = tmp_path / "killed.mcap"
    k = 3
    p = _spawn(RECORDER_CHILD, [str(path), str(k), str(chunk_size)], subprocess_env)
    ended, mid = [], None
    try:
        for line in p.stdout:
            word, uid, *rest = line.split()
            if word == "ended":
                ended.append((uid, int(rest[0])))
            elif word == "mid":
                mid = uid
                break
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        p.stdin.close()
        p.stdout.close()
        p.stderr.close()
    assert p.returncode == -signal.SIGKILL
    assert len(ended) == k and mid is not None

    msgs, cut = _read_with_mcap(path)
    eps, open_ = _complete_episodes(msgs)
    assert [u for u, _ in ended] == list(eps)
    for uid, n in ended:
        counts, end = eps[uid]
        assert counts == {"steps": n, "images": n} and end.steps == n
    assert mid not in eps
    # the start event's chunk is closed at the first step, so the cut file names the open episode
    if chunk_size == 4 << 20:
        assert open_[mid] == {"steps": 0, "images": 0}  # its steps were still in memory: only the start is left
    else:
        assert open_[mid]["steps"] > 0  # chunks of the open episode reached the disk: a cut episode
    assert cut  # no footer: the file ends at a cut

    rec = read_recording(path)
    assert rec.truncated
    assert [e.uid for e in rec.complete_episodes] == [u for u, _ in ended]
    assert [(e.uid, e.complete) for e in rec.episodes[k:]] == [(mid, False)]


def test_killed_parallel_run_keeps_finished_episodes(tmp_path, subprocess_env):
    """SIGKILL to a 2-worker run (the whole process group) after 3 finished episodes."""
    p = _spawn(RUNNER_CHILD, [str(tmp_path)], subprocess_env)
    ended = []
    try:
        for line in p.stdout:
            word, *rest = line.split()
            if word == "ended":
                ended.append((rest[0], int(rest[1]), rest[2]))
                if len(ended) == 3:
                    break
            elif word == "finished":
                break
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        err = p.stderr.read()
        for s in (p.stdin, p.stdout, p.stderr):
            s.close()
    assert len(ended) == 3, err
    files = sorted(tmp_path.glob("killed-w*.mcap"))
    assert files and {e[2] for e in ended} <= {str(f) for f in files}
    complete = {}
    for f in files:
        msgs, _ = _read_with_mcap(f)
        eps, _ = _complete_episodes(msgs)
        complete.update(eps)
        rec = read_recording(f)
        assert all(len(e.steps) == e.end.steps for e in rec.complete_episodes)
    for uid, steps, _ in ended:  # every episode reported finished is complete on disk
        counts, end = complete[uid]
        assert counts["steps"] == end.steps == steps
