"""Array helpers of the clean checks: finiteness, norms and NaN-medians over small axes, faster
than numpy's general reductions and with the same values (same summation order)."""

from __future__ import annotations

import numpy as np


def finite3(a: np.ndarray) -> np.ndarray:
    """bool (...,): all three coordinates finite (the same as ``np.isfinite(a).all(axis=-1)``
    for a last axis of 3, without the slow reduction over a length-3 axis)."""
    return np.isfinite(a[..., 0]) & np.isfinite(a[..., 1]) & np.isfinite(a[..., 2])


def rep3(a: np.ndarray) -> np.ndarray:
    """(..., J) -> (..., J, 3), each value three times: a mask or weight as long as the
    coordinates it applies to (an operand broadcast over a last axis of 3 makes numpy's inner
    loop 3 long, several times slower than the same operation on full arrays)."""
    return np.repeat(a[..., None], 3, axis=-1)


def norm3(a: np.ndarray) -> np.ndarray:
    """Euclidean norm over a last axis of 3, float64 (...,): the same value as
    ``np.linalg.norm(a, axis=-1)`` (same summation order), without the reduction."""
    return np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1] + a[..., 2] * a[..., 2])


def nan_median_last(a: np.ndarray) -> np.ndarray:
    """Median along the last axis ignoring NaN (NaN where all are NaN); for a short last axis
    much faster than ``np.nanmedian``."""
    if a.shape[-1] == 0:
        return np.full(a.shape[:-1], np.nan)
    if a.shape[-1] <= 4:
        return _nan_median_small(a)
    srt = np.sort(a, axis=-1)  # NaN sort last
    c = np.isfinite(srt).sum(axis=-1)
    m = a.shape[-1] - 1
    lo = np.clip((c - 1) // 2, 0, m)[..., None]
    hi = np.clip(c // 2, 0, m)[..., None]
    med = 0.5 * (np.take_along_axis(srt, lo, axis=-1) + np.take_along_axis(srt, hi, axis=-1))[..., 0]
    return np.where(c > 0, med, np.nan)


def nan_median_few(arrays: list[np.ndarray]) -> np.ndarray:
    """Element-wise NaN-ignoring median of up to 4 equal-shape arrays (see _nan_median_small),
    with element-wise ufuncs only (fmax/fmin skip NaN): no reduction over a tiny axis."""
    c = np.zeros(arrays[0].shape, dtype=np.int64)
    tot = np.zeros(arrays[0].shape)
    hi = np.full(arrays[0].shape, np.nan)
    lo = np.full(arrays[0].shape, np.nan)
    for q in arrays:
        f = np.isfinite(q)
        c += f
        tot += np.where(f, q, 0.0)
        np.fmax(hi, q, out=hi)
        np.fmin(lo, q, out=lo)
    with np.errstate(invalid="ignore", divide="ignore"):
        mid = np.where(c >= 3, (tot - hi - lo) / np.maximum(c - 2, 1), tot / np.maximum(c, 1))
    return np.where(c > 0, mid, np.nan)


def _nan_median_small(a: np.ndarray) -> np.ndarray:
    """NaN-ignoring median over a last axis of length <= 4 without sorting: with c finite
    values, the median is (sum - max - min) / (c - 2) for c >= 3, the mean for c <= 2."""
    fin = np.isfinite(a)
    c = fin.sum(axis=-1)
    z = np.where(fin, a, 0.0)
    tot = z.sum(axis=-1)
    hi = np.where(fin, a, -np.inf).max(axis=-1)
    lo = np.where(fin, a, np.inf).min(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mid = np.where(c >= 3, (tot - hi - lo) / np.maximum(c - 2, 1), tot / np.maximum(c, 1))
    return np.where(c > 0, mid, np.nan)
