"""The paper's two outlier rules (Algorithm 1 step 4) and its Table I unusable-joint rule.

Batched over series like :mod:`kinlog.stages.clean.kmeans`.
"""

from __future__ import annotations

import numpy as np

from kinlog.stages.clean.kmeans import KMeansResult
from kinlog.types import Reason


def cluster_rules(
    x: np.ndarray,
    mask: np.ndarray,
    res: KMeansResult,
    k: np.ndarray | int,
    *,
    small_cluster_div: float = 3.0,
    sigma_k: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply the two rules to clustered series.

    Rule 1 (small cluster): every point of a cluster with ``n_i <= N / (small_cluster_div * K)``
    is an outlier, N being the series' number of clustered points and K its number of clusters.
    Rule 2 (Pauta): in the other clusters, with d_j the distance of point j to its centre,
    mu = mean(d), sigma = population std of d (the paper's 1/n_i), a point with
    ``d > mu + sigma_k * sigma`` is an outlier. The paper's pseudo-code writes ``>=`` and its
    text "greater than"; ``>`` is used because ``>=`` rejects a whole cluster whose points all
    lie at the same distance (sigma = 0), e.g. a quantised, motionless joint.

    Args:
        x: float64 (S, N, 3); mask: bool (S, N), the points that were clustered.
        res: the clustering of x; k: int or int (S,), the K each series was clustered with.

    Returns:
        (reason uint8 (S, N): OK, SMALL_CLUSTER or SIGMA3 (OK where masked),
         threshold float64 (S, K): mu + sigma_k * sigma per cluster, NaN for small/empty clusters)
    """
    s, n, _ = x.shape
    kk = res.centres.shape[1]
    k_arr = np.broadcast_to(np.asarray(k, dtype=np.float64), (s,))
    n_pts = mask.sum(axis=1).astype(np.float64)
    small = res.counts <= (n_pts / (small_cluster_div * k_arr))[:, None]  # (S, K)
    lab = np.where(mask, res.labels, 0)
    c = np.where(np.isfinite(res.centres), res.centres, 0.0)
    # distance to the own centre, per coordinate plane ((dx^2 + dy^2) + dz^2: the order of a
    # sum over the last axis; a reduction over a length-3 axis is slow)
    d2 = np.zeros((s, n))
    for a in range(3):
        e = np.where(mask, x[:, :, a], 0.0) - np.take_along_axis(c[:, :, a], lab, axis=1)
        e *= e
        d2 += e
    d = np.sqrt(d2)
    flat = (lab + (np.arange(s) * kk)[:, None]).ravel()
    w = mask.ravel().astype(np.float64)
    cnt = np.maximum(res.counts.astype(np.float64), 1.0)
    mu = np.bincount(flat, weights=d.ravel() * w, minlength=s * kk).reshape(s, kk) / cnt
    dev = d - np.take_along_axis(mu, lab, axis=1)
    var = np.bincount(flat, weights=(dev * dev).ravel() * w, minlength=s * kk).reshape(s, kk) / cnt
    thr = mu + sigma_k * np.sqrt(var)
    thr = np.where(small | (res.counts == 0), np.nan, thr)
    pt_small = np.take_along_axis(small, lab, axis=1) & mask
    pt_thr = np.take_along_axis(thr, lab, axis=1)
    pt_far = mask & ~pt_small & (d > pt_thr)
    reason = np.zeros((s, n), dtype=np.uint8)
    reason[pt_small] = Reason.SMALL_CLUSTER
    reason[pt_far] = Reason.SIGMA3
    return reason, thr


def unusable_joints(
    reason: np.ndarray, reported: np.ndarray, fraction: float = 1.0 / 3.0, min_points: int = 1
) -> np.ndarray:
    """The Table I rule: joints with more than ``fraction`` of their reported samples rejected.

    Args:
        reason: uint8 (n_frames, n_joints) Reason codes after all per-sample rules.
        reported: bool (n_frames, n_joints), samples the sensor gave (subject present, finite).
        fraction: the paper's 1/3.
        min_points: a joint with fewer reported samples than this is unusable too (never
            tracked, fewer points than K, ...).

    Returns:
        bool (n_joints,).
    """
    rejected = (reason != Reason.OK) & (reason != Reason.MISSING) & reported
    n_rep = reported.sum(axis=0)
    frac = rejected.sum(axis=0) / np.maximum(n_rep, 1)
    return (frac > fraction) | (n_rep < min_points)
