"""`collab train` (collab.train) in process: real torch, a real small dataset (recorded by
the real recorder, ingested by the real collab-data binary), tiny models, 32x32 images,
tens of steps. The kill -9 / resume test runs the CLI as processes: tests/test_train_e2e.py."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")

from collab.cli import main, parse  # noqa: E402
from collab.train import TrainConfig, TrainError, parse_select  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
COLLAB_DATA = Path(os.environ.get("COLLAB_DATA_BIN", REPO_ROOT / "target" / "release" / "collab-data"))
SIZE, S, A = 32, 4, 4
HEADS = ["vla-discrete", "vla-continuous", "vla-flow"]
TINY = ["--model-arg", "d_model=32", "encoder_widths=[8,16]", "encoder_pool=2", "encoder_out_dim=32",
        "head_hidden=32"]


def record(path: Path, rng: np.random.Generator, episodes, uid: str) -> None:
    """Episodes of (task, length, success): the action is a fixed function of the state (and
    the image's brightness follows the state), so there is something to learn."""
    from collab.record import CameraSpec, Recorder

    w = rng.uniform(-0.8, 0.8, (A, S)).astype(np.float32)
    with Recorder(path, recording_uid=uid) as rec:
        for task, n, success in episodes:
            rec.start_episode(task=task, instruction=f"please {task}", fps=10.0, state_dim=S, action_dim=A,
                              source="test/train", cameras=[CameraSpec("main", SIZE, SIZE, "png")])
            for k in range(n):
                s = rng.uniform(-1, 1, S).astype(np.float32)
                img = np.full((SIZE, SIZE, 3), int(127 + 100 * s[0]), np.uint8)
                img[k % SIZE, :, 1] = 255
                actor = "expert" if k % 3 else "policy"
                rec.step(s, np.tanh(w @ s).astype(np.float32), actor=actor, images={"main": img},
                         success=success and k == n - 1, expert_kind="scripted" if actor == "expert" else "")
            rec.end_episode(success=success, reason="success" if success else "max_steps")


def ingest(root: Path, rec: Path) -> None:
    if not COLLAB_DATA.exists():
        pytest.fail(f"{COLLAB_DATA} is missing: run scripts/setup.sh (it builds the workspace)")
    p = subprocess.run([str(COLLAB_DATA), "ingest", str(rec), "--dataset", str(root), "--quiet",
                        "--no-quarantine"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Version 1: three episodes of two tasks; version 2 adds one more (the HEAD a run pins)."""
    tmp = tmp_path_factory.mktemp("train")
    rng = np.random.default_rng(5)
    root = tmp / "ds"
    record(tmp / "a.mcap", rng, [("reach-v3", 24, True), ("push-v3", 20, False), ("reach-v3", 16, True)], "a")
    ingest(root, tmp / "a.mcap")
    record(tmp / "b.mcap", rng, [("push-v3", 18, True)], "b")
    ingest(root, tmp / "b.mcap")
    return root


def args(dataset, out, model="vla-continuous", *extra, steps=30) -> list[str]:
    return ["train", "--dataset", str(dataset), "--model", model, "--steps", str(steps), "--batch", "16",
            "--out", str(out), "--lr", "3e-3", "--log-every", "5", "--checkpoint-every", "10", "--no-progress",
            "--chunk", "1" if model == "vla-discrete" else "4", *TINY, *extra]


def run_cli(argv, capsys) -> tuple[int, str, str]:
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def lineage(out: Path) -> dict:
    return json.loads((out / "checkpoint" / "lineage.json").read_text())


@pytest.fixture(scope="module")
def runs(dataset, tmp_path_factory) -> dict[str, Path]:
    """One 100-step run per head, expert frames only."""
    tmp = tmp_path_factory.mktemp("runs")
    out = {}
    for head in HEADS:
        out[head] = tmp / head
        assert main(args(dataset, out[head], head, "--select", "actor=expert", "--log-every", "10", steps=100)) == 0
    return out


def test_cli_flags_build_the_config():
    cmd, a = parse(["train", "--dataset", "d@3", "--model", "vla-flow", "--out", "o", "--select", "actor=expert",
                    "--select", "episode=0,2", "episode=5", "success=true", "--steps", "7"])
    cfg = a["train"]
    assert cmd == "train" and isinstance(cfg, TrainConfig)
    assert cfg.steps == 7 and cfg.threads == 1 and cfg.augment
    assert cfg.selection == {"actor": "expert", "episodes": [0, 2, 5], "success": True}
    with pytest.raises(SystemExit, match="2"):
        parse(["train", "--dataset", "d", "--out", "o"])  # neither --model nor --init


def test_select_parsing_names_the_bad_item():
    assert parse_select(["actor=policy", "task=reach-v3", "source=x"]) == {
        "actor": "policy", "task": "reach-v3", "source": "x"}
    for bad, msg in [(["robot=1"], "unknown key 'robot'"), (["actor"], "KEY=VALUE"),
                     (["actor=human"], "expert or policy"), (["success=maybe"], "true or false"),
                     (["actor=expert", "actor=policy"], "given twice"), (["episode=a"], "episode_index")]:
        with pytest.raises(TrainError, match=msg):
            parse_select(bad)


@pytest.mark.parametrize("head", HEADS)
def test_each_head_lowers_the_loss_and_its_checkpoint_acts(runs, head):
    from collab.policies.vla import load_policy
    from collab.types import Observation

    curve = lineage(runs[head])["loss_curve"]
    assert [p["step"] for p in curve] == list(range(10, 101, 10))
    losses = [p["loss"] for p in curve]
    assert np.isfinite(losses).all()
    # The flow loss keeps an irreducible part (the noise it is conditioned on): 15% is a clear drop.
    assert np.mean(losses[-3:]) < 0.85 * np.mean(losses[:3]), losses
    policy = load_policy(runs[head] / "checkpoint", state_dim=S, action_dim=A)
    assert policy.name.startswith(f"{head}@")
    policy.reset(seed=0, instruction="please reach-v3")
    rng = np.random.default_rng(0)
    for step in range(3):
        obs = Observation(state=rng.uniform(-1, 1, S), images={"main": np.zeros((SIZE, SIZE, 3), np.uint8)},
                          instruction="please reach-v3", task="reach-v3", step=step)
        act = np.asarray(policy.act(obs))
        assert act.shape == (A,) and np.isfinite(act).all()


def test_lineage_records_the_pinned_version_and_its_commit(runs, dataset):
    lin = lineage(runs["vla-continuous"])
    ds = lin["dataset"]
    assert ds["dir"] == str(dataset.absolute()) and ds["ref"] == str(dataset)
    assert ds["version"] == 2  # HEAD, resolved
    entry = dataset.parent / "ds.collab" / "_collab" / "log" / f"{2:020d}.json"
    assert ds["commit"]["sha256"] == hashlib.sha256(entry.read_bytes()).hexdigest()
    assert ds["commit"]["txn"] == json.loads(entry.read_text())["txn"]
    assert ds["tasks"] == ["please reach-v3", "please push-v3"]
    # Every third step is the policy's: 78 frames, 51 of them the expert's.
    assert ds["frames_total"] == 78 and ds["frames_selected"] == 51
    assert lin["selection"] == {"actor": "expert"}
    assert lin["parent"] is None
    assert lin["steps"] == 100 and lin["seed"] == 0 and lin["batch"] == 16
    assert lin["model"] == "vla-continuous" and lin["normalization"] == "zscore"
    assert lin["wall_time_s"] > 0 and lin["sessions"] == [0]
    assert set(lin["versions"]) >= {"torch", "collab", "python", "numpy"}
    assert lin["versions"]["torch"] == torch.__version__
    norm = json.loads((runs["vla-continuous"] / "checkpoint" / "normalization.json").read_text())
    from collab._core import FrameLoader

    stats = FrameLoader(f"{dataset}@2").stats()
    assert norm["stats"]["action"]["mean"] == pytest.approx(stats["action"]["mean"])
    disc = json.loads((runs["vla-discrete"] / "checkpoint" / "normalization.json").read_text())
    assert disc["mode"] == "minmax"


def test_progress_json_lines_parse(dataset, tmp_path, capsys):
    rc, out, err = run_cli(args(dataset, tmp_path / "r", "vla-flow", "--progress-json", steps=12), capsys)
    assert rc == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    assert [x["event"] for x in lines] == ["start", "progress", "progress", "progress", "done"]
    assert [x["step"] for x in lines[1:4]] == [5, 10, 12]
    for p in lines[1:4]:
        assert np.isfinite(p["loss"]) and p["samples_per_s"] > 0 and 0 <= p["data_wait_share"] <= 1
    assert lines[-1]["checkpoint"] == str((tmp_path / "r" / "checkpoint").resolve())
    assert "checkpoint:" in err


def test_a_stopped_run_resumes_to_the_same_weights(dataset, tmp_path, capsys):
    from safetensors.torch import load_file

    assert main(args(dataset, tmp_path / "full", "vla-flow", steps=25)) == 0
    assert main(args(dataset, tmp_path / "part", "vla-flow", steps=10)) == 0
    rc, out, _ = run_cli(args(dataset, tmp_path / "part", "vla-flow", steps=25), capsys)
    assert rc == 0 and "resumed at step 10" in out
    a = load_file(str(tmp_path / "full" / "checkpoint" / "model.safetensors"))
    b = load_file(str(tmp_path / "part" / "checkpoint" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    la, lb = lineage(tmp_path / "full"), lineage(tmp_path / "part")
    assert la["loss_curve"] == lb["loss_curve"] and lb["sessions"] == [0, 10]
    # A finished run rerun trains no more; another config in the same --out is refused.
    rc, out, _ = run_cli(args(dataset, tmp_path / "part", "vla-flow", steps=25), capsys)
    assert rc == 0 and "resumed at step 25" in out
    rc, _, err = run_cli(args(dataset, tmp_path / "part", "vla-flow", "--seed", "3", steps=25), capsys)
    assert rc == 2 and "another run" in err and "--seed" in err
    rc, _, err = run_cli(args(dataset, tmp_path / "part", "vla-flow", steps=20), capsys)
    assert rc == 2 and "beyond --steps 20" in err


def test_init_fine_tunes_and_records_its_parent(runs, dataset, tmp_path, capsys):
    parent = tmp_path / "parent"
    shutil.copytree(runs["vla-discrete"] / "checkpoint", parent)
    rc, _, err = run_cli(["train", "--dataset", f"{dataset}@1", "--init", str(parent), "--steps", "5", "--batch", "8",
                          "--out", str(tmp_path / "ft"), "--no-progress", "--log-every", "5"], capsys)
    assert rc == 0, err
    lin = lineage(tmp_path / "ft")
    sha = (parent / "model.sha256").read_text().split()[0]
    assert lin["parent"]["path"] == str(parent.resolve()) and lin["parent"]["sha256"] == sha
    assert lin["parent"]["steps"] == 100 and lin["model"] == "vla-discrete" and lin["dataset"]["version"] == 1
    rc, _, err = run_cli(["train", "--dataset", str(dataset), "--init", str(parent), "--model", "vla-flow",
                          "--out", str(tmp_path / "x"), "--no-progress"], capsys)
    assert rc == 2 and "is a vla-discrete" in err
    # Resuming (here: extending) the run after the parent folder was replaced is refused.
    shutil.rmtree(parent)
    shutil.copytree(tmp_path / "ft" / "checkpoint", parent)
    rc, _, err = run_cli(["train", "--dataset", f"{dataset}@1", "--init", str(parent), "--steps", "8", "--batch", "8",
                          "--out", str(tmp_path / "ft"), "--no-progress", "--log-every", "5"], capsys)
    assert rc == 2 and "changed since this run started" in err


def _bad(argv, capsys, *needles):
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2, (out, err)
    assert err.startswith("collab train: error:"), err
    for n in needles:
        assert n in err, err
    return err


def test_bad_input_each_a_clear_error(runs, dataset, tmp_path, capsys):
    from collab.policies.vla import build_model, make_config, save_checkpoint

    _bad(args(f"{dataset}@9", tmp_path / "a"), capsys, "no version 9", "the newest is 2")
    _bad(args(dataset, tmp_path / "b", "vla-continuous", "--select", "task=nope"), capsys,
         "--select task=nope", "no frame matches")
    _bad(args(tmp_path / "nothing", tmp_path / "c"), capsys, "no dataset here")
    good = runs["vla-continuous"] / "checkpoint"

    def init_args(ckpt):
        return ["train", "--dataset", str(dataset), "--init", str(ckpt), "--steps", "2", "--out",
                str(tmp_path / "i"), "--no-progress"]

    missing = tmp_path / "missing"
    shutil.copytree(good, missing)
    (missing / "normalization.json").unlink()
    _bad(init_args(missing), capsys, "--init", "missing normalization.json")
    altered = tmp_path / "altered"
    shutil.copytree(good, altered)
    data = bytearray((altered / "model.safetensors").read_bytes())
    data[-1] ^= 0xFF
    (altered / "model.safetensors").write_bytes(bytes(data))
    _bad(init_args(altered), capsys, "--init", "sha256", "corrupt or altered")
    other = make_config("continuous", tasks=["x"], state_dim=S, action_dim=3, image_size=SIZE, d_model=32,
                        encoder_widths=[8, 16], encoder_pool=2, encoder_out_dim=32, head_hidden=32, head_chunk=4)
    stats = {"action": {k: [0.0 if k in ("mean", "min") else 1.0] * 3 for k in ("mean", "std", "min", "max")},
             "observation.state": {k: [0.0 if k in ("mean", "min") else 1.0] * S
                                   for k in ("mean", "std", "min", "max")}}
    save_checkpoint(tmp_path / "sizes", build_model(other, stats), lineage={})
    _bad(init_args(tmp_path / "sizes"), capsys, "--init", "action size 3, expected 4")
    _bad(init_args(tmp_path / "nowhere"), capsys, "--init", "no such folder")
    assert not (tmp_path / "i" / "checkpoint").exists()


def test_actor_weights_draw_in_proportion_and_resume_the_same_draws(dataset, tmp_path, capsys):
    from collab.data.weights import actor_sample_weights
    from collab.train.loop import EpochSampler

    actors = np.array([0, 1, 1, 0, 1])
    only_expert = torch.from_numpy(actor_sample_weights(actors, {"expert": 1.0, "policy": 0.0}))
    s = EpochSampler(5, 0, weights=only_expert)
    drawn = np.concatenate([s.next_batch(4) for _ in range(10)])
    assert set(actors[drawn].tolist()) == {1}
    a = EpochSampler(5, 0, weights=only_expert)
    a.next_batch(7)
    b = EpochSampler(5, 0, weights=only_expert, **a.position)
    assert (a.next_batch(6) == b.next_batch(6)).all(), "a resumed sampler continues the same draws"

    rc, _, err = run_cli(args(dataset, tmp_path / "w", "vla-continuous", "--actor-weights", "expert=3", "policy=1",
                              steps=10), capsys)
    assert rc == 0, err
    assert lineage(tmp_path / "w")["actor_weights"] == {"expert": 3.0, "policy": 1.0}
    for bad, msg in ((["robot=2"], "expert=W or policy=W"), (["expert=-1"], "finite and >= 0"),
                     (["expert=x"], "not a number"), (["expert=0", "policy=0"], "every weight is 0")):
        with pytest.raises(SystemExit, match="2"):
            parse(args(dataset, tmp_path / "bad", "vla-continuous", "--actor-weights", *bad, steps=5))
        assert msg in capsys.readouterr().err, bad
