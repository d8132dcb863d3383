"""Registry artifacts on S3 (moto's server on loopback, the fixtures of test_s3.py): `registry
register --artifacts s3://...` uploads the checkpoint's files and, last, its manifest; a registry
folder that lost its artifacts (another machine sharing the database) gets them back from S3 on
`registry fetch`, byte for byte; a flipped byte in the bucket is refused with the object named."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

from test_s3 import bucket, s3_endpoint  # noqa: F401

WEIGHTS = b"\x00\x01registry artifacts on s3" * 1000


def checkpoint(d: Path) -> Path:
    """A checkpoint folder in `collab train`'s layout (what the registry reads)."""
    d.mkdir(parents=True)
    (d / "model.safetensors").write_bytes(WEIGHTS)
    (d / "model.sha256").write_text(f"{hashlib.sha256(WEIGHTS).hexdigest()}  model.safetensors\n")
    (d / "config.json").write_text(json.dumps({"policy": "vla-flow", "format": "collab.vla.v1"}))
    (d / "normalization.json").write_text("{}")
    (d / "lineage.json").write_text(json.dumps({
        "format": "collab.lineage.v1", "model": "vla-flow", "steps": 10, "parent": None,
        "dataset": {"dir": "/nonexistent/ds", "version": 1, "commit": {"sha256": "00"}},
        "config": {"steps": 10}, "loss_curve": [{"step": 10, "loss": 0.5}],
    }))
    return d


def test_fetch_restores_artifacts_from_s3_and_refuses_a_flipped_byte(bucket, tmp_path):  # noqa: F811
    reg = tmp_path / "registry"
    arts = bucket.url("team/registry")
    common = ("--registry", reg, "--artifacts", arts)
    v = bucket.json("m1", "registry", "register", "m", "--checkpoint", checkpoint(tmp_path / "ckpt"), *common)
    sha = v["artifact_sha256"]
    keys = bucket.keys("team/registry/")
    files = {"config.json", "lineage.json", "model.safetensors", "model.sha256", "normalization.json"}
    assert set(keys) == {f"team/registry/artifacts/{sha}/{f}" for f in files} | {
        f"team/registry/artifacts/{sha}.manifest.json"
    }
    manifest = json.loads(keys[f"team/registry/artifacts/{sha}.manifest.json"])
    assert manifest["sha256"] == sha and {f["path"] for f in manifest["files"]} == files

    # The registry folder loses its artifacts (a second machine with the same database).
    shutil.rmtree(reg / "artifacts")
    got = bucket.json("m2", "registry", "fetch", "m@1", "--to", tmp_path / "out", *common)
    assert (tmp_path / "out" / "model.safetensors").read_bytes() == WEIGHTS
    assert got["sha256"] == v["weights_sha256"] == hashlib.sha256(WEIGHTS).hexdigest()
    restored = next((reg / "artifacts").rglob("model.safetensors"))
    assert hashlib.sha256(restored.read_bytes()).hexdigest() == v["weights_sha256"]

    # Without --artifacts the lost folder is damage; with it, damage in the bucket is refused.
    shutil.rmtree(reg / "artifacts")
    plain = bucket.run("m3", "registry", "resolve", "m@1", "--registry", reg, check=False)
    assert plain.returncode != 0 and "is damaged" in plain.stderr
    key = f"team/registry/artifacts/{sha}/model.safetensors"
    flipped = bytes([WEIGHTS[0] ^ 1]) + WEIGHTS[1:]
    bucket.client.put_object(Bucket=bucket.name, Key=key, Body=flipped)
    bad = bucket.run("m3", "registry", "fetch", "m@1", "--to", tmp_path / "out2", *common, check=False)
    assert bad.returncode != 0
    assert f"{arts}/artifacts/{sha}/model.safetensors" in bad.stderr, bad.stderr
    assert "sha256" in bad.stderr
    assert not (tmp_path / "out2").exists()
    assert not list((reg / "artifacts").rglob("model.safetensors"))
