"""The kinlog fusion's weights as the lines the report shows (figure and report.rrd).

Pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from kinlog.joints import JointSet, find_joint, has_joint
from kinlog.types import FusionWeights

WeightLines = tuple[np.ndarray, tuple[str, ...], np.ndarray, np.ndarray | None]


def weight_lines(weights: FusionWeights | None, js: JointSet | None,
                 extra: Mapping[str, Any] | None = None) -> WeightLines | None:
    """(t_ns int64 (m,), sensors, mean weight of each sensor over the joints it contributes
    float64 (m, n_sensors) (NaN where it contributes none), its left-knee weight (m, n_sensors) or
    None); None without weights. A chunked report holds them decimated in
    ``extra["weight_lines"]`` (``Report.extra``), which then wins."""
    if extra is not None and "weight_lines" in extra:
        return extra["weight_lines"]
    if weights is None or weights.weights.size == 0:
        return None
    return weight_lines_of(weights, js)


def weight_lines_of(w: FusionWeights, js: JointSet | None) -> WeightLines:
    """``weight_lines`` of every frame of ``w``."""
    used = np.where(w.weights > 0, w.weights, np.nan)
    mean = np.full((len(w.t_ns), len(w.sensors)), np.nan)
    for i in range(len(w.sensors)):
        col = used[:, i]
        ok = np.isfinite(col).any(axis=1)
        mean[ok, i] = np.nanmean(col[ok], axis=1)
    knee = find_joint(js, "knee_left") if js is not None and has_joint(js, "knee_left") else None
    return w.t_ns, tuple(w.sensors), mean, (w.weights[:, :, knee] if knee is not None else None)
