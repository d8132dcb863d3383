"""collab._core, the pyo3 layer: results as dicts, each crate's errors as Python exceptions."""

from __future__ import annotations

import numpy as np
import pytest

from collab import _core
from collab.record import CameraSpec, Recorder
from conftest import collab_data, synthetic_frames


def write(path, rng, steps=6):
    with Recorder(path) as rec:
        uid = rec.start_episode(task="reach-v3", instruction="reach the goal position", fps=80.0, state_dim=39,
                                action_dim=4, cameras=[CameraSpec("main", 64, 64, "png")], schedule="expert-only")
        for img in synthetic_frames(rng, steps):
            rec.step(rng.standard_normal(39).astype(np.float32), np.zeros(4, np.float32), actor="expert",
                     images={"main": img}, expert_kind="scripted")
        rec.end_episode(success=True, reason="success")
    return uid


def test_read_recording_summary(tmp_path, rng):
    uid = write(tmp_path / "a.mcap", rng)
    summary = _core.read_recording(tmp_path / "a.mcap")
    assert summary["truncated"] is None
    [ep] = summary["episodes"]
    assert ep["uid"] == uid and ep["steps"] == 6 and ep["expert_steps"] == 6 and len(ep["content_hash"]) == 64


def test_rejected_recording_raises_ingest_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(_core.IngestError, match="bad.mcap") as err:
        _core.read_recording(bad)
    assert isinstance(err.value, _core.CollabError)


def test_dataset_info_and_validate(tmp_path, rng):
    write(tmp_path / "a.mcap", rng)
    collab_data("ingest", tmp_path / "a.mcap", "--dataset", tmp_path / "ds")
    info = _core.dataset_info(tmp_path / "ds")
    assert info["codebase_version"] == "v3.0" and info["total_frames"] == 6
    assert _core.validate_dataset(tmp_path / "ds") == []
    # A torn info.json in a versioned dataset is rebuilt from the commit log on open...
    (tmp_path / "ds" / "meta" / "info.json").write_text("{")
    assert _core.dataset_info(tmp_path / "ds")["total_frames"] == 6
    # ...but a folder with no log and a broken info.json is an error naming the file.
    plain = tmp_path / "plain" / "meta"
    plain.mkdir(parents=True)
    (plain / "info.json").write_text("{")
    with pytest.raises(_core.DatasetError, match="info.json"):
        _core.dataset_info(tmp_path / "plain")
    assert _core.validate_dataset(tmp_path / "plain")  # and validate reports it


def test_native_png_encoder_is_lossless_and_checks_its_input(rng):
    import cv2

    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    data = _core.encode_png(img.tobytes(), 64, 48)
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(decoded, img)
    with pytest.raises(ValueError, match="expected 12288"):
        _core.encode_png(img.tobytes(), 64, 64)
