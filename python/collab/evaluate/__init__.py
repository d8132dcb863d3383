"""``collab evaluate``: a policy's success on a seed set, alone or with the expert.

    collab evaluate --policy noisy-scripted --suite MT10 --seed-set eval-v1 \\
                    --episodes-per-task 10 --mode collab:4 --workers 2 --out results.json

Episodes run through the collaboration runner (`collab.runner.Runner`): ``--mode policy`` is
the `PolicyOnly` schedule, ``--mode collab:N`` is `FixedInterval(N)` with ``--expert``; at
most 500 steps, an episode ends at its first success. The result (`EvalReport`, JSON schema
in `collab.evaluate.report`) holds the per-episode outcomes (paired across evaluations by
task, variant and seed), per-task success with Wilson 95% intervals, the expert's share of
steps and the config; everything but its ``timing`` is identical on every run of the same
config. ``--out results.json`` also writes ``results.png`` (per-task bars with the intervals).

``--ray HOST:PORT`` runs the episodes on a Ray cluster instead of local workers
(`collab.ray.evaluate`): one Ray task per episode, each Ray worker process building its env
and policy once and reusing them, as a local worker does; the results are those of local
workers on the same seeds (everything but ``timing``, which records ``ray``). A worker that
dies mid-evaluation has its episode run again (Ray's ``max_retries``); the report has every
episode once. This machine must be a node of the cluster and the policy's files (``ckpt:DIR``)
at the same path on every node; ``--record`` is refused with ``--ray``. Without ``ray``
installed, or with no cluster at the address, it fails at once saying so.

Importing this package imports neither MuJoCo nor metaworld; `evaluate` needs ``collab[sim]``.
"""

from .config import EvalConfig, EvaluationError, parse_mode
from .stats import wilson_interval, z_value

_LAZY = {
    "evaluate": "core",
    "check_inputs": "core",
    "EvalReport": "report",
    "SCHEMA": "report",
    "chart_path": "report",
    "pair_episodes": "report",
    "summarize_episodes": "report",
    "CHECKPOINT_LOADERS": "policies",
    "ScriptedPolicy": "policies",
    "resolve_policy": "policies",
    "run_command": "command",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["EvalConfig", "EvaluationError", "parse_mode", "wilson_interval", "z_value", *_LAZY]
