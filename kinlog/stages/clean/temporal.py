"""Temporal checks beyond the paper: each sample against the median of its accepted neighbours
(velocity spikes).

Positions float64 (n_frames, n_joints, 3) in the sensor frame (metres), ``ok`` bool
(n_frames, n_joints) = samples still accepted, ``t_ns`` int64 (n_frames,).
"""

from __future__ import annotations

import numpy as np

from kinlog.stages.clean.arrays import finite3, nan_median_few, nan_median_last, norm3, rep3
from kinlog.stages.clean.params import VelocityParams


def temporal_reference(pos: np.ndarray, ok: np.ndarray, t_ns: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Residual of each sample from the median of its accepted neighbours, and the time gap.

    For frame t the neighbours are frames t-window..t+window except t itself, accepted ones
    only; the reference is their component-wise median.

    Returns:
        (residual float64 (n, J) metres, NaN without neighbours;
         gap float64 (n, J) seconds to the nearest accepted neighbour, inf without one)
    """
    n, j, _ = pos.shape
    if window <= 2:
        return _temporal_reference_small(pos, ok, t_ns, window)
    p = np.where(rep3(ok), pos, np.nan)
    t = t_ns.astype(np.float64) * 1e-9
    shifts = [s for s in range(-window, window + 1) if s != 0]
    gaps = np.full((n, j), np.inf)
    nbrs = []
    for s in shifts:
        q = np.full((n, j, 3), np.nan)
        if s > 0:
            q[:-s] = p[s:]
            g = np.where(ok[s:], np.abs(t[s:] - t[:-s])[:, None], np.inf)
            np.minimum(gaps[:-s], g, out=gaps[:-s])
        else:
            q[-s:] = p[:s]
            g = np.where(ok[:s], np.abs(t[-s:] - t[:s])[:, None], np.inf)
            np.minimum(gaps[-s:], g, out=gaps[-s:])
        nbrs.append(q)
    # many neighbours: on the last axis, contiguous, so the sort that takes the median is fast
    ref = nan_median_few(nbrs) if len(nbrs) <= 4 else nan_median_last(np.stack(nbrs, axis=-1))
    resid = norm3(pos - ref)
    return resid, gaps


def _temporal_reference_small(pos: np.ndarray, ok: np.ndarray, t_ns: np.ndarray, window: int
                              ) -> tuple[np.ndarray, np.ndarray]:
    """``temporal_reference`` for window <= 2 (at most 4 neighbours), on padded views instead
    of shifted copies, the neighbour count per (frame, joint) instead of per coordinate, and
    the median of <= 4 values as (sum - max - min) / (c - 2) (the mean for c <= 2)."""
    n, j, _ = pos.shape
    w = window
    fin = ok & finite3(pos)
    fin3 = rep3(fin)
    z = np.zeros((n + 2 * w, j, 3))
    np.copyto(z[w:w + n], pos, where=fin3)
    nanp = np.full((n + 2 * w, j, 3), np.nan)
    np.copyto(nanp[w:w + n], pos, where=fin3)
    fp = np.zeros((n + 2 * w, j), dtype=np.int64)
    fp[w:w + n] = fin
    okp = np.zeros((n + 2 * w, j), dtype=bool)
    okp[w:w + n] = ok
    t = t_ns.astype(np.float64) * 1e-9
    tp = np.zeros(n + 2 * w)
    tp[w:w + n] = t
    shifts = [s for s in range(-w, w + 1) if s != 0]
    first = slice(w + shifts[0], w + shifts[0] + n)
    c = fp[first].copy()
    tot = z[first].copy()
    hi = nanp[first].copy()
    lo = hi.copy()
    gaps = np.where(okp[first], np.abs(tp[first] - t)[:, None], np.inf)
    for sh in shifts[1:]:
        sl = slice(w + sh, w + sh + n)
        c += fp[sl]
        tot += z[sl]
        np.fmax(hi, nanp[sl], out=hi)
        np.fmin(lo, nanp[sl], out=lo)
        g = np.where(okp[sl], np.abs(tp[sl] - t)[:, None], np.inf)
        np.minimum(gaps, g, out=gaps)
    cc = rep3(c)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = np.where(cc >= 3, (tot - hi - lo) / np.maximum(cc - 2, 1), tot / np.maximum(cc, 1))
    ref[c == 0] = np.nan
    d = pos - ref
    return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2), gaps


def velocity_spikes(pos: np.ndarray, ok: np.ndarray, t_ns: np.ndarray, params: VelocityParams,
                    resid: np.ndarray | None = None, gap: np.ndarray | None = None) -> np.ndarray:
    """bool (n, J): accepted samples farther from their neighbours' median than
    ``max_speed_mps * gap + noise_m`` (a single-frame spike)."""
    if resid is None or gap is None:
        resid, gap = temporal_reference(pos, ok, t_ns, params.window)
    with np.errstate(invalid="ignore"):
        return ok & np.isfinite(resid) & (resid > params.max_speed_mps * gap + params.noise_m)
