"""The fuse stage's parameters; they live in :mod:`kinlog.params.fuse` (light to import: a
pipeline file is read without importing the stages). Re-exported here for the stage's code."""

from __future__ import annotations

from typing import Any

from kinlog.params.fuse import (
    METHOD_NAMES,
    R_SOURCES,
    SMOOTHERS,
    ConfidenceParams,
    ConsensusParams,
    CvSmootherParams,
    FuseParams,
    KalmanParams,
    PairwiseVarianceParams,
    method_names,
)
from kinlog.params.loader import from_table

__all__ = ["METHOD_NAMES", "R_SOURCES", "SMOOTHERS", "ConfidenceParams", "ConsensusParams", "CvSmootherParams",
           "FuseParams", "KalmanParams", "PairwiseVarianceParams", "method_names", "params_from_dict"]


def params_from_dict(d: dict[str, Any], cls: type = FuseParams, where: str = "fuse") -> Any:
    """A fuse parameter dataclass (FuseParams unless ``cls``) from a (TOML) table, through the
    one loader; raises InvalidParameter naming ``fuse.<key>``."""
    return from_table(cls, d, where)
