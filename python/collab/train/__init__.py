"""``collab train``: a VLA policy trained on one pinned dataset version, resumable after kill -9.

    collab train --dataset data/mt10@3 --model vla-flow --steps 3000 --batch 64 \\
                 --select actor=expert --out runs/flow-1 [--init CKPT] [--progress-json]

- Data: `collab._core.FrameLoader` on the version (HEAD is resolved to its number and
  recorded), ``--select`` passed to it, history / chunk from the model config, the
  normalisation stats from the version's stats.json; the paper's augmentations; 1 torch
  thread by default.
- ``--out DIR`` holds ``train_state.pt`` (`collab.train.state`: weights, optimizer, RNG
  states, sampler position; replaced atomically every ``--checkpoint-every`` steps) and, at
  the end, ``checkpoint/`` (`collab.policies.vla.save_checkpoint`: the policy, with
  ``lineage.json``; ``collab evaluate --policy ckpt:DIR/checkpoint``), and ``.lock`` (flock:
  one trainer per folder). Rerunning the same command resumes from the state, on the
  dataset version the state recorded (a state of another config is refused).
- A tqdm bar on stderr; with ``--progress-json`` one JSON line per log interval on stdout
  (``{"event": "progress", "step", "loss", "samples_per_s", "data_wait_share", ...}``,
  framed by a ``start`` and a ``done`` line).

Importing this package imports neither torch nor the native core (`TrainConfig` is a plain
dataclass); `train` / `run_command` import them.
"""

from .config import MODELS, TrainConfig, TrainError, parse_select

_LAZY = {"train": "loop", "TrainResult": "loop", "EpochSampler": "loop", "run_command": "command"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["MODELS", "TrainConfig", "TrainError", "parse_select", *_LAZY]
