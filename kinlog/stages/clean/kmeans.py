"""Batched K-means in numpy over many independent 3-D point series at once.

All (sensor, joint) series of a session are clustered together: the series axis ``S`` is
batched, each series has its own mask of valid points and its own centres. The algorithm is
k-means++ seeding (Arthur & Vassilvitskii 2007, one candidate per step) and Lloyd iterations
until no label changes (or ``max_iter``), the same fixed point scikit-learn's ``KMeans``
(``algorithm="lloyd"``, ``tol=0``) reaches from the same initial centres. An empty cluster keeps
its previous centre (scikit-learn relocates it; the clean rules then see a cluster of size 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.stages.clean.arrays import rep3


@dataclass(frozen=True, eq=False)
class KMeansResult:
    """Result of :func:`kmeans_batched`.

    Attributes:
        labels: int64 (S, N), cluster of each point, -1 where the point is masked.
        centres: float64 (S, K, 3); NaN rows for series with no points.
        counts: int64 (S, K), points per cluster.
        n_iter: Lloyd iterations run (for the whole batch).
    """

    labels: np.ndarray
    centres: np.ndarray
    counts: np.ndarray
    n_iter: int


def _sq_dist(x: np.ndarray, x2: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Squared distances (S, N, K) from points x (S, N, 3) (x2 = |x|^2, (S, N)) to centres (S, K, 3)."""
    d = x2[:, :, None] - 2.0 * np.matmul(x, c.transpose(0, 2, 1)) + (c * c).sum(axis=2)[:, None, :]
    return np.maximum(d, 0.0)


def kmeanspp_init(x: np.ndarray, mask: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeds for every series at once.

    Args:
        x: float64 (S, N, 3), points (masked entries may hold anything finite).
        mask: bool (S, N), valid points.
        k: clusters per series.
        rng: seeded generator.

    Returns:
        float64 (S, K, 3) initial centres (NaN for a series with no valid point).
    """
    s, n, _ = x.shape
    rows = np.arange(s)
    w = mask.astype(np.float64)
    centres = np.full((s, k, 3), np.nan)
    if n == 0:
        return centres
    # first centre: uniform over the valid points
    planes = [np.ascontiguousarray(x[:, :, d]) for d in range(3)]

    def sq(c: np.ndarray) -> np.ndarray:
        # ((x0 - c0)^2 + (x1 - c1)^2) + (x2 - c2)^2: the order of numpy's sum over the last axis
        # of x - c, on contiguous planes (a reduction over a length-3 axis is slow)
        out = planes[0] - c[:, 0:1]
        out *= out
        for d in (1, 2):
            t = planes[d] - c[:, d:d + 1]
            t *= t
            out += t
        return out

    idx = _sample(w, rng)
    centres[:, 0] = x[rows, idx]
    d2 = sq(centres[:, 0]) * w
    for j in range(1, k):
        # all points coincide with chosen centres -> fall back to uniform over valid points
        p = np.where(d2.sum(axis=1, keepdims=True) > 0, d2, w)
        idx = _sample(p, rng)
        centres[:, j] = x[rows, idx]
        d2 = np.minimum(d2, sq(centres[:, j]) * w)
    none = ~mask.any(axis=1)
    centres[none] = np.nan
    return centres


def _sample(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row drawn with probability proportional to p (S, N) >= 0."""
    cs = np.cumsum(p, axis=1)
    total = cs[:, -1]
    u = rng.random(p.shape[0]) * total
    # the first index whose cumulative sum exceeds u (a binary search per row instead of an
    # (S, N) comparison and argmax)
    idx = np.fromiter((np.searchsorted(cs[i], u[i], side="right") for i in range(cs.shape[0])), dtype=np.intp,
                      count=cs.shape[0])
    idx = np.minimum(idx, p.shape[1] - 1)
    return np.where(total > 0, idx, 0)


def _label_dtype(k: int) -> type:
    """Labels as int8 for K <= 127 (less memory traffic in the Lloyd loop), else int64."""
    return np.int8 if k <= 127 else np.int64


def _assign(xc: tuple[np.ndarray, ...], c: np.ndarray, block: int = 32) -> np.ndarray:
    """Nearest centre per point, in blocks of series that stay in cache (see _assign_block)."""
    s = xc[0].shape[0]
    if s <= block:
        return _assign_block(xc, c)
    out: np.ndarray = np.empty(xc[0].shape, dtype=_label_dtype(c.shape[1]))
    for i in range(0, s, block):
        sl = slice(i, i + block)
        out[sl] = _assign_block((xc[0][sl], xc[1][sl], xc[2][sl]), c[sl])
    return out


def _assign_block(xc: tuple[np.ndarray, ...], c: np.ndarray) -> np.ndarray:
    """Nearest centre per point: xc = the three coordinate planes (S, N); c (S, K, 3) -> (S, N).

    Compares ``|c|^2 - 2 x.c`` (``|x|^2`` is common to all centres) in the planes' dtype, with
    a loop over K on (S, N) planes: faster than an (S, N, K) array and its argmin for the small
    K used here. Ties go to the lower index like argmin.
    """
    x0, x1, x2 = xc
    dt = x0.dtype
    cm2 = (-2.0 * c).astype(dt)
    cc = (c * c).sum(axis=2).astype(dt)
    lab: np.ndarray = np.zeros(x0.shape, dtype=_label_dtype(c.shape[1]))
    best = np.empty(x0.shape, dtype=dt)
    d = np.empty(x0.shape, dtype=dt)
    tmp = np.empty(x0.shape, dtype=dt)
    closer = np.empty(x0.shape, dtype=bool)
    for j in range(c.shape[1]):
        out = best if j == 0 else d
        np.multiply(x0, cm2[:, j, 0:1], out=out)
        np.multiply(x1, cm2[:, j, 1:2], out=tmp)
        out += tmp
        np.multiply(x2, cm2[:, j, 2:3], out=tmp)
        out += tmp
        out += cc[:, j : j + 1]
        if j:
            np.less(d, best, out=closer)
            np.copyto(lab, j, where=closer)  # faster than boolean-index assignment
            np.minimum(best, d, out=best)
    return lab


def _update(xw: np.ndarray, lab: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cluster means (empty clusters keep their centre) and counts.

    ``xw`` float64 (S, N, 4): the coordinates with masked points set to 0 and, last, the mask
    as 0/1, so masked points (whatever their label) add nothing. The sums and counts of all
    clusters come from one batched product of the one-hot labels (S, K, N) with ``xw``.
    """
    s, k = c.shape[0], c.shape[1]
    onehot = np.empty((s, k, lab.shape[1]))
    for j in range(k):
        np.equal(lab, j, out=onehot[:, j, :], casting="unsafe")
    r = np.matmul(onehot, xw)  # (S, K, 4): sums of x, y, z and the count
    counts = r[:, :, 3]
    new = np.where((counts > 0)[:, :, None], r[:, :, :3] / np.maximum(counts, 1)[:, :, None], c)
    return new, np.rint(counts).astype(np.int64)


def lloyd(x: np.ndarray, mask: np.ndarray, centres: np.ndarray, max_iter: int = 100, tol: float = 0.0,
          float32: bool = False) -> KMeansResult:
    """Lloyd iterations from given centres, batched over series.

    A series stops when no label changes (strict convergence) or when its centres move less
    than ``tol`` metres in total (sum of squared shifts <= tol**2); stopped series leave the
    batch, so the cost falls as series converge. With ``tol > 0`` a last E step gives the
    labels of the final centres.

    Args:
        x: float64 (S, N, 3); mask: bool (S, N); centres: float64 (S, K, 3) initial centres.
        max_iter: iteration cap; tol: centre-shift tolerance in metres (0 = strict only).
        float32: compare distances in float32 during the iterations (about half the cost of the
            assignment step; centres and the final E step stay float64). A near-tie can then
            flip early and end in another local optimum than scikit-learn from the same seeds,
            so the default is float64 throughout.

    Returns:
        KMeansResult.
    """
    s, n, _ = x.shape
    xz = np.where(rep3(mask), x, 0.0)
    planes64 = tuple(np.ascontiguousarray(xz[:, :, d]) for d in range(3))
    c_all = np.where(np.isfinite(centres), centres, 0.0).astype(np.float64)
    labels = np.full((s, n), -1, dtype=np.int64)
    it = 0
    if mask.any():
        pa = tuple(p.astype(np.float32) for p in planes64) if float32 else planes64
        it = _lloyd_phase(pa, planes64, mask, c_all, labels, max_iter, tol)
        if tol > 0 or float32:  # the final E step in float64 (scikit-learn also ends with one)
            labels[:] = _assign(planes64, c_all)
            labels[~mask] = -1
    labels[~mask] = -1
    k = c_all.shape[1]
    flat = (np.where(mask, labels, 0) + (np.arange(s) * k)[:, None]).ravel()
    counts = np.bincount(flat, weights=mask.ravel().astype(np.float64), minlength=s * k).reshape(s, k)
    c_all[~mask.any(axis=1)] = np.nan
    return KMeansResult(labels=labels, centres=c_all, counts=counts.astype(np.int64), n_iter=it)


def _lloyd_phase(pl_assign: tuple[np.ndarray, ...], pl_update: tuple[np.ndarray, ...], mask: np.ndarray,
                 c_all: np.ndarray, labels: np.ndarray, max_iter: int, tol: float) -> int:
    """Lloyd iterations in place on ``c_all``/``labels`` with an active set; returns iterations."""
    active = np.flatnonzero(mask.any(axis=1))
    if not active.size:
        return 0
    pa = tuple(p[active] for p in pl_assign)
    pu = tuple(p[active] for p in pl_update)
    mk = mask[active]
    xw = np.stack([*pu, mk.astype(np.float64)], axis=2)
    c = c_all[active]
    lab = _assign(pa, c)
    fin = np.zeros(active.size, dtype=bool)  # converged and recorded, not yet dropped
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        c_new, _cnt = _update(xw, lab, c)
        shift = ((c_new - c) ** 2).sum(axis=(1, 2))
        c = c_new
        lab_new = _assign(pa, c)
        same = ((lab_new == lab) | ~mk).all(axis=1)
        lab = lab_new
        done = (same | (shift <= tol * tol)) & ~fin
        if done.any():
            labels[active[done]] = lab[done]
            c_all[active[done]] = c[done]
            fin |= done
            if fin.all():
                active = active[:0]
                break
            # drop converged series from the batch only once they are a quarter of it: the
            # copies cost as much as an iteration (iterating a converged series changes
            # nothing that was recorded)
            if fin.sum() >= 0.25 * fin.size:
                keep = ~fin
                active = active[keep]
                pa = tuple(p[keep] for p in pa)
                mk, xw, c, lab = mk[keep], xw[keep], c[keep], lab[keep]
                fin = fin[keep]
    if active.size:  # max_iter reached: labels of the last centres of the unconverged series
        keep = ~fin
        active, lab, c = active[keep], lab[keep], c[keep]
    if active.size:  # max_iter reached: labels of the last centres
        labels[active] = lab
        c_all[active] = c
    return it


def kmeans_batched(
    x: np.ndarray, mask: np.ndarray, k: int, *, seed: int = 0, max_iter: int = 100, tol: float = 0.0,
    float32: bool = False,
) -> KMeansResult:
    """k-means++ seeded Lloyd K-means over every series at once (see :func:`lloyd`)."""
    rng = np.random.default_rng(seed)
    init = kmeanspp_init(np.where(rep3(mask), x, 0.0), mask, k, rng)
    return lloyd(x, mask, init, max_iter=max_iter, tol=tol, float32=float32)


def simplified_silhouette(x: np.ndarray, mask: np.ndarray, res: KMeansResult) -> np.ndarray:
    """Simplified silhouette per series (Hruschka et al. 2004), float64 (S,); NaN if < 2 clusters.

    a = distance to own centre, b = distance to the nearest other non-empty centre,
    s = (b - a) / max(a, b), averaged over the series' valid points.
    """
    xz = np.where(mask[:, :, None], x, 0.0)
    c = np.where(np.isfinite(res.centres), res.centres, 0.0)
    d = np.sqrt(_sq_dist(xz, (xz * xz).sum(axis=2), c))
    d = np.where((res.counts > 0)[:, None, :], d, np.inf)
    lab = np.where(mask, res.labels, 0)
    a = np.take_along_axis(d, lab[:, :, None], axis=2)[:, :, 0]
    np.put_along_axis(d, lab[:, :, None], np.inf, axis=2)
    b = d.min(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        sil = (b - a) / np.maximum(a, b)
    sil = np.where(np.isfinite(sil), sil, 0.0)
    nv = mask.sum(axis=1)
    out = np.where(mask, sil, 0.0).sum(axis=1) / np.maximum(nv, 1)
    out[((res.counts > 0).sum(axis=1) < 2) | (nv == 0)] = np.nan
    return out
