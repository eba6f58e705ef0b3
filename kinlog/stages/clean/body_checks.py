"""Per-sample checks of one sensor's body beyond the paper: tracking state, bone lengths, a
joint on its left/right twin, a joint on the wrong side of the body.

Positions float64 (n_frames, n_joints, 3) in the sensor frame (metres), ``ok`` bool
(n_frames, n_joints) = samples still accepted.
"""

from __future__ import annotations

import numpy as np

from kinlog.joints import JointSet
from kinlog.stages.clean.arrays import nan_median_last, norm3
from kinlog.stages.clean.params import BoneParams, TrackingParams
from kinlog.stages.clean.region import lateral_axis
from kinlog.types import TrackingState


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
    n_valid = _per_joint(both, a, b, j)
    n_bad = _per_joint(badb, a, b, j)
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


def _per_joint(flags: np.ndarray, a: np.ndarray, b: np.ndarray, n_joints: int) -> np.ndarray:
    """float64 (n, J): per frame and joint, how many of its bones (ends ``a``, ``b`` int (nb,))
    have ``flags`` bool (n, nb) set. Column by column on the transposed flags: exact counts
    like the incidence product ``flags @ incidence``, without a BLAS call (whose threads cost
    more than this product on a busy two-core machine)."""
    ft = np.ascontiguousarray(flags.T)
    out = np.zeros((n_joints, flags.shape[0]))
    for k in range(ft.shape[0]):
        out[a[k]] += ft[k]
        out[b[k]] += ft[k]
    return out.T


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
    d = pos - pel[:, None]
    # (n, J), NaN where missing: the sum over the coordinates written out (a reduction over
    # a length-3 axis is slow)
    off = d[..., 0] * lat[:, None, 0] + d[..., 1] * lat[:, None, 1] + d[..., 2] * lat[:, None, 2]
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
