"""Pipelines: a TOML of every stage's parameters, run over a session or a whole archive.

The names below are imported on first use (the batch runner's process pools are not what a
single ``kinlog run`` needs at start-up)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from kinlog.pipeline.batch import BatchSummary, find_sessions, run_batch
    from kinlog.pipeline.config import Pipeline, ReportOptions, default_pipeline, load_pipeline
    from kinlog.pipeline.runner import SessionRun, StageRun, run_session

def __getattr__(name: str) -> Any:
    module: Any
    if name in ("BatchSummary", "find_sessions", "run_batch"):
        from kinlog.pipeline import batch

        module = batch
    elif name in ("Pipeline", "ReportOptions", "default_pipeline", "load_pipeline"):
        from kinlog.pipeline import config

        module = config
    elif name in ("SessionRun", "StageRun", "run_session"):
        from kinlog.pipeline import runner

        module = runner
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(module, name)
    globals()[name] = value
    return value


__all__ = [
    "BatchSummary", "Pipeline", "ReportOptions", "SessionRun", "StageRun", "default_pipeline",
    "find_sessions", "load_pipeline", "run_batch", "run_session",
]
