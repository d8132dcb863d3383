"""The `collab` CLI: flags generated from the dataclass configs, the README's commands, and
`collab inspect` through the validating Rust reader."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass

import numpy as np
import pytest

from collab import cli
from collab.dataclass_cli import add_dataclass_arguments, build, given, option
from collab.record import Recorder
from collab.record import read_recording as lenient_read
from collab.runner import EnvConfig, RecordConfig, RunConfig


def _config(argv: list[str]) -> RunConfig:
    cmd, a = cli.parse(argv)
    return a["config"]


def test_no_flags_give_the_dataclass_defaults():
    assert _config(["run"]) == RunConfig()
    assert _config(["collect"]) == RunConfig(seed_set="train-v1", schedule="expert-only", policy=None)
    _, a = cli.parse(["run"])
    assert a["output"] == cli.OutputOptions() and a["run"] == cli.RunOptions()


def test_readme_commands_parse_to_the_configs_they_promise():
    c = _config("collect --suite MT10 --episodes-per-task 5 --out recordings/".split())
    assert c == RunConfig(env=EnvConfig(suite="MT10"), record=RecordConfig(out="recordings/"), seed_set="train-v1",
                          episodes_per_task=5, schedule="expert-only", policy=None)
    r = _config("run --suite MT10 --policy noisy-scripted --expert scripted --n 4 --seed-set eval-v1 --out recordings/"
                .split())
    assert r == RunConfig(record=RecordConfig(out="recordings/"), seed_set="eval-v1", schedule="fixed-interval:4",
                          policy="noisy-scripted", expert="scripted")


def test_the_flags_the_scripts_and_tests_use_keep_working():
    # tests (test_runner.py), scripts/demo.sh and bench call these.
    cmd, a = cli.parse(["run", "--suite", "MT50", "--n", "2", "--tasks", "reach-v3", "push-v3", "--episodes-per-task",
                        "2", "--max-steps", "100", "--json", "--no-progress", "--no-images", "--workers", "3",
                        "--image-size", "32", "--image-format", "jpeg", "--state", "proprio", "--salt", "7",
                        "--session", "s", "--noise-std", "0.5", "--dropout", "0.25", "--expert-latency", "0.1"])
    c = a["config"]
    assert (cmd, a["output"]) == ("run", cli.OutputOptions(json=True, progress=False))
    assert c.env == EnvConfig(suite="MT50", image_size=32, state="proprio", render=False)
    assert c.record == RecordConfig(session="s", image_format="jpeg")
    assert (c.schedule, c.tasks, c.episodes_per_task, c.max_steps, c.workers, c.salt) == (
        "fixed-interval:2", ["reach-v3", "push-v3"], 2, 100, 3, 7)
    assert c.policy_kwargs == {"noise_std": 0.5, "dropout": 0.25} and c.expert_kwargs == {"latency_s": 0.1}
    # --schedule overrides --n
    assert _config(["run", "--n", "2", "--schedule", "policy-only"]).schedule == "policy-only"
    c = _config(["collect", "--tasks", "reach-v3", "--episodes-per-task", "1", "--out", "demos", "--no-images"])
    assert (c.tasks, c.episodes_per_task, c.record.out, c.env.render, c.schedule) == (
        ["reach-v3"], 1, "demos", False, "expert-only")


def _leaves(cls, prefix=()):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _leaves(hints[f.name], (*prefix, f.name))
        elif f.metadata.get("cli", True):
            yield (*prefix, f.name), f, hints[f.name]


def _other_value(flag: str, tp, default) -> tuple[list[str], object]:
    """Command-line words that set the field to a value other than its default, and that value."""
    union = typing.get_origin(tp) in (typing.Union, types.UnionType)
    t = [a for a in typing.get_args(tp) if a is not type(None)][0] if union else tp
    if t is bool:
        return ([f"--no-{flag[2:]}"] if default else [flag]), not default
    if typing.get_origin(t) is typing.Literal:
        v = next(x for x in typing.get_args(t) if x != default)
        return [flag, v], v
    if typing.get_origin(t) is list:
        return [flag, "reach-v3", "push-v3"], ["reach-v3", "push-v3"]
    if t is int:
        v = default - 1 if (default or 0) > 1 else (default or 0) + 3
        return [flag, str(v)], v
    if t is float:
        return [flag, "0.5"], 0.5
    return [flag, "something-else"], "something-else"


@pytest.mark.parametrize(
    ("path", "f", "tp"), list(_leaves(RunConfig)), ids=lambda x: ".".join(x) if isinstance(x, tuple) else ""
)
def test_every_config_field_is_a_flag_that_sets_exactly_that_field(path, f, tp):
    default = RunConfig()
    for p in path:
        default = getattr(default, p)
    flag = f"--{f.metadata.get('flag') or f.name.replace('_', '-')}"
    words, want = _other_value(flag, tp, default)
    assert want != default
    expect = RunConfig()
    if len(path) == 1:
        expect = dataclasses.replace(expect, **{path[0]: want})
    else:
        inner = dataclasses.replace(getattr(expect, path[0]), **{path[1]: want})
        expect = dataclasses.replace(expect, **{path[0]: inner})
    assert _config(["run", *words]) == expect


def test_help_shows_each_fields_help_and_default(capsys):
    with pytest.raises(SystemExit, match="0"):
        cli.main(["run", "--help"])
    out = capsys.readouterr().out
    assert "--episodes-per-task K" in out and "first K variants per task (default: all 50)" in out
    assert "--images, --no-images" in out and "--max-steps" in out and "(default: 500)" in out
    with pytest.raises(SystemExit, match="0"):
        cli.main(["collect", "--help"])
    out = capsys.readouterr().out
    assert "train-v1" in out and "--policy" not in out and "--schedule" not in out


def test_bad_values_are_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit, match="2"):
        cli.parse(["run", "--suite", "MT11"])
    assert "invalid choice: 'MT11'" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):
        cli.parse(["run", "--episodes-per-task", "many"])
    assert "invalid int value: 'many'" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):
        cli.parse(["collect", "--policy", "random"])  # collect has no policy
    assert "unrecognized arguments: --policy random" in capsys.readouterr().err


@dataclass
class _Inner:
    workers: int = option(1, "x")


@dataclass
class _Clashing:
    inner: _Inner = option(default_factory=_Inner)
    workers: int = option(2, "y")


@dataclass
class _Weird:
    table: dict[str, int] = option(default_factory=dict)


@dataclass
class _Fine:
    n: int = option(3, "n")
    name: str | None = option(None, "a name")


def test_the_generator_refuses_clashing_flags_and_unknown_types():
    import argparse

    with pytest.raises(ValueError, match="flag --workers of workers clashes with inner.workers"):
        add_dataclass_arguments(argparse.ArgumentParser(), _Clashing)
    with pytest.raises(TypeError, match="no command-line form for dict"):
        add_dataclass_arguments(argparse.ArgumentParser(), _Weird)
    ap = argparse.ArgumentParser()
    args = add_dataclass_arguments(ap, _Fine)
    assert build(_Fine, given(ap.parse_args([]), args)) == _Fine()
    assert build(_Fine, given(ap.parse_args(["--name", "z", "--n", "4"]), args)) == _Fine(n=4, name="z")


# ------------------------------------------------------------------------------ inspect
def _record(path, *, nan_at: int | None = None) -> str:
    rng = np.random.default_rng(0)
    with Recorder(path, validate=nan_at is None) as rec:
        uid = rec.start_episode(task="reach-v3", instruction="reach the goal position", fps=80.0, state_dim=39,
                                action_dim=4, schedule="expert-only")
        for k in range(4):
            state = rng.standard_normal(39)
            if k == nan_at:
                state[2] = np.nan
            rec.step(state, np.zeros(4), actor="expert", success=k == 3)
        rec.end_episode(success=True, reason="success")
    return uid


def test_inspect_uses_the_validating_reader(tmp_path, capsys):
    good, nan, junk = tmp_path / "good.mcap", tmp_path / "nan.mcap", tmp_path / "junk.mcap"
    uid = _record(good)
    nan_uid = _record(nan, nan_at=2)
    junk.write_bytes(b"\x89MCAP0\r\n and then nothing")
    # The lenient Python reader takes the NaN file; the validating Rust reader must not.
    assert len(lenient_read(nan).episodes) == 1
    assert cli.main(["inspect", str(good), str(nan), str(junk), "--json"]) == 1
    g, n, j = json.loads(capsys.readouterr().out)
    assert g["valid"] and g["error"] is None and g["truncated"] is None
    (e,) = g["episodes"]
    assert (e["uid"], e["steps"], e["expert_steps"], e["success"], e["schedule"]) == (uid, 4, 4, True, "expert-only")
    assert not n["valid"] and n["episodes"] == []
    assert {k: n["error"][k] for k in ("kind", "file", "channel", "episode", "step")} == {
        "kind": "non_finite", "file": str(nan), "channel": "/collab/step", "episode": nan_uid, "step": 2}
    assert not j["valid"] and j["error"]["kind"] in ("not_mcap", "corrupt", "truncated")
    assert cli.main(["inspect", str(good)]) == 0
    out = capsys.readouterr().out
    assert f"uid {read_uid(good)}" in out and "1 complete episodes" in out and "success" in out
    assert cli.main(["inspect", str(nan)]) == 1
    assert "REJECTED (non_finite)" in capsys.readouterr().out


def read_uid(path) -> str:
    from collab import _core

    return _core.read_recording(path)["recording_uid"]
