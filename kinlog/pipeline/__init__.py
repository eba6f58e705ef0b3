"""Pipelines: a TOML of every stage's parameters, run over a session or a whole archive.

The names below are imported on first use (the batch runner's process pools are not what a
single ``kinlog run`` needs at start-up)."""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from kinlog.pipeline.batch import BatchSummary, find_sessions, run_batch
    from kinlog.pipeline.config import Pipeline, ReportOptions, default_pipeline, load_pipeline
    from kinlog.pipeline.runner import SessionRun, StageRun, run_session

_LAZY = {"BatchSummary": "batch", "find_sessions": "batch", "run_batch": "batch", "Pipeline": "config",
         "ReportOptions": "config", "default_pipeline": "config", "load_pipeline": "config",
         "SessionRun": "runner", "StageRun": "runner", "run_session": "runner"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(f"kinlog.pipeline.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BatchSummary", "Pipeline", "ReportOptions", "SessionRun", "StageRun", "default_pipeline",
    "find_sessions", "load_pipeline", "run_batch", "run_session",
]
