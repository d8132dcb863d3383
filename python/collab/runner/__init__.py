"""Collaboration runtime: run episodes (policy + expert on a schedule), in parallel, recorded."""

from .config import EnvConfig, RecordConfig, RunConfig
from .core import (
    EpisodeResult,
    EpisodeWorker,
    Runner,
    RunReport,
    TaskSummary,
    format_table,
    run,
    summarize,
)

__all__ = [
    "EnvConfig",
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
