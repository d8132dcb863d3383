"""The MetaWorld runtime's recordings go through collab-data into datasets LeRobot loads."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np

from collab.record import read_recording
from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner
from conftest import collab_data_json


def test_fixed_interval_session_ingests_with_the_runners_actor_record(tmp_path):
    cfg = RunConfig(env=EnvConfig(image_size=64), record=RecordConfig(out=str(tmp_path / "rec"), session="s"),
                    seed_set="eval-v1", tasks=["reach-v3", "push-v3"], episodes_per_task=2,
                    schedule="fixed-interval:4", policy="noisy-scripted", expert="scripted", max_steps=60)
    report = Runner(cfg).run()
    recorded = {ep.uid: [s.actor for s in ep.steps] for ep in read_recording(tmp_path / "rec" / "s.mcap").episodes}

    root = tmp_path / "ds"
    collab_data_json("ingest", tmp_path / "rec", "--dataset", root)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/runtime", root=root)
    actor = np.asarray(ds.hf_dataset["actor"]).reshape(-1)
    episode_index = np.asarray(ds.hf_dataset["episode_index"]).reshape(-1)
    by_uid = {r.episode_uid: r for r in report.results}
    episodes = collab_data_json("episodes", root)
    assert len(episodes) == len(report.results) == 4
    for ep in episodes:
        result = by_uid[ep["episode_uid"]]
        got = actor[episode_index == ep["episode_index"]].tolist()
        assert got == [1 if a == "expert" else 0 for a in recorded[ep["episode_uid"]]]
        assert got == [1 if k % 5 == 4 else 0 for k in range(result.steps)]  # PPPPE PPPPE ...
        assert sum(got) == result.expert_steps == result.steps // 5
        assert ep["success"] == result.success and ep["length"] == result.steps


KILLED_CHILD = r"""
import sys
from collab.runner import EnvConfig, RecordConfig, RunConfig, Runner
cfg = RunConfig(env=EnvConfig(image_size=64), record=RecordConfig(out=sys.argv[1], session="killed"),
                seed_set="train-v1", tasks=["reach-v3"], episodes_per_task=8, schedule="expert-only",
                policy=None, stop_on_success=False, max_steps=40)
Runner(cfg).run(on_result=lambda r: print("ended", r.episode_uid, flush=True))
"""


def test_killed_recorder_leaves_every_finished_episode_ingestible(tmp_path):
    out = tmp_path / "rec"
    child = subprocess.Popen([sys.executable, "-c", KILLED_CHILD, str(out)], stdout=subprocess.PIPE, text=True)
    ended = []
    for line in child.stdout:  # the child prints after each episode's chunk is flushed
        ended.append(line.split()[1])
        if len(ended) == 3:
            child.send_signal(signal.SIGKILL)
            break
    child.wait()
    assert child.returncode == -signal.SIGKILL

    root = tmp_path / "ds"
    report = collab_data_json("ingest", out / "killed.mcap", "--dataset", root)
    got = [e["episode_uid"] for e in collab_data_json("episodes", root)]
    assert got[:3] == ended  # every finished episode; the open one (if any) is reported, not ingested
    assert report["recordings"][0]["status"] in ("ingested", "truncated")
    assert all(e["length"] == 40 for e in collab_data_json("episodes", root))
