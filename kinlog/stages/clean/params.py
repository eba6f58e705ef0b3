"""The clean stage's parameters; they live in :mod:`kinlog.params.clean` (light to import: a
pipeline file is read without importing the stages). Re-exported here for the stage's code."""

from __future__ import annotations

from typing import Any

from kinlog.params.clean import (
    DEFAULT_BANDS,
    BoneParams,
    CleanParams,
    CrossViewParams,
    KMeansParams,
    LegSwapParams,
    PhaseParams,
    RegionParams,
    SubjectParams,
    TrackingParams,
    VelocityParams,
)
from kinlog.params.loader import from_table

__all__ = ["DEFAULT_BANDS", "BoneParams", "CleanParams", "CrossViewParams", "KMeansParams", "LegSwapParams",
           "PhaseParams", "RegionParams", "SubjectParams", "TrackingParams", "VelocityParams", "params_from_dict"]


def params_from_dict(d: dict[str, Any] | None, base: CleanParams | None = None) -> CleanParams:
    """CleanParams from a pipeline's ``[clean]`` table (``preset = ...`` allowed), through the
    one loader; raises InvalidParameter naming ``clean.<key>``."""
    return from_table(CleanParams, d or {}, "clean", base=base)
