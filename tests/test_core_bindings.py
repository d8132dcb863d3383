"""collab._core, the pyo3 layer: results as dicts, each crate's errors as Python exceptions."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from collab import _core
from collab.record import CameraSpec, Recorder
from conftest import collab_data, synthetic_frames


def write(path, rng, steps=6):
    with Recorder(path) as rec:
        uid = rec.start_episode(task="reach-v3", instruction="reach the goal position", fps=80.0, state_dim=39,
                                action_dim=4, cameras=[CameraSpec("main", 64, 64, "png")], schedule="expert-only")
        for k, img in enumerate(synthetic_frames(rng, steps)):
            rec.step(rng.standard_normal(39).astype(np.float32), np.zeros(4, np.float32), actor="expert",
                     images={"main": img}, expert_kind="scripted", success=k == steps - 1)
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
    with pytest.raises(_core.IngestError, match="bad.mcap: not an MCAP file") as err:
        _core.read_recording(bad)
    e = err.value
    assert isinstance(e, _core.CollabError) and not isinstance(e, _core.DatasetError)
    assert (e.kind, e.file, e.channel, e.episode, e.step, e.field) == ("not_mcap", str(bad), None, None, None, None)
    assert e.kind in _core.INGEST_ERROR_KINDS


def test_ingest_error_names_kind_file_channel_episode_and_step(tmp_path, rng):
    path = tmp_path / "nan.mcap"
    with Recorder(path, validate=False) as rec:
        uid = rec.start_episode(task="reach-v3", instruction="reach the goal position", fps=80.0, state_dim=39,
                                action_dim=4, schedule="expert-only")
        for k in range(5):
            state = rng.standard_normal(39).astype(np.float32)
            if k == 3:
                state[5] = np.nan
            rec.step(state, np.zeros(4, np.float32), actor="expert", expert_kind="scripted", success=k == 4)
        rec.end_episode(success=True, reason="success")
    with pytest.raises(_core.IngestError, match=r"observation_state\[5\] is NaN") as err:
        _core.read_recording(path)
    e = err.value
    assert (e.kind, e.file, e.channel, e.episode, e.step) == ("non_finite", str(path), "/collab/step", uid, 3)
    assert e.field is None  # a dataset attribute: None on ingest errors
    # The attributes survive pickling (multiprocessing workers send errors to the parent).
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is _core.IngestError and (back.kind, back.step, str(back)) == ("non_finite", 3, str(e))


def test_exception_classes_module_hierarchy_and_reexports():
    import collab
    import collab.errors

    names = ["CollabError", "IngestError", "DatasetError", "NoSuchVersionError", "LostRaceError",
             "EpisodeConflictError"]
    for name in names:
        cls = getattr(_core, name)
        assert cls.__module__ == "collab._core" and cls.__qualname__ == name
        assert getattr(collab, name) is cls and getattr(collab.errors, name) is cls
        assert (cls.kind, cls.file, cls.channel, cls.episode, cls.step, cls.field) == (None,) * 6
    for sub in (_core.NoSuchVersionError, _core.LostRaceError, _core.EpisodeConflictError):
        assert issubclass(sub, _core.DatasetError) and not issubclass(sub, _core.IngestError)
    assert issubclass(_core.IngestError, _core.CollabError) and issubclass(_core.DatasetError, _core.CollabError)
    # The dataset error kinds callers must tell apart, and the class each raises as.
    assert _core.DATASET_ERROR_CLASSES == {
        "no_such_version": _core.NoSuchVersionError,
        "version_conflict": _core.LostRaceError,
        "too_many_retries": _core.LostRaceError,
        "episode_conflict": _core.EpisodeConflictError,
    }


def test_dataset_errors_carry_kind_and_file(tmp_path, rng):
    write(tmp_path / "a.mcap", rng)
    collab_data("ingest", tmp_path / "a.mcap", "--dataset", tmp_path / "ds")
    ds = tmp_path / "ds"
    # The same dataset references as collab-data: DIR, DIR@N, DIR@HEAD, DIR@HEAD~k, or version=N.
    for ref in (ds, f"{ds}@1", f"{ds}@HEAD", f"{ds}@head~0"):
        assert _core.dataset_info(ref)["total_frames"] == 6
    assert _core.dataset_info(ds, version=1)["total_frames"] == 6
    with pytest.raises(ValueError, match="already names a version"):
        _core.dataset_info(f"{ds}@1", version=1)
    with pytest.raises(_core.NoSuchVersionError, match="no version 7") as err:
        _core.dataset_info(f"{ds}@7")
    assert err.value.kind == "no_such_version"
    with pytest.raises(_core.NoSuchVersionError, match="no version 7") as err:
        _core.dataset_info(tmp_path / "ds", version=7)
    e = err.value
    assert isinstance(e, _core.DatasetError) and e.kind == "no_such_version"
    assert e.file is not None and e.file.endswith("ds") and (e.channel, e.step) == (None, None)
    plain = tmp_path / "plain" / "meta"
    plain.mkdir(parents=True)
    (plain / "info.json").write_text("{")
    with pytest.raises(_core.DatasetError, match="info.json: invalid JSON") as err:
        _core.dataset_info(tmp_path / "plain")
    e = err.value
    assert type(e) is _core.DatasetError and e.kind == "json" and e.file.endswith("info.json")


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
