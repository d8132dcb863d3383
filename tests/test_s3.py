"""Datasets on S3: the versions suite against a real S3-compatible server (moto's, started here on
loopback). Each "machine" is its own mirror cache (COLLAB_CACHE), so two writers share nothing but
the bucket, as two hosts would. Every version checked out from S3 loads with LeRobotDataset;
kills at every point of the remote commit protocol leave a dataset that a machine which never
saw the writer reads whole; a lost race on the remote restages; copies are lossless; damage in
the bucket is refused with the object named."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from conftest import COLLAB_DATA, tree_digest
from test_versions import assert_holds, record

moto = pytest.importorskip(
    "moto", reason="moto[server] is not installed (scripts/setup.sh installs it): the S3 tests need its local S3 server"
)
boto3 = pytest.importorskip("boto3", reason="boto3 (moto's dependency) is not installed")

# The kill points of an append to a remote dataset, in protocol order (curate/src/versions/fault.rs).
POINTS = [
    "stage", "before-commit", "remote-staged", "after-commit", "mid-publish", "after-publish",
    "before-checkpoint", "remote-mid-publish",
]
COMMITTED_FROM = POINTS.index("after-commit")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3_endpoint(tmp_path_factory):
    port = _free_port()
    # Its request log goes to a file: a pipe nobody reads fills up and stalls the server.
    log = tmp_path_factory.mktemp("moto") / "moto.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)], stdout=out, stderr=out
        )
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"moto's S3 server did not start: {log.read_text(errors='replace')[-2000:]}")
            time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    proc.terminate()
    proc.wait(timeout=20)


class Bucket:
    """One fresh bucket on the test's S3 server, and `collab-data` run as different machines."""

    def __init__(self, endpoint: str, tmp: Path):
        self.endpoint = endpoint
        self.name = f"t-{uuid.uuid4().hex[:16]}"
        self.tmp = tmp
        self.creds = {
            "AWS_ENDPOINT_URL": endpoint, "AWS_ALLOW_HTTP": "true", "AWS_ACCESS_KEY_ID": "testing",
            "AWS_SECRET_ACCESS_KEY": "testing", "AWS_REGION": "us-east-1",
        }
        self.client = boto3.client(
            "s3", endpoint_url=endpoint, aws_access_key_id="testing", aws_secret_access_key="testing",
            region_name="us-east-1",
        )
        self.client.create_bucket(Bucket=self.name)

    def url(self, prefix: str) -> str:
        return f"s3://{self.name}/{prefix}"

    def env(self, machine: str, **extra: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if k != "COLLAB_FAULT" and not k.startswith("AWS_")}
        env.update(self.creds, COLLAB_CACHE=str(self.tmp / "machines" / machine), **extra)
        return env

    def run(self, machine: str, *args, check: bool = True, **extra: str) -> subprocess.CompletedProcess:
        proc = subprocess.run(
            [str(COLLAB_DATA), *map(str, args)], capture_output=True, text=True, env=self.env(machine, **extra)
        )
        if check and proc.returncode != 0:
            what = " ".join(map(str, args))
            raise AssertionError(f"collab-data {what} ({machine}) failed ({proc.returncode}):\n{proc.stderr}")
        return proc

    def json(self, machine: str, *args, **extra: str):
        return json.loads(self.run(machine, *args, "--json", **extra).stdout)

    def ingest(self, machine: str, prefix: str, *recordings: Path, check=True, **extra: str):
        return self.run(machine, "ingest", *recordings, "--dataset", self.url(prefix), "--quiet", "--no-quarantine",
                        check=check, **extra)

    def keys(self, prefix: str) -> dict[str, bytes]:
        out = {}
        for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.name, Prefix=prefix):
            for o in page.get("Contents", []):
                out[o["Key"]] = self.client.get_object(Bucket=self.name, Key=o["Key"])["Body"].read()
        return out

    def checkout(self, machine: str, ref: str, out: Path) -> dict:
        return self.json(machine, "checkout", ref, "--out", out)


@pytest.fixture
def bucket(s3_endpoint, tmp_path) -> Bucket:
    return Bucket(s3_endpoint, tmp_path)


def test_exactly_once_across_machines_and_every_version_checks_out_from_s3(bucket, tmp_path, rng):
    a = record(tmp_path / "a.mcap", rng, [5, 3], "rec-a")
    b = record(tmp_path / "b.mcap", rng, [4], "rec-b")
    c = record(tmp_path / "c.mcap", rng, [2, 6], "rec-c")
    bucket.ingest("m1", "ds", tmp_path / "a.mcap")
    bucket.ingest("m1", "ds", tmp_path / "b.mcap")
    # A second machine: its mirror starts empty, and it re-sends what the first committed.
    bucket.ingest("m2", "ds", tmp_path / "c.mcap")
    again = bucket.json("m2", "ingest", tmp_path / "b.mcap", tmp_path / "a.mcap", "--dataset", bucket.url("ds"))
    assert (again["version"], again["episodes_added"], len(again["skipped"])) == (None, 0, 3)

    log = bucket.json("m3", "log", bucket.url("ds"))
    assert [v["version"] for v in log] == [3, 2, 1, 0]
    assert [v["episodes_added"] for v in log] == [2, 1, 2, 0]

    for version, want in [(1, a), (2, a + b), (3, a + b + c)]:
        out = tmp_path / f"at-{version}"
        # Each version from a machine that never saw a writer.
        report = bucket.checkout(f"reader-{version}", f"{bucket.url('ds')}@{version}", out)
        assert report["version"] == version
        assert_holds(out, want)
    assert bucket.json("m4", "verify", bucket.url("ds"))["problems"] == []
    info = bucket.json("m4", "info", bucket.url("ds") + "@HEAD~1")
    assert (info["version"], info["total_episodes"]) == (2, 3)
    # Nothing left in the remote staging, and no tree or link (objects only).
    keys = bucket.keys("ds/")
    assert not [k for k in keys if k.startswith("ds/_collab/staging/")]
    assert not [k for k in keys if k.startswith("ds/_collab/trees/")]
    assert {k.split("/")[1] for k in keys} == {"_collab", "data", "meta"}


def test_a_lost_race_on_s3_restages_on_the_winners_version(bucket, tmp_path, rng):
    a = record(tmp_path / "a.mcap", rng, [3], "rec-a")
    b = record(tmp_path / "b.mcap", rng, [4, 2], "rec-b")
    c = record(tmp_path / "c.mcap", rng, [5], "rec-c")
    bucket.ingest("m0", "ds", tmp_path / "a.mcap")
    release = tmp_path / "release"
    # Writer 1 stages on version 1 and uploads its staging, then waits at the remote commit...
    slow = subprocess.Popen(
        [str(COLLAB_DATA), "ingest", tmp_path / "b.mcap", "--dataset", bucket.url("ds"), "--no-quarantine", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=bucket.env("m1", COLLAB_FAULT=f"remote-staged=wait:{release}"),
    )
    reached = release.with_suffix(".reached")
    deadline = time.monotonic() + 60
    while not reached.exists():
        assert slow.poll() is None, slow.communicate()
        assert time.monotonic() < deadline, "writer 1 never reached the remote commit"
        time.sleep(0.02)
    staged = [k for k in bucket.keys("ds/_collab/staging/")]
    assert staged, "writer 1's files are in the remote staging before it commits"
    # ...while writer 2, on another machine, wins version 2.
    bucket.ingest("m2", "ds", tmp_path / "c.mcap")
    release.touch()
    out, err = slow.communicate(timeout=120)
    assert slow.returncode == 0, err
    report = json.loads(out)
    assert report["attempts"] == 2, report  # lost version 2, staged again, won version 3
    assert [c["version"] for c in report["commits"]] == [3]

    log = bucket.json("m3", "log", bucket.url("ds"))
    assert [(v["version"], v["episodes_added"]) for v in log] == [(3, 2), (2, 1), (1, 1), (0, 0)]
    bucket.checkout("m3", bucket.url("ds"), tmp_path / "head")
    assert_holds(tmp_path / "head", a + c + b)
    # The loser's upload is gone from the staging; the winner's too.
    assert not bucket.keys("ds/_collab/staging/")


@pytest.mark.parametrize("point", POINTS)
def test_a_kill_at_any_point_on_s3_leaves_a_dataset_another_machine_reads_whole(point, bucket, tmp_path, rng):
    a = record(tmp_path / "a.mcap", rng, [4, 2], "rec-a")
    b = record(tmp_path / "b.mcap", rng, [3, 5], "rec-b")
    bucket.ingest("writer", "ds", tmp_path / "a.mcap")
    # A checkpoint is due at version 2 with an interval of 2 (so `before-checkpoint` fires).
    proc = bucket.ingest("writer", "ds", tmp_path / "b.mcap", check=False,
                         COLLAB_FAULT=point, COLLAB_CHECKPOINT_INTERVAL="2")
    assert proc.returncode < 0, f"{point}: expected an abort, got {proc.returncode}: {proc.stderr}"
    committed = POINTS.index(point) >= COMMITTED_FROM

    # A machine that never saw the writer reads HEAD whole: the old version, or the new one
    # (from the remote staging when the writer died before moving its files into place).
    bucket.checkout("reader", bucket.url("ds"), tmp_path / "seen")
    assert_holds(tmp_path / "seen", a + b if committed else a)
    assert bucket.json("verifier", "verify", bucket.url("ds"))["problems"] == []

    # The writer runs again: each episode exactly once, the remote finished.
    bucket.ingest("writer", "ds", tmp_path / "b.mcap", COLLAB_CHECKPOINT_INTERVAL="2")
    log = bucket.json("later", "log", bucket.url("ds"))
    assert log[0]["version"] == 2 and log[0]["total_episodes"] == 4
    bucket.checkout("later", bucket.url("ds"), tmp_path / "after")
    assert_holds(tmp_path / "after", a + b)
    keys = bucket.keys("ds/")
    for f in ("data/chunk-000/file-001.parquet", "meta/episodes/chunk-000/file-001.parquet"):
        assert f"ds/{f}" in keys, f"{f} is in place on the remote after the rerun"
    commits = [k for k in keys if re.fullmatch(r"ds/_collab/log/\d{20}\.json", k)]
    committed_staging = {json.loads(keys[k]).get("staging") for k in commits}
    assert not [k for k in keys if any(s and k.startswith(f"ds/{s}/") for s in committed_staging)]


def test_copy_to_s3_and_back_keeps_every_version_and_its_hashes(bucket, tmp_path, rng):
    local = tmp_path / "local"
    recs = [record(tmp_path / f"{n}.mcap", rng, [3, 2], f"rec-{n}") for n in "abc"]
    env = {k: v for k, v in os.environ.items() if k != "COLLAB_FAULT"}
    env["COLLAB_CHECKPOINT_INTERVAL"] = "2"
    for n in "abc":
        subprocess.run([str(COLLAB_DATA), "ingest", tmp_path / f"{n}.mcap", "--dataset", local, "--quiet"],
                       check=True, env=env)
    # A compaction, so a retired file (still named by versions 1-3) comes along too.
    subprocess.run([str(COLLAB_DATA), "compact", local, "--json"], check=True, env=env, capture_output=True)

    up = bucket.json("m1", "copy", local, bucket.url("copied"))
    assert up["head"] == 4 and up["verified"] == up["files"] + up["log_objects"]
    assert bucket.json("m2", "verify", bucket.url("copied"))["problems"] == []
    back = tmp_path / "back"
    down = bucket.json("m3", "copy", bucket.url("copied"), back)
    assert down["head"] == 4
    assert json.loads(subprocess.run([str(COLLAB_DATA), "verify", back, "--json"], check=True,
                                     capture_output=True, text=True).stdout)["problems"] == []

    def durable(root: Path) -> dict[str, str]:
        store = Path(str(root) + ".collab")
        return {k: v for k, v in tree_digest(store).items()
                if k.startswith(("data/", "meta/episodes/", "_collab/log/0"))}

    # Same commits byte for byte, same files (content hashes) on both ends.
    assert durable(back) == durable(local)
    assert len([k for k in durable(local) if k.startswith("data/")]) >= 4
    expected = [(1, recs[0]), (3, recs[0] + recs[1] + recs[2]), (4, recs[0] + recs[1] + recs[2])]
    for version, want in expected:
        out = tmp_path / f"back-{version}"
        subprocess.run([str(COLLAB_DATA), "checkout", f"{back}@{version}", "--out", out], check=True,
                       capture_output=True)
        assert_holds(out, want)
    # A copy never merges histories.
    again = bucket.run("m1", "copy", local, bucket.url("copied"), check=False)
    assert again.returncode == 2 and "already holds a dataset" in again.stderr


def _object(bucket: Bucket, rel: str) -> str:
    return f"ds/{rel}"


@pytest.mark.parametrize("damage", ["flipped", "truncated", "deleted"])
def test_damage_in_the_bucket_is_refused_with_the_object_named(damage, bucket, tmp_path, rng):
    record(tmp_path / "a.mcap", rng, [3, 2], "rec-a")
    bucket.ingest("writer", "ds", tmp_path / "a.mcap")
    key = _object(bucket, "data/chunk-000/file-000.parquet")
    body = bucket.client.get_object(Bucket=bucket.name, Key=key)["Body"].read()
    if damage == "flipped":
        mid = len(body) // 2
        bucket.client.put_object(Bucket=bucket.name, Key=key, Body=body[:mid] + bytes([body[mid] ^ 1]) + body[mid + 1:])
    elif damage == "truncated":
        bucket.client.put_object(Bucket=bucket.name, Key=key, Body=body[: len(body) // 3])
    else:
        bucket.client.delete_object(Bucket=bucket.name, Key=key)
    proc = bucket.run("reader", "checkout", bucket.url("ds"), "--out", tmp_path / "out", check=False)
    assert proc.returncode == 2, proc.stderr
    assert f"s3://{bucket.name}/{key}" in proc.stderr
    assert ("missing from the store" if damage == "deleted" else "BLAKE3") in proc.stderr
    # Nothing damaged was kept in the reader's mirror, and the output was not made.
    mirror = tmp_path / "machines" / "reader" / "s3" / bucket.name / "ds.collab"
    assert not (mirror / "data" / "chunk-000" / "file-000.parquet").exists()
    assert not (tmp_path / "out").exists()
    # The writer's own mirror still holds the good copy: `copy` it elsewhere restores the data.
    assert bucket.json("writer2", "log", bucket.url("ds"))[0]["version"] == 1


def test_a_stray_object_in_the_bucket_is_ignored(bucket, tmp_path, rng):
    a = record(tmp_path / "a.mcap", rng, [3], "rec-a")
    bucket.ingest("writer", "ds", tmp_path / "a.mcap")
    bucket.client.put_object(Bucket=bucket.name, Key="ds/data/chunk-000/file-999.parquet", Body=b"not parquet")
    bucket.client.put_object(Bucket=bucket.name, Key="ds/notes.txt", Body=b"hello")
    bucket.checkout("reader", bucket.url("ds"), tmp_path / "out")
    assert_holds(tmp_path / "out", a)
    assert bucket.json("reader2", "verify", bucket.url("ds"))["problems"] == []


def test_bad_s3_references_say_what_is_wrong(bucket, tmp_path):
    cases = {
        "s3://Bad_Bucket/ds": "bucket must be",
        f"s3://{bucket.name}": "name the dataset",
        f"s3://{bucket.name}/nothing-here": "no dataset at",
    }
    for ref, says in cases.items():
        proc = bucket.run("m", "info", ref, check=False)
        assert proc.returncode == 2 and says in proc.stderr, (ref, proc.stderr)
    # A store without the bucket: the error names the object the commit was for.
    proc = bucket.run("m", "ingest", tmp_path / "none.mcap", "--dataset", "s3://no-such-bucket-x/ds", check=False)
    assert proc.returncode == 2


def test_python_readers_take_s3_references(bucket, tmp_path, rng, monkeypatch):
    from collab import _core

    a = record(tmp_path / "a.mcap", rng, [3, 2], "rec-a")
    record(tmp_path / "b.mcap", rng, [4], "rec-b")
    bucket.ingest("writer", "ds", tmp_path / "a.mcap")
    bucket.ingest("writer", "ds", tmp_path / "b.mcap")
    for k, v in bucket.env("python").items():
        monkeypatch.setenv(k, v)
    info = _core.dataset_info(bucket.url("ds") + "@1")
    assert (info["total_episodes"], info["total_frames"]) == (2, 5)
    loader = _core.FrameLoader(bucket.url("ds") + "@1", cameras=[])
    assert (len(loader), loader.version) == (5, 1)
    batch = loader.batch([0, 4])
    states = [s for _, s, _ in a]
    assert batch["observation.state"].tolist() == [states[0][0].tolist(), states[1][1].tolist()]
    with pytest.raises(_core.DatasetError, match="no dataset at") as e:
        _core.dataset_info(f"s3://{bucket.name}/nothing")
    assert e.value.kind == "not_found"


def test_collabd_keeps_its_datasets_on_s3(bucket, tmp_path, rng):
    """`[storage] datasets = "s3://…"`: uploads commit to the bucket (a machine that never saw the
    service reads them), a re-sent upload adds nothing, and the dataset routes read the remote."""
    from collab.service import Daemon

    a = record(tmp_path / "a.mcap", rng, [4, 2], "rec-a")
    b = record(tmp_path / "b.mcap", rng, [3], "rec-b")
    env = bucket.env("collabd")
    storage = f'[storage]\ndatasets = "{bucket.url("fleet")}"\n'
    with Daemon(tmp_path / "svc", models_toml=storage, env=env) as d:
        c = d.client("ingest")
        assert c.upload("mt10", tmp_path / "a.mcap")["status"] == "ingested"
        # Another writer (the CLI on another machine) commits to the same remote dataset...
        bucket.ingest("laptop", "fleet/mt10", tmp_path / "b.mcap")
        # ...and the service's routes see it (its mirror is pulled first).
        info = d.client("read").dataset("mt10")
        assert (info["version"], info["total_episodes"]) == (2, 3)
        assert c.upload("mt10", tmp_path / "a.mcap")["replayed"] is True
    log = bucket.json("reader", "log", bucket.url("fleet/mt10"))
    assert [v["version"] for v in log] == [2, 1, 0]
    bucket.checkout("reader", bucket.url("fleet/mt10"), tmp_path / "out")
    assert_holds(tmp_path / "out", a + b)
    # The service's copies are only a mirror under its data_dir; nothing under datasets/.
    assert (tmp_path / "svc" / "cache" / "s3" / bucket.name / "fleet" / "mt10.collab").is_dir()
    assert not list((tmp_path / "svc" / "datasets").glob("mt10*"))


def test_collab_train_reads_a_pinned_s3_version_and_records_its_commit(bucket, tmp_path, rng):
    pytest.importorskip("torch")
    import hashlib

    record(tmp_path / "a.mcap", rng, [6, 5], "rec-a")
    record(tmp_path / "b.mcap", rng, [4], "rec-b")
    bucket.ingest("writer", "ds", tmp_path / "a.mcap")
    bucket.ingest("writer", "ds", tmp_path / "b.mcap")
    out = tmp_path / "run"
    tiny = ["--model-arg", "d_model=16", "encoder_widths=[8]", "encoder_pool=2", "encoder_out_dim=16", "head_hidden=16"]
    proc = subprocess.run(
        [sys.executable, "-m", "collab", "train", "--dataset", bucket.url("ds") + "@1", "--model", "vla-flow",
         "--steps", "3", "--batch", "4", "--out", str(out), "--seed", "1", "--no-progress", *tiny],
        capture_output=True, text=True, env=bucket.env("trainer"),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lineage = json.loads((out / "checkpoint" / "lineage.json").read_text())
    ds = lineage["dataset"]
    assert ds["version"] == 1 and ds["ref"].startswith(bucket.url("ds"))
    commit = bucket.client.get_object(Bucket=bucket.name, Key="ds/_collab/log/00000000000000000001.json")["Body"].read()
    assert ds["commit"]["sha256"] == hashlib.sha256(commit).hexdigest()
    assert (ds["dir"], ds["frames_total"]) == (bucket.url("ds"), 11)  # version 1's frames, not HEAD's 15
    # The registry's lineage reads the pinned version back from the bucket (another machine).
    reg = tmp_path / "registry"
    bucket.json("registrar", "registry", "--registry", reg, "register", "m", "--checkpoint", out / "checkpoint")
    lin = bucket.json("auditor", "registry", "--registry", reg, "lineage", "m@1")
    assert lin["dataset"]["unavailable"] is None, lin["dataset"]
    assert lin["dataset"]["commit_matches"] is True
    assert [e["recording_uid"] for e in lin["dataset"]["episodes"]] == ["rec-a", "rec-a"]
