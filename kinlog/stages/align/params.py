"""The align stage's parameters; they live in :mod:`kinlog.params.align` (light to import: a
pipeline file is read without importing the stages). Re-exported here for the stage's code."""

from __future__ import annotations

from typing import Any

from kinlog.params.align import AlignParams, FacingParams, ResampleParams, RigidParams, TimeSyncParams
from kinlog.params.loader import from_table

__all__ = ["AlignParams", "FacingParams", "ResampleParams", "RigidParams", "TimeSyncParams", "params_from_dict"]


def params_from_dict(d: dict[str, Any] | None) -> AlignParams:
    """AlignParams from a pipeline's ``[align]`` table, through the one loader; raises
    InvalidParameter naming ``align.<key>``."""
    return from_table(AlignParams, d or {}, "align")
