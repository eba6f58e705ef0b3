"""Checks beyond the paper: tracking state, velocity spikes, bone lengths, leg-swap correction.

Every function works on one sensor's subject series: positions float64 (n_frames, n_joints, 3)
in the sensor frame (metres), ``ok`` bool (n_frames, n_joints) = samples still accepted.
"""

from __future__ import annotations

import numpy as np

from kinlog.joints import JointSet
from kinlog.stages.clean.params import BoneParams, LegSwapParams, TrackingParams, VelocityParams
from kinlog.stages.clean.region import lateral_axis
from kinlog.types import TrackingState


def finite3(a: np.ndarray) -> np.ndarray:
    """bool (...,): all three coordinates finite (the same as ``np.isfinite(a).all(axis=-1)``
    for a last axis of 3, without the slow reduction over a length-3 axis)."""
    return np.isfinite(a[..., 0]) & np.isfinite(a[..., 1]) & np.isfinite(a[..., 2])


def norm3(a: np.ndarray) -> np.ndarray:
    """Euclidean norm over a last axis of 3, float64 (...,): the same value as
    ``np.linalg.norm(a, axis=-1)`` (same summation order), without the reduction."""
    return np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1] + a[..., 2] * a[..., 2])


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
    p = np.where(ok[:, :, None], pos, np.nan)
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
    ref = _nan_median_few(nbrs) if len(nbrs) <= 4 else nan_median_last(np.stack(nbrs, axis=-1))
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
    fin3 = fin[:, :, None]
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
    cc = c[:, :, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = np.where(cc >= 3, (tot - hi - lo) / np.maximum(cc - 2, 1), tot / np.maximum(cc, 1))
    ref[c == 0] = np.nan
    d = pos - ref
    return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2), gaps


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


def _nan_median_few(arrays: list[np.ndarray]) -> np.ndarray:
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


def velocity_spikes(pos: np.ndarray, ok: np.ndarray, t_ns: np.ndarray, params: VelocityParams,
                    resid: np.ndarray | None = None, gap: np.ndarray | None = None) -> np.ndarray:
    """bool (n, J): accepted samples farther from their neighbours' median than
    ``max_speed_mps * gap + noise_m`` (a single-frame spike)."""
    if resid is None or gap is None:
        resid, gap = temporal_reference(pos, ok, t_ns, params.window)
    with np.errstate(invalid="ignore"):
        return ok & np.isfinite(resid) & (resid > params.max_speed_mps * gap + params.noise_m)


def tracking_rejects(state: np.ndarray, ok: np.ndarray, params: TrackingParams,
                     resid: np.ndarray | None = None) -> np.ndarray:
    """bool (n, J): accepted samples rejected on their Kinect tracking state (see TrackingParams)."""
    bad = np.zeros(ok.shape, dtype=bool)
    if params.not_tracked:
        bad |= state == TrackingState.NOT_TRACKED
    inferred = state == TrackingState.INFERRED
    if params.inferred == "reject":
        bad |= inferred
    elif params.inferred == "evidence" and resid is not None:
        with np.errstate(invalid="ignore"):
            bad |= inferred & (resid > params.inferred_residual_m)
    return bad & ok


def bone_rejects(pos: np.ndarray, ok: np.ndarray, js: JointSet, params: BoneParams) -> tuple[np.ndarray, np.ndarray]:
    """Bone-length consistency within each frame against the sensor's median bone lengths.

    Returns:
        (bool (n, J) joints to reject, float64 (n_bones,) median bone lengths in metres)
    """
    n, j, _ = pos.shape
    bi = js.bone_index
    a, b = bi[:, 0], bi[:, 1]
    both = ok[:, a] & ok[:, b]
    length = norm3(pos[:, a] - pos[:, b])
    length = np.where(both, length, np.nan)
    med = nan_median_last(length.T.copy())  # per bone, over the frames with both ends accepted
    tol = np.maximum(params.rel_tol * med, params.abs_tol_m)
    with np.errstate(invalid="ignore"):
        badb = both & (np.abs(length - med) > tol)  # (n, nb)
    # per joint: bones touching it (valid ones) and bad ones among them
    # bone -> joint incidence (nb, J): a product instead of np.add.at (much faster)
    inc = np.zeros((len(bi), j))
    inc[np.arange(len(bi)), a] += 1.0
    inc[np.arange(len(bi)), b] += 1.0
    n_valid = both.astype(np.float64) @ inc
    n_bad = badb.astype(np.float64) @ inc
    frac = np.divide(n_bad, n_valid, out=np.zeros_like(n_bad), where=n_valid > 0)
    rej = (n_bad > 0) & (frac >= params.min_bad_fraction)
    # a joint with a single bone (leaf) and its neighbour: blame the leaf only when the
    # neighbour's other bones are fine, and never both ends of one lone bad bone
    deg = np.bincount(bi.ravel(), minlength=j)
    for k in range(len(bi)):
        u, v = int(a[k]), int(b[k])
        for leaf, other in ((u, v), (v, u)):
            if deg[leaf] != 1:
                continue
            hit = badb[:, k]
            other_only = hit & (n_bad[:, other] == 1) & (n_valid[:, other] >= 2)
            rej[:, leaf] |= other_only
            rej[:, other] &= ~other_only
            lone = hit & (n_valid[:, other] <= 1)  # nothing to tell which end is wrong
            rej[:, leaf] |= lone
    return rej & ok, med


def twin_rejects(pos: np.ndarray, ok: np.ndarray, state: np.ndarray, js: JointSet, max_dist_m: float
                 ) -> np.ndarray:
    """Superposed twins: a joint lying on its left/right twin (Kinect snapped a hidden limb
    onto the visible one; the paper: "joints ... close to each other or even superposed").

    For each twin pair whose median separation in this sensor exceeds ``3 * max_dist_m``, a
    frame where both are accepted and closer than ``max_dist_m`` is a superposition. The
    INFERRED one of the two is blamed; when both have the same state, the one this sensor
    reports as INFERRED more often over the session (the far side of a side view); when that
    ties too, both.

    Returns:
        bool (n, J), samples to reject (reason STRUCTURE).
    """
    n, j, _ = pos.shape
    bad = np.zeros((n, j), dtype=bool)
    mir = np.asarray(js.mirror)
    inferred = state == TrackingState.INFERRED
    rate = np.where(ok, inferred, False).sum(axis=0) / np.maximum(ok.sum(axis=0), 1)
    pa = np.array([a for a in range(j) if int(mir[a]) > a], dtype=np.intp)
    if pa.size == 0 or n == 0:
        return bad
    pb = mir[pa]
    both = ok[:, pa] & ok[:, pb]
    dv = pos[:, pa] - pos[:, pb]
    d = np.sqrt(dv[..., 0] ** 2 + dv[..., 1] ** 2 + dv[..., 2] ** 2)  # (n, pairs)
    med = nan_median_last(np.where(both, d, np.nan).T.copy())
    live = (both.sum(axis=0) >= 3) & (med > 3 * max_dist_m)
    with np.errstate(invalid="ignore"):
        hit = both & (d < max_dist_m) & live[None]
    ia, ib = inferred[:, pa], inferred[:, pb]
    same = hit & (ia == ib)
    ra, rb = rate[pa][None], rate[pb][None]
    blame_a = (hit & ia & ~ib) | (same & (ra >= rb))
    blame_b = (hit & ib & ~ia) | (same & (rb >= ra))
    bad[:, pa] |= blame_a
    bad[:, pb] |= blame_b
    return bad


def lateral_rejects(pos: np.ndarray, ok: np.ndarray, state: np.ndarray, js: JointSet, tol_m: float,
                    lat: np.ndarray | None = None) -> np.ndarray:
    """Lateral-offset consistency: a sided joint must keep its usual distance from the
    sagittal plane (body symmetry), within ``tol_m``.

    The lateral offset of joint j is ``o_j = (p_j - pelvis) . lateral`` (``region.lateral_axis``).
    Its expected value is the median over the session of its twin's mirrored offset ``-o_twin``
    over the frames where the twin is TRACKED (the body is left/right symmetric on average over
    a gait cycle; the twin is the joint the sensor sees when this one is hidden), else of its
    own TRACKED offsets. A hidden limb snapped onto the other side, or drifted towards a side
    sensor, leaves that band. Only samples the Kinect did not report as TRACKED are judged
    (the visible ones are where the band comes from; their spread is arm swing and noise).

    Returns:
        bool (n, J), samples to reject (reason STRUCTURE).
    """
    n, j, _ = pos.shape
    bad = np.zeros((n, j), dtype=bool)
    if n == 0:
        return bad
    lat = lateral_axis(pos, js) if lat is None else lat
    pel = pos[:, _pelvis_index(js)]
    off = ((pos - pel[:, None]) * lat[:, None]).sum(axis=2)  # (n, J); NaN where missing
    tracked = ok & (state == TrackingState.TRACKED) & np.isfinite(off)
    mir = np.asarray(js.mirror)
    n_tr = tracked.sum(axis=0)
    med = nan_median_last(np.where(tracked, off, np.nan).T.copy())  # per joint, TRACKED offsets
    expect = np.where(n_tr[mir] >= 10, -med[mir], np.where(n_tr >= 10, med, np.nan))
    judged = (mir != np.arange(j)) & np.isfinite(expect)
    with np.errstate(invalid="ignore"):
        bad = ok & (state != TrackingState.TRACKED) & (np.abs(off - expect[None]) > tol_m) & judged[None]
    return bad


def _pelvis_index(js: JointSet) -> int:
    for name in ("SpineBase", "PELVIS"):
        if js.has(name):
            return js.index(name)
    return 0


def leg_pairs(js: JointSet) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) indices of the joints ``leg_mirror`` swaps."""
    lm = js.leg_mirror
    left = np.array([i for i in range(len(js)) if lm[i] != i and ("Left" in js.joints[i] or "_LEFT" in js.joints[i])],
                    dtype=np.intp)
    return left, lm[left]


def leg_swap_frames(pos: np.ndarray, ok: np.ndarray, js: JointSet, params: LegSwapParams,
                    lat: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames whose leg labels are swapped (to be relabelled with ``joints.leg_mirror``).

    Score per frame: ``sum over leg pairs of ((left - right) . lateral)``, the lateral axis
    being the session's robust shoulder/hip axis (``region.lateral_axis``), which a whole-body
    mirror flips together with the legs, so a mirrored skeleton keeps a positive score. A frame
    is swapped when its score is below ``-min_score_m``; a frame with
    ``|score| <= min_score_m`` (ambiguous: legs crossing in depth, missing joints) takes the
    labelling under which its legs are closer to the previous frame's (already decided) legs.

    Returns:
        (bool (n,) swapped frames, float64 (n,) score in metres, NaN where not computable)
    """
    n = pos.shape[0]
    left, right = leg_pairs(js)
    swapped = np.zeros(n, dtype=bool)
    score = np.full(n, np.nan)
    if left.size == 0 or n == 0:
        return swapped, score
    lat = lateral_axis(pos, js) if lat is None else lat
    both = ok[:, left] & ok[:, right]
    diff = pos[:, left] - pos[:, right]
    with np.errstate(invalid="ignore"):
        proj = (diff * lat[:, None]).sum(axis=2)
    proj = np.where(both, proj, 0.0)
    cnt = both.sum(axis=1)
    score = np.where(cnt > 0, proj.sum(axis=1), np.nan)
    with np.errstate(invalid="ignore"):
        swapped = score < -params.min_score_m
        ambiguous = ~(np.abs(score) > params.min_score_m)
    if ambiguous.any() and (~ambiguous).any():
        # continuity: compare the leg joints with the previous frame, as-is vs swapped
        legs = np.concatenate([left, right])
        mir = np.concatenate([right, left])
        for t in np.flatnonzero(ambiguous):
            if t == 0:
                continue
            prev = pos[t - 1][js.leg_mirror] if swapped[t - 1] else pos[t - 1]
            keep = _mean_finite(np.linalg.norm(pos[t, legs] - prev[legs], axis=1))
            swap = _mean_finite(np.linalg.norm(pos[t, mir] - prev[legs], axis=1))
            if np.isfinite(keep) and np.isfinite(swap):
                swapped[t] = swap < keep
            else:
                swapped[t] = swapped[t - 1]
    return swapped, score


def _mean_finite(v: np.ndarray) -> float:
    f = np.isfinite(v)
    return float(v[f].mean()) if f.any() else float("nan")


def apply_leg_swap(pos: np.ndarray, state: np.ndarray, swapped: np.ndarray,
                   js: JointSet) -> tuple[np.ndarray, np.ndarray]:
    """Relabel the legs of the swapped frames (new arrays)."""
    pos = pos.copy()
    state = state.copy()
    lm = js.leg_mirror
    pos[swapped] = pos[swapped][:, lm]
    state[swapped] = state[swapped][:, lm]
    return pos, state
