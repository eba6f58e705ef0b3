"""Robust statistics over the few sensors of a rig, shared by the stages.

``masked_median``: the coordinate-wise median over the sensor axis of the valid entries (the
cross-view consensus of fuse, of clean's cross-view pass and of align's leg-swap check);
``median_of``: the same from one array per sensor (no stacked copy).
``CHI3_MEDIAN``: the median norm of a 3-D isotropic Gaussian with unit per-coordinate sigma,
which turns a median residual norm into a per-coordinate scale.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

CHI3_MEDIAN = 1.5381722  # sqrt(chi2(3).ppf(0.5))

_SMALL = 4096  # elements of x up to which a plain sort is faster than the network


def masked_median(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Coordinate-wise median over the sensor axis of the valid entries.

    Args:
        x: float64 (..., n_sensors, n_joints, 3).
        valid: bool (..., n_sensors, n_joints).

    Returns:
        float64 (..., n_joints, 3); NaN where no sensor is valid.
    """
    if x.size <= _SMALL:
        # one frame (streaming): a plain sort; sorting is exact, so this equals the network
        c = valid.sum(axis=-2)[..., None]  # (..., j, 1)
        srt = np.sort(np.where(valid[..., None], x, np.inf), axis=-3)
        lo = np.maximum(c - 1, 0)[..., None, :, :] // 2
        hi = (c // 2)[..., None, :, :]
        med = 0.5 * (np.take_along_axis(srt, lo, axis=-3) + np.take_along_axis(srt, hi, axis=-3))[..., 0, :, :]
        return np.where(c > 0, med, np.nan)
    return _network_median([x[..., i, :, :] for i in range(x.shape[-3])],
                           [valid[..., i, :] for i in range(x.shape[-3])])


def median_of(xs: Sequence[np.ndarray], valids: Sequence[np.ndarray]) -> np.ndarray:
    """``masked_median`` of ``np.stack(xs, axis=-3)`` and ``np.stack(valids, axis=-2)`` (the same
    values), from the per-sensor arrays: xs float64 (..., n_joints, 3), valids bool
    (..., n_joints), one of each per sensor."""
    if len(xs) * xs[0].size <= _SMALL:
        return masked_median(np.stack(xs, axis=-3), np.stack(valids, axis=-2))
    return _network_median(list(xs), list(valids))


def _rep3(a: np.ndarray) -> np.ndarray:
    """(..., J) -> (..., J, 3), each value three times: a mask or count as long as the
    coordinates it applies to (an operand broadcast over a last axis of 3 is several times
    slower than a full one)."""
    return np.repeat(a[..., None], 3, axis=-1)


def _network_median(xs: list[np.ndarray], valids: list[np.ndarray]) -> np.ndarray:
    """The median of the valid entries of each sensor's array (xs float64 (..., J, 3), valids
    bool (..., J)): the invalid ones set to +inf, an odd-even transposition sort over the
    (short) sensor axis (n passes of elementwise min/max, much faster than np.sort on many
    5-element rows), then per count c of valid sensors the mean of sorted rows (c - 1) // 2 and
    c // 2; NaN where none is valid."""
    n_s = len(xs)
    rows = [np.where(_rep3(v), x, np.inf) for x, v in zip(xs, valids, strict=True)]
    cnt = np.zeros(valids[0].shape, dtype=np.int16)
    for v in valids:
        cnt += v
    tmp = np.empty_like(rows[0])
    for step in range(n_s):
        for i in range(step % 2, n_s - 1, 2):
            a, b = rows[i], rows[i + 1]
            np.minimum(a, b, out=tmp)
            np.maximum(a, b, out=b)
            rows[i], tmp = tmp, a
    c3 = _rep3(cnt)
    lo = rows[(n_s - 1) // 2].copy()
    hi = rows[n_s // 2].copy()
    for k in range(1, n_s):  # fewer valid sensors than n_s: their own middle rows
        at = c3 == k
        if at.any():
            np.copyto(lo, rows[(k - 1) // 2], where=at)
            np.copyto(hi, rows[k // 2], where=at)
    lo += hi
    lo *= 0.5
    np.copyto(lo, np.nan, where=c3 == 0)
    return lo
