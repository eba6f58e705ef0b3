"""The fusion estimators, vectorised over frames, sensors and joints.

Shapes used throughout (``f`` frames, ``s`` sensors, ``j`` joints):
    x      float64 (f, s, j, 3)  positions in the reference frame, metres; NaN where invalid
    valid  bool    (f, s, j)
    state  uint8   (f, s, j)     TrackingState codes

Each variance estimator returns ``(variances float64 (f, s, j) in m^2, n_floored)`` where a
variance is the 3-D one (sum of the per-axis variances, the trace of the noise covariance), and
the weights are ``1 / variance`` renormalised over the sensors valid at each frame (eq. 6).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from kinlog.stages.fuse.params import ConfidenceParams, FuseParams, KalmanParams, PairwiseVarianceParams


@lru_cache(maxsize=64)
def pairs(n_sensors: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (a, b) of all sensor pairs a < b (cached; read-only)."""
    a, b = np.triu_indices(n_sensors, k=1)
    a.setflags(write=False)
    b.setflags(write=False)
    return a, b


@lru_cache(maxsize=64)
def incidence(n_sensors: int) -> np.ndarray:
    """float (n_pairs, n_sensors): row p has ones at the pair's two sensors."""
    a, b = pairs(n_sensors)
    inc = np.zeros((a.size, n_sensors))
    inc[np.arange(a.size), a] = 1.0
    inc[np.arange(a.size), b] = 1.0
    inc.setflags(write=False)
    return inc


@lru_cache(maxsize=64)
def sensor_pairs(n_sensors: int) -> np.ndarray:
    """intp (s, s - 1): row i lists the indices of the pairs that contain sensor i (read-only)."""
    a, b = pairs(n_sensors)
    out = np.array([np.nonzero((a == i) | (b == i))[0] for i in range(n_sensors)], dtype=np.intp)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=4096)
def _pattern_inverse(n_sensors: int, lam: float, code: int) -> np.ndarray:
    """Inverse of the ridge normal matrix for the usable-pair pattern ``code`` (bit p = pair p)."""
    inc = incidence(n_sensors)
    use = ((code >> np.arange(inc.shape[0])) & 1).astype(np.float64)
    return np.linalg.inv((inc * use[:, None]).T @ inc + lam * np.eye(n_sensors))


def where_xyz(keep: np.ndarray, x: np.ndarray, other: np.ndarray | float) -> np.ndarray:
    """``np.where(keep[..., None], x, other)`` for positions x (..., 3) and a mask (...): the
    same array, the mask repeated over the three axes first (a where broadcast over the
    length-3 axis is several times slower)."""
    return np.where(np.repeat(keep[..., None], 3, axis=-1), x, other)


def combine(x: np.ndarray, valid: np.ndarray, raw_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted mean over the sensors valid at each frame.

    Args:
        x: (f, s, j, 3); valid: (f, s, j); raw_w: (f, s, j) unnormalised weights (>= 0).

    Returns:
        (fused (f, j, 3) NaN where no sensor contributed, weights (f, s, j) renormalised, zero
        where unused, n_sensors uint8 (f, j)).
    """
    w = np.where(valid, raw_w, 0.0)
    w = np.where(np.isfinite(w), w, 0.0)
    tot = w.sum(axis=-2, keepdims=True)
    ok = tot > 0
    w = np.divide(w, tot, out=np.zeros_like(w), where=ok)
    xz = where_xyz(w > 0, x, 0.0)
    fused = np.einsum("...sj,...sjk->...jk", w, xz)
    fused[~ok[..., 0, :]] = np.nan
    n = (w > 0).sum(axis=-2).astype(np.uint8)
    return fused, w, n


def confidence_weights(state: np.ndarray, p: ConfidenceParams) -> np.ndarray:
    """Weight per (f, s, j) from the tracking state."""
    table = np.array([p.not_tracked, p.inferred, p.tracked], dtype=np.float64)
    st = np.clip(state.astype(np.intp), 0, 2)
    return table[st]


# -- the paper's AWF (eqs. 6, 17-19) -----------------------------------------------------

def awf_paper_variances(x: np.ndarray, valid: np.ndarray, floor: float, *, state: dict | None = None,
                        count: slice = slice(None)) -> tuple[np.ndarray, int]:
    """The paper's estimator, exactly as written, per joint.

    ``R_ii(k) = (1/m) sum_{t<=k, P_i(t) valid} P_i(t).P_i(t)`` (eq. 17),
    ``R_ij(k) = (1/l) sum_{t<=k, both valid} P_i(t).P_j(t)`` (eq. 18),
    ``sigma_i^2(k) = R_ii(k) - mean_{j != i} R_ij(k)`` (eqs. 16, 19), the mean over the partners
    j that have at least one joint sample with i so far. ``P`` is the joint's 3-D position and
    the products are dot products (per-axis products summed), so sigma_i^2 is the 3-D variance.
    Outliers (invalid samples) are the paper's zeros: left out of the sums and counts.

    ``state`` (a chunked run): the four running sums (m, R_ii sum, l, R_ij sum) at the frame
    before ``x[0]`` under key ``"sums"`` (absent: the session start); replaced by the sums at the
    last frame. The sums are sequential additions either way, so a session fused chunk after
    chunk gives the same floats as one fused whole. ``count``: the frames whose floored
    variances are counted.

    Returns:
        (variances (f, s, j), NaN where undefined; floored below ``floor`` (counted)).
    """
    sums = awf_paper_sums(x, valid, state.get("sums") if state is not None else None)
    if state is not None and x.shape[0]:
        state["sums"] = [c[-1].copy() for c in sums]
    return awf_paper_from_sums(sums, valid, floor, count)


def awf_paper_sums(x: np.ndarray, valid: np.ndarray, prev: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """The running sums of eqs. 17-18 at every frame: [m (f, s, j), R_ii sum (f, s, j),
    l (f, n_pairs, j), R_ij sum (f, n_pairs, j)], pairs as :func:`pairs`. ``prev``: the four
    sums at the frame before ``x[0]`` (None: the session start).

    Each entry is the sequential sum of its own terms, so the sums of a subset of the sensors
    are the entries of those sensors and of their pairs (what the leave-one-out uses)."""
    f, s, j, _ = x.shape
    a, b = pairs(s)
    k = a.size
    xs = np.ascontiguousarray(np.moveaxis(where_xyz(valid, x, 0.0), (1, 3), (0, 1)))  # (s, 3, f, j)
    # the terms side by side (one running sum for all); dot products as three products and
    # adds in axis order: the floats of np.sum over the length-3 axis, several times faster
    terms = np.empty((f, 2 * s + 2 * k, j))
    terms[:, :s] = valid
    terms[:, 2 * s:2 * s + k] = valid[:, a] & valid[:, b]
    dots = np.empty((s + k, f, j))  # R_ii terms, then R_ij terms
    tmp = np.empty((f, j))
    for q, (ia, ib) in enumerate([(i, i) for i in range(s)] + list(zip(a, b, strict=True))):
        xa, xb, r = xs[ia], xs[ib], dots[q]
        np.multiply(xa[0], xb[0], out=r)
        r += np.multiply(xa[1], xb[1], out=tmp)
        r += np.multiply(xa[2], xb[2], out=tmp)
    terms[:, s:2 * s] = np.moveaxis(dots[:s], 0, 1)
    terms[:, 2 * s + k:] = np.moveaxis(dots[s:], 0, 1)
    csum = np.empty_like(terms)
    if f:  # row by row: the sequential additions of np.cumsum, faster on this layout
        if prev is None:
            csum[0] = terms[0]
        else:
            np.add(np.concatenate(prev, axis=0), terms[0], out=csum[0])
        for t in range(1, f):
            np.add(csum[t - 1], terms[t], out=csum[t])
    return [csum[:, :s], csum[:, s:2 * s], csum[:, 2 * s:2 * s + k], csum[:, 2 * s + k:]]


def awf_paper_from_sums(sums: list[np.ndarray], valid: np.ndarray, floor: float, count: slice = slice(None)
                        ) -> tuple[np.ndarray, int]:
    """:func:`awf_paper_variances` from the running sums of :func:`awf_paper_sums` (of the
    sensors of ``valid`` (f, s, j) and their pairs, in :func:`pairs` order)."""
    m, rii, l, rij = sums  # noqa: E741 (the paper's l)
    s = m.shape[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        rii = rii / m
        rij = rij / l  # (f, pairs, j), NaN/inf-free where l > 0
    defined = l > 0
    rz = np.where(defined, rij, 0.0)
    # each sensor's partners in pair order (the order the loop over pairs adds them in)
    sp = sensor_pairs(s) if s > 1 else np.zeros((s, 0), np.intp)
    rsum = np.zeros((m.shape[0], s, m.shape[2]))
    rcnt = np.zeros(rsum.shape)
    for q in range(sp.shape[1]):
        rsum += rz[:, sp[:, q]]
        rcnt += defined[:, sp[:, q]]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = rii - rsum / rcnt
    var[(m == 0) | (rcnt == 0)] = np.nan
    return _floor(var, valid, floor, count)


def _floor(var: np.ndarray, valid: np.ndarray, floor: float, count: slice = slice(None)) -> tuple[np.ndarray, int]:
    """Variances below ``floor`` raised to it; the number of valid ones among the frames ``count``."""
    low = np.isfinite(var) & (var < floor)
    n = int(np.count_nonzero(low[count] & valid[count]))
    return np.where(low, floor, var), n


# -- kinlog's default: windowed pairwise-difference variances ----------------------------

def window_bounds(n_frames: int, window: int, centered: bool) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi) frame bounds of the window of every frame (clipped to the session)."""
    t = np.arange(n_frames)
    if centered:
        lo = t - window // 2
        hi = lo + window
    else:
        hi = t + 1
        lo = hi - window
    return np.clip(lo, 0, n_frames), np.clip(hi, 0, n_frames)


def pair_moments(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per-frame pairwise difference moments, packed field-major.

    Args:
        x: (..., s, j, 3); valid: (..., s, j).

    Returns:
        float64 (..., 5, n_pairs, j): fields [both valid (0/1), d_x, d_y, d_z, |d|^2] with
        d = P_a - P_b, all zero where the pair is not both valid.
    """
    a, b = pairs(x.shape[-3])
    if x.ndim > 3 and x.shape[0] > 64:
        return _pair_moments_batch(x, valid, a, b)
    # sensor axis third from last in a contiguous copy, so np.take copies whole blocks
    xt = np.ascontiguousarray(np.moveaxis(np.where(valid[..., None], x, 0.0), -1, -3))  # (..., 3, s, j)
    vf = valid.astype(np.float64)
    out = np.empty((*x.shape[:-3], 5, a.size, x.shape[-2]))
    both = out[..., 0, :, :]
    np.multiply(np.take(vf, a, axis=-2), np.take(vf, b, axis=-2), out=both)
    d = out[..., 1:4, :, :]
    np.subtract(np.take(xt, a, axis=-2), np.take(xt, b, axis=-2), out=d)
    d *= both[..., None, :, :]
    np.einsum("...kpj,...kpj->...pj", d, d, out=out[..., 4, :, :])
    return out


def _pair_moments_batch(x: np.ndarray, valid: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`pair_moments` for many frames: the same values (bit for bit), pair by pair on
    views instead of gathered copies (half the time for a session)."""
    xv = np.moveaxis(x, -1, -3)  # (..., 3, s, j) view
    out = np.empty((*x.shape[:-3], 5, a.size, x.shape[-2]))
    both = np.empty((*x.shape[:-3], a.size, x.shape[-2]), dtype=bool)
    for p in range(a.size):
        np.logical_and(valid[..., a[p], :], valid[..., b[p], :], out=both[..., p, :])
        np.subtract(xv[..., a[p], :], xv[..., b[p], :], out=out[..., 1:4, p, :])
    out[..., 0, :, :] = both
    d = out[..., 1:4, :, :]
    np.copyto(d, 0.0, where=~both[..., None, :, :])  # also clears NaN of invalid samples
    np.einsum("...kpj,...kpj->...pj", d, d, out=out[..., 4, :, :])
    return out


def window_sums(csum: np.ndarray, window: int, centered: bool) -> np.ndarray:
    """Sums over each frame's window from cumulative sums ``csum`` (f + 1, ...).

    Equal to ``csum[hi] - csum[lo]`` with :func:`window_bounds`, computed on slices (the bounds
    are shifted, clipped aranges) to avoid large temporaries.
    """
    f = csum.shape[0] - 1
    out = np.empty((f, *csum.shape[1:]))
    if centered:
        off_lo = -(window // 2)
        off_hi = off_lo + window
    else:
        off_lo, off_hi = 1 - window, 1
    _take_shifted(csum, off_hi, out, np.copyto)
    _take_shifted(csum, off_lo, out, lambda o, v: np.subtract(o, v, out=o))
    return out


def _take_shifted(c: np.ndarray, off: int, out: np.ndarray, op) -> None:  # noqa: ANN001
    """op(out[t], c[clip(t + off, 0, f)]) for all t, by slices."""
    f = out.shape[0]
    t0 = min(max(-off, 0), f)  # first t with t + off >= 0
    t1 = max(min(f - off, f), t0)  # first t with t + off > f
    if t0 > 0:
        op(out[:t0], c[0])
    if t1 > t0:
        op(out[t0:t1], c[t0 + off:t1 + off])
    if t1 < f:
        op(out[t1:], c[f])


def running_sums(mom: np.ndarray) -> np.ndarray:
    """Cumulative sums over frames with a leading zero row: (f + 1, ...).

    A row-by-row loop: the same sequential additions the streaming form does (and, for these
    shapes, faster than ``np.cumsum`` along a strided axis).
    """
    out = np.empty((mom.shape[0] + 1, *mom.shape[1:]))
    out[0] = 0.0
    for k in range(mom.shape[0]):
        np.add(out[k], mom[k], out=out[k + 1])
    return out


def pair_variances(win: np.ndarray, min_n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unbiased 3-D variance of each pair difference from its window sums, and the equation weight.

    ``win``: (..., 5, n_pairs, j) window sums of :func:`pair_moments`. The window mean of the
    difference (the calibration bias between the two sensors, which may drift slowly with pose)
    is removed, so a bias does not enter the variance.
    """
    n = win[..., 0, :, :]
    s1 = win[..., 1:4, :, :]
    ok = n >= min_n
    nn = np.where(ok, n, 2.0)
    v = (win[..., 4, :, :] - np.einsum("...kpj,...kpj->...pj", s1, s1) / nn) / (nn - 1.0)
    return np.where(ok, v, 0.0), ok.astype(np.float64)


def solve_pairs(v: np.ndarray, c: np.ndarray, n_sensors: int, p: PairwiseVarianceParams) -> np.ndarray:
    """Least squares for sensor variances from pair-difference variances.

    ``s_a + s_b = v_ab`` for every pair with ``c_ab = 1``, plus the ridge
    ``prior_weight * (s_i - prior_var) = 0`` that pins sensors the pairs do not identify (a
    lone sensor; two sensors, where only the sum is known and the ridge splits it evenly).
    Where every pair is usable the normal matrix is ``(n - 2 + lam) I + J`` and the solution is
    closed-form, ``s = (r - sum(r) / (alpha + n)) / alpha``; elsewhere a batched solve.

    Args:
        v, c: (..., n_pairs, j). Returns (..., n_sensors, j).
    """
    inc = incidence(n_sensors)
    lam = p.prior_weight
    rhs = np.matmul(inc.T, v * c) + lam * p.prior_var_m2  # (..., s, j)
    alpha = n_sensors - 2 + lam
    sol = (rhs - rhs.sum(axis=-2, keepdims=True) / (alpha + n_sensors)) / alpha
    usable = c > 0
    partial = ~usable.all(axis=-2)  # (..., j)
    if partial.any():
        # the normal matrix depends only on which pairs are usable: one inverse per pattern
        bits = (1 << np.arange(inc.shape[0], dtype=np.int64))[:, None]
        code = (usable * bits).sum(axis=-2)
        codes = code[partial]
        if codes.size <= 64:  # one frame (streaming): cached inverses, no sort
            per = np.stack([_pattern_inverse(n_sensors, lam, int(k)) for k in codes])
        else:
            uniq, inv = np.unique(codes, return_inverse=True)
            per = np.stack([_pattern_inverse(n_sensors, lam, int(k)) for k in uniq])[inv.reshape(-1)]
        r = np.swapaxes(rhs, -1, -2)[partial]  # (m, s)
        solved = np.einsum("mij,mj->mi", per, r)
        full = np.swapaxes(sol, -1, -2).copy()
        full[partial] = solved
        sol = np.swapaxes(full, -1, -2)
    return sol


def window_variances(win: np.ndarray, n_sensors: int, p: PairwiseVarianceParams) -> np.ndarray:
    """Sensor variances (..., s, j) from window sums (..., 5, n_pairs, j) of :func:`pair_moments`:
    :func:`pair_variances`, :func:`solve_pairs`, then :func:`shrink_to_mean` when
    ``p.shrink_samples > 0``."""
    v, c = pair_variances(win, p.min_pair_samples)
    var = solve_pairs(v, c, n_sensors, p)
    if p.shrink_samples > 0:
        var = shrink_to_mean(var, win[..., 0, :, :], n_sensors, p.shrink_samples)
    return var


def shrink_to_mean(var: np.ndarray, counts: np.ndarray, n_sensors: int, n0: float) -> np.ndarray:
    """Shrink each sensor's variance toward the count-weighted mean over the sensors (that is,
    its weight toward equal weights) with weight ``n0 / (n_i + n0)``; ``n_i`` = the most samples
    any pair of sensor i has in the window.

    A variance from n samples has a relative sampling error of about sqrt(2 / (3 (n - 1))) (3-D,
    chi-square), so early in a session the estimated weights are mostly noise; this is the
    posterior mean under a prior worth ``n0`` samples that the sensors are equally noisy.

    Args:
        var: (..., s, j); counts: (..., n_pairs, j) pair sample counts in the window.
    """
    n = counts[..., sensor_pairs(n_sensors), :].max(axis=-2) if n_sensors > 1 else np.zeros(var.shape)
    tot = n.sum(axis=-2, keepdims=True)
    mean = np.sum(n * var, axis=-2, keepdims=True) / np.where(tot > 0, tot, 1.0)
    mean = np.where(tot > 0, mean, var)
    return (n * var + n0 * mean) / (n + n0)


def pairwise_variances(
    x: np.ndarray, valid: np.ndarray, p: PairwiseVarianceParams, floor: float, *, centered: bool | None = None,
    start: int = 0, count: slice = slice(None), mom: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Windowed pairwise-difference variances per sensor and joint (before the state inflation).

    ``start``: the session index of frame 0 (a time chunk; the block updates keep the session's
    phase); ``count``: the frames whose floored variances are counted; ``mom``: the
    :func:`pair_moments` of ``x`` and ``valid`` when the caller has them.

    Returns:
        (variances (f, s, j) m^2 floored, number of valid joint-frames floored).
    """
    f, s = x.shape[:2]
    centered = p.centered if centered is None else centered
    mom = pair_moments(x, valid) if mom is None else mom
    if centered or p.update_every <= 1:
        csum = running_sums(mom)
        var = window_variances(window_sums(csum, p.window_frames, centered), s, p)
    elif start:
        var = block_variances_from(mom, s, p, start)
    else:
        var = block_variances(mom, s, p)
    return _floor(var, valid, floor, count)


def block_windows(p: PairwiseVarianceParams) -> tuple[int, int]:
    """(D, blocks per window) of :func:`block_variances`: the window rounded to whole blocks."""
    d = p.update_every
    return d, max(p.window_frames // d, 1)


def block_variances(mom: np.ndarray, n_sensors: int, p: PairwiseVarianceParams) -> np.ndarray:
    """Causal variances, re-estimated every frame while the window fills and every D =
    ``p.update_every`` frames after it.

    With ``w = (window_frames // D) * D``: frame t < w uses the window 0..t (as the per-frame
    path); after that the estimate is updated at the end of each block of D frames (the last
    ``w / D`` blocks, summed in frame order as the streaming form accumulates them) and frame t
    uses the last update at or before t. Returns (f, s, j)."""
    d, wb = block_windows(p)
    w = wb * d
    f = mom.shape[0]
    h = min(f, w)
    out = np.empty((f, n_sensors, mom.shape[-1]))
    out[:h] = window_variances(running_sums(mom[:h])[1:], n_sensors, p)
    if f <= w:
        return out
    nb = f // d
    blocks = mom[0:nb * d:d].copy()
    for i in range(1, d):
        blocks += mom[i:nb * d:d]
    bcs = running_sums(blocks)  # (nb + 1, ...)
    est = [out[w - 1][None]]  # block wb - 1 ends at frame w - 1: the warm-up's last estimate
    if nb > wb:
        ib = np.arange(wb, nb)
        est.append(window_variances(bcs[ib + 1] - bcs[ib + 1 - wb], n_sensors, p))
    vb = np.concatenate(est)
    t = np.arange(w, f)
    out[w:] = vb[(t + 1) // d - wb]
    return out


def block_variances_from(mom: np.ndarray, n_sensors: int, p: PairwiseVarianceParams, start: int) -> np.ndarray:
    """:func:`block_variances` for frames that begin at session frame ``start`` > 0 (a time chunk).

    A frame t uses the window of the ``w / D`` whole session blocks (blocks of D frames from the
    session's frame 0) that end at the last block end at or before t, as in the whole session;
    a frame whose window starts before ``mom[0]`` (the chunk's lead, which the caller reads long
    enough and discards) gets the growing window from ``mom[0]`` instead. Returns (f, s, j)."""
    d, wb = block_windows(p)
    f = mom.shape[0]
    b0 = (-start) % d  # first frame of a whole block
    nb = max((f - b0) // d, 0)
    g1 = (start + np.arange(f) + 1) // d - (start + b0) // d  # blocks ending by each frame
    has = g1 >= wb
    h = int(np.argmax(has)) if has.any() else f
    out = np.empty((f, n_sensors, mom.shape[-1]))
    if h:
        out[:h] = window_variances(running_sums(mom[:h])[1:], n_sensors, p)
    if h < f:
        blocks = mom[b0:b0 + nb * d:d].copy()
        for i in range(1, d):
            blocks += mom[b0 + i:b0 + nb * d:d]
        bcs = running_sums(blocks)  # (nb + 1, ...)
        ib = np.arange(wb, nb + 1)
        est = window_variances(bcs[ib] - bcs[ib - wb], n_sensors, p)
        out[h:] = est[g1[h:] - wb]
    return out


def pairwise_raw_weights(var: np.ndarray, state: np.ndarray, p: FuseParams) -> tuple[np.ndarray, np.ndarray]:
    """Effective variance (inflated by the tracking state) and raw weight 1/variance."""
    if p.pairwise_variance.state_weights:
        conf = confidence_weights(state, p.confidence)
        with np.errstate(divide="ignore"):
            eff = np.where(conf > 0, var / np.where(conf > 0, conf, 1.0), np.inf)
    else:
        eff = var
    with np.errstate(divide="ignore"):
        w = np.where(np.isfinite(eff), 1.0 / eff, 0.0)
    return eff, w


# -- local polynomial smoothing of the fused series ------------------------------------------

def smooth_offsets(window: int, centered: bool) -> np.ndarray:
    """Frame offsets of the smoothing window, ascending."""
    if centered:
        h = window // 2
        return np.arange(-h, h + 1)
    return np.arange(1 - window, 1)


def _pattern_kernels(codes: np.ndarray, offsets: np.ndarray, order: int) -> np.ndarray:
    """Fit kernels (q, W) for validity patterns: the fitted value at offset 0 is
    ``sum_u kernel_u x_u`` with ``kernel_u = w_u sum_k (A^-1)_0k (u/h)^k``,
    ``A_ab = sum_u w_u (u/h)^(a+b)`` (w_u = bit u of the pattern)."""
    h = max(float(np.abs(offsets).max()), 1.0)
    r = offsets / h
    w = ((codes[:, None] >> np.arange(offsets.size)) & 1).astype(np.float64)  # (q, W)
    pw = r[None, :] ** np.arange(2 * order + 1)[:, None]  # (2o+1, W)
    mom = w @ pw.T  # (q, 2o+1)
    idx = np.arange(order + 1)
    rows = np.linalg.inv(mom[:, idx[:, None] + idx[None, :]])[:, 0, :]  # (q, o+1)
    return w * (rows @ pw[: order + 1])


def smooth_fused(pos: np.ndarray, valid: np.ndarray, window: int, order: int, centered: bool) -> np.ndarray:
    """Masked Savitzky-Golay: per joint, a weighted least-squares polynomial of ``order`` over
    the valid samples in the window, evaluated at the frame. pos (f, j, 3) -> (f, j, 3).

    Where the frame is valid and the window has >= order + 2 valid samples the fitted value
    replaces it; elsewhere the value is kept (NaN stays NaN, nothing is filled). A full window
    is the classic Savitzky-Golay kernel (a convolution); a window cut by a gap or the session
    edge gets the kernel of its own validity pattern, computed once per distinct pattern.
    """
    if window <= 1:
        return pos
    off = smooth_offsets(window, centered)
    f = pos.shape[0]
    xz = where_xyz(valid, pos, 0.0)
    code = np.zeros(valid.shape, dtype=np.int64)
    for i, u in enumerate(off):
        lo, hi = max(0, -u), min(f, f - u)  # frames t with 0 <= t + u < f
        if hi > lo:
            code[lo:hi] |= valid[lo + u:hi + u].astype(np.int64) << i
    full_code = (1 << off.size) - 1
    kfull = _pattern_kernels(np.array([full_code]), off, order)[0]
    out = pos.copy()
    full = valid & (code == full_code)
    if full.any():
        conv = np.zeros(pos.shape)
        for i, u in enumerate(off):
            lo, hi = max(0, -u), min(f, f - u)
            if hi > lo:
                conv[lo:hi] += kfull[i] * xz[lo + u:hi + u]
        out[full] = conv[full]
    part = valid & ~full
    if part.any():
        count = np.zeros(code.shape, dtype=np.int64)
        for i in range(off.size):
            count += (code >> i) & 1
        part &= count >= order + 2
    if part.any():
        tt, jj = np.nonzero(part)
        uniq, inv = np.unique(code[tt, jj], return_inverse=True)
        kern = _pattern_kernels(uniq, off, order)[inv.reshape(-1)]  # (m, W), 0 at invalid offsets
        idx = np.clip(tt[:, None] + off[None, :], 0, f - 1)
        vals = xz[idx, jj[:, None]]  # (m, W, 3)
        out[tt, jj] = np.einsum("mw,mwc->mc", kern, vals)
    return out


def smooth_last(pos_buf: np.ndarray, valid_buf: np.ndarray, window: int, order: int) -> np.ndarray:
    """Streaming form: the causal fit for the last frame of a buffer of the last ``window``
    frames (oldest first): the batch causal computation on the buffer, so the two agree."""
    return smooth_fused(pos_buf, valid_buf, window, order, centered=False)[-1]


# -- Kalman baseline (ref. [15]) ---------------------------------------------------------

def kalman_measurements(x: np.ndarray, valid: np.ndarray, meas_var: float
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One update per frame and joint from the valid sensors: their mean and variance R / n
    (independent sensors). x (..., s, j, 3), valid (..., s, j) -> (seen (..., j), z (..., j, 3)
    zero where unseen, r (..., j))."""
    n = valid.sum(axis=-2)
    seen = n > 0
    nn = np.maximum(n, 1)
    z = where_xyz(valid, x, 0.0).sum(axis=-3) / nn[..., None]
    return seen, z, meas_var / nn


class KalmanState:
    """Per-joint constant-velocity filter state, shared by the batch and streaming forms.

    Per joint: position and velocity per axis (j, 3); the covariance depends only on the
    measurement counts, so one 2x2 (p00, p01, p11) per joint serves all three axes. Positions
    are kept finite (0 before a track starts) so that masks can be multiplications.
    """

    def __init__(self, n_joints: int, p: KalmanParams) -> None:
        self.p = p
        self.pos = np.zeros((n_joints, 3))
        self.vel = np.zeros((n_joints, 3))
        self.p00 = np.zeros(n_joints)
        self.p01 = np.zeros(n_joints)
        self.p11 = np.zeros(n_joints)
        self.last_seen = np.full(n_joints, np.iinfo(np.int64).min // 2, dtype=np.int64)
        self.t_prev: int | None = None

    def advance(self, dt: float, seen: np.ndarray, restart: np.ndarray, z: np.ndarray, r: np.ndarray
                ) -> np.ndarray:
        """Predict by ``dt`` seconds, update the joints seen and not restarting, (re)start the
        others seen at their measurement. Returns the state's positions (j, 3) (not a copy)."""
        p = self.p
        q = p.accel_psd
        p00 = self.p00 + 2 * dt * self.p01 + dt * dt * self.p11 + q * dt**3 / 3
        p01 = self.p01 + dt * self.p11 + q * dt * dt / 2
        p11 = self.p11 + q * dt
        pos = self.pos + dt * self.vel
        upd = (seen & ~restart).astype(np.float64)
        sden = p00 + r
        k0 = p00 / sden * upd
        k1 = p01 / sden * upd
        innov = (z - pos) * upd[:, None]
        pos += k0[:, None] * innov
        vel = self.vel + k1[:, None] * innov
        n00 = (1 - k0) * p00
        n01 = (1 - k0) * p01
        n11 = p11 - k1 * p01
        if restart.any():
            rs = restart[:, None]
            pos = np.where(rs, z, pos)
            vel = np.where(rs, 0.0, vel)
            n00 = np.where(restart, r, n00)
            n01 = np.where(restart, 0.0, n01)
            n11 = np.where(restart, p.init_vel_var, n11)
        self.pos, self.vel, self.p00, self.p01, self.p11 = pos, vel, n00, n01, n11
        return pos

    def step(self, t_ns: int, x: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """One frame. x (s, j, 3), valid (s, j). Returns fused (j, 3), NaN where unseen.

        A joint restarts its track when seen for the first time or after more than
        ``max_gap_s`` unseen (its state is not used meanwhile)."""
        dt = 0.0 if self.t_prev is None else (t_ns - self.t_prev) * 1e-9
        self.t_prev = t_ns
        seen, z, r = kalman_measurements(x, valid, self.p.meas_var_m2)
        restart = seen & ((t_ns - self.last_seen) * 1e-9 > self.p.max_gap_s)
        pos = self.advance(dt, seen, restart, z, r)
        self.last_seen = np.where(seen, t_ns, self.last_seen)
        out = pos.copy()
        out[~seen] = np.nan
        return out


def kalman_fuse(t_ns: np.ndarray, x: np.ndarray, valid: np.ndarray, p: KalmanParams,
                state: KalmanState | None = None) -> np.ndarray:
    """Forward (causal) filter over the whole series. Returns fused (f, j, 3).

    The per-frame measurements and track restarts are computed for all frames at once (the
    same arithmetic as :meth:`KalmanState.step`); only the recursion loops over frames.
    ``state``: the filter after the frame before ``t_ns[0]`` (a time chunk: the previous
    chunk's), advanced in place to the last frame; None = a fresh filter (the session start)."""
    f, j = x.shape[0], x.shape[2]
    seen, z, r = kalman_measurements(x, valid, p.meas_var_m2)
    t = np.asarray(t_ns, dtype=np.int64)
    ks = KalmanState(j, p) if state is None else state
    last = np.maximum.accumulate(np.vstack([ks.last_seen[None], np.where(seen, t[:, None], ks.last_seen)]), axis=0)
    restart = seen & ((t[:, None] - last[:-1]) * 1e-9 > p.max_gap_s)
    dts = np.diff(t, prepend=t[:1] if ks.t_prev is None or not f else np.int64(ks.t_prev)) * 1e-9
    out = np.empty((f, j, 3))
    for k in range(f):
        out[k] = ks.advance(float(dts[k]), seen[k], restart[k], z[k], r[k])
    if f:
        ks.last_seen = last[-1].copy()
        ks.t_prev = int(t[-1])
    out[~seen] = np.nan
    return out
