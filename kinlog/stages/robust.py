"""Robust statistics over the few sensors of a rig, shared by the stages.

``masked_median``: the coordinate-wise median over the sensor axis of the valid entries (the
cross-view consensus of fuse, of clean's cross-view pass and of align's leg-swap check).
``CHI3_MEDIAN``: the median norm of a 3-D isotropic Gaussian with unit per-coordinate sigma,
which turns a median residual norm into a per-coordinate scale.
"""

from __future__ import annotations

import numpy as np

CHI3_MEDIAN = 1.5381722  # sqrt(chi2(3).ppf(0.5))


def masked_median(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Coordinate-wise median over the sensor axis of the valid entries.

    Args:
        x: float64 (..., n_sensors, n_joints, 3).
        valid: bool (..., n_sensors, n_joints).

    Returns:
        float64 (..., n_joints, 3); NaN where no sensor is valid.
    """
    n_s = x.shape[-3]
    c = valid.sum(axis=-2)[..., None]  # (..., j, 1)
    if x.size <= 4096:
        # one frame (streaming): a plain sort; sorting is exact, so this equals the network
        srt = np.sort(np.where(valid[..., None], x, np.inf), axis=-3)
        lo = np.maximum(c - 1, 0)[..., None, :, :] // 2
        hi = (c // 2)[..., None, :, :]
        med = 0.5 * (np.take_along_axis(srt, lo, axis=-3) + np.take_along_axis(srt, hi, axis=-3))[..., 0, :, :]
        return np.where(c > 0, med, np.nan)
    # odd-even transposition sort over the (short) sensor axis: n passes of elementwise
    # min/max, much faster than np.sort on many 5-element rows; one contiguous array per
    # sensor (min/max on strided views is twice as slow)
    xi = x.copy()
    xi[~valid] = np.inf
    rows = [np.ascontiguousarray(xi[..., i, :, :]) for i in range(n_s)]
    for step in range(n_s):
        for i in range(step % 2, n_s - 1, 2):
            rows[i], rows[i + 1] = np.minimum(rows[i], rows[i + 1]), np.maximum(rows[i], rows[i + 1])
    # all sensors valid (the common case) on whole arrays; the other joint-frames gathered
    med = 0.5 * (rows[(n_s - 1) // 2] + rows[n_s // 2])
    cnt = c[..., 0]
    few = cnt < n_s
    if few.any():
        idx = np.nonzero(few)
        cc = cnt[idx]
        stacked = np.stack([r[idx] for r in rows])  # (n_s, m, 3)
        m = np.arange(cc.size)
        lo, hi = np.maximum(cc - 1, 0) // 2, cc // 2
        part = 0.5 * (stacked[lo, m] + stacked[hi, m])
        part[cc == 0] = np.nan
        med[idx] = part
    return med
