"""Collaboration runtime: run episodes (policy + expert on a schedule), in parallel, recorded.

The configs (`RunConfig`, `EnvConfig`, `RecordConfig`) import without MuJoCo or metaworld;
the runner itself (`Runner`, `run`, ...) is imported on first use and needs ``collab[sim]``.
"""

from .config import EnvConfig, RecordConfig, RunConfig

_CORE = (
    "EndEpisode",
    "EpisodeObserver",
    "EpisodeResult",
    "apply_policy_env",
    "policy_factory",
    "EpisodeWorker",
    "Runner",
    "RunReport",
    "TaskSummary",
    "format_table",
    "run",
    "summarize",
)


def __getattr__(name: str):
    if name in _CORE:
        from . import core

        value = getattr(core, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "EndEpisode",
    "EnvConfig",
    "EpisodeObserver",
    "apply_policy_env",
    "policy_factory",
    "EpisodeResult",
    "EpisodeWorker",
    "RecordConfig",
    "RunConfig",
    "RunReport",
    "Runner",
    "TaskSummary",
    "format_table",
    "run",
    "summarize",
]
