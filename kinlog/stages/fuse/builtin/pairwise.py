"""``kinlog`` (the default): windowed pairwise-difference variances per sensor and joint, the
cross-view check, weights 1 / variance, then the fixed-lag constant-velocity smoother with the
bone-length projection (``kinlog.smoother = "cv"``) or the Savitzky-Golay fit (``"savgol"``).
See docs/fuse.md; the streaming form is :mod:`kinlog.stages.fuse.builtin.pairwise_stream`."""

from __future__ import annotations

import numpy as np

from kinlog.joints import JointSet
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse.builtin.pairwise_stream import PairwiseStream
from kinlog.stages.fuse.core import Stacked, cv_setup
from kinlog.stages.fuse.params import FuseParams, PairwiseVarianceParams
from kinlog.stages.fuse.registry import FrameFuser
from kinlog.stages.fuse.smoother import apply_cv, fused_variance


class Pairwise:
    """The :class:`~kinlog.stages.fuse.registry.FusionMethod` registered as ``kinlog``."""

    streaming = True

    def uses_consensus(self, p: FuseParams) -> bool:
        return p.consensus.enabled

    def estimate(self, st: Stacked, valid: np.ndarray, p: FuseParams, centered: bool | None
                 ) -> tuple[np.ndarray, np.ndarray, int]:
        """Effective variances (inflated by the tracking state when ``state_weights``), 1 / them."""
        start, count = (0, slice(None)) if st.carry is None else (st.carry.start, st.carry.core)
        var, nf = m.pairwise_variances(st.x, valid, p.pairwise_variance, p.var_floor_m2, centered=centered,
                                       start=start, count=count, mom=subset_moments(st, valid))
        eff, w = m.pairwise_raw_weights(var, st.state, p)
        return eff, w, nf

    def finish(self, st: Stacked, valid: np.ndarray, fused: np.ndarray, w: np.ndarray, n: np.ndarray,
               var: np.ndarray, p: FuseParams, centered: bool | None) -> tuple[np.ndarray, np.ndarray]:
        """The smoother of ``p.pairwise_variance.smoother`` over the fused series (the Savitzky-Golay fit
        only when centred or ``smooth_causal``)."""
        k = p.pairwise_variance
        c = k.centered if centered is None else centered
        if k.smoother == "savgol" and k.smooth_frames > 1 and (c or k.smooth_causal):
            fused = m.smooth_fused(fused, n > 0, k.smooth_frames, k.smooth_order, c)
        if k.smoother == "cv":
            cs = cv_setup(st.joint_set, k.cv, valid.shape[-1])
            fvar = fused_variance(w, var, cs.classes, cs.r)
            if st.carry is None:
                fused = apply_cv(fused, n > 0, fvar, cs)
            else:  # a time chunk: the running mean of r goes on from the previous chunk's sums
                sums = {"prefix": st.carry.prev["cv-r"]} if "cv-r" in st.carry.prev else {}
                lead, trail = variance_overlap(k, c)
                fused = apply_cv(fused, n > 0, fvar, cs, start=st.carry.start, sums=sums,
                                 exact=lead + k.update_every, stop=fused.shape[0] - trail)
                if "prefix" in sums:  # r_source = "estimate"
                    st.carry.next["cv-r"] = sums["prefix"]
        return fused, var

    def stream(self, p: FuseParams, sensors: tuple[str, ...], n_joints: int, reference: str,
               joint_set: JointSet | None) -> FrameFuser:
        return PairwiseStream(p, sensors, n_joints, joint_set, self.uses_consensus(p))

    def leave_one_out(self, p: FuseParams, left_out: str, rest: tuple[str, ...], frame: str) -> FuseParams:
        return p

    def overlap(self, p: FuseParams) -> tuple[int, int] | None:
        """(lead, trail) frames for a chunk's frames to equal a whole-session run: the variance
        window (and its block phase), then the smoother's window and, for ``cv``, the causal
        bone-length window and one ``r`` block on top (each stage's inputs must be right
        over its own window). The running mean of ``r`` is carried (``Stacked.carry``)."""
        k = p.pairwise_variance
        lead, trail = variance_overlap(k, k.centered)
        lead += k.update_every + 2
        if k.smoother == "cv":
            h = k.cv.half_window
            return lead + 2 * k.cv.r_every_frames + h + k.cv.bone_window_frames, trail + h
        if k.smoother == "savgol" and k.smooth_frames > 1 and (k.centered or k.smooth_causal):
            if k.centered:
                return lead + k.smooth_frames // 2, trail + k.smooth_frames // 2
            return lead + k.smooth_frames - 1, trail
        return lead, trail


def variance_overlap(k: PairwiseVarianceParams, centered: bool) -> tuple[int, int]:
    """Frames before and after a frame that its variance window spans."""
    w = k.window_frames
    return (w // 2, w - w // 2) if centered else (w, 0)


def subset_moments(st: Stacked, valid: np.ndarray) -> np.ndarray | None:
    """``m.pair_moments(st.x, valid)`` of a leave-one-out fusion (``st.subset``) from the moments
    of all the sensors' pairs before the cross-view check, computed once: this subset's pairs,
    zeroed where the check rejected one of the two (the same floats); None for other stacks and
    for short ones (``m.pair_moments`` computes those another way)."""
    sub = st.subset
    if sub is None or st.carry is not None or st.x.shape[0] <= 64:
        return None
    base = sub.cache.get("pair-moments")
    if base is None:
        base = sub.cache["pair-moments"] = m.pair_moments(sub.full.x, sub.full.valid)
    mom = np.take(base, sub.pair_index(), axis=2)
    tt, ss, jj = np.nonzero(st.valid & ~valid)  # the joint-frames the check rejected
    if tt.size:  # every pair with a rejected sensor: zero, as both-not-valid pairs already are
        pp = m.sensor_pairs(len(st.sensors))[ss]  # (n, s - 1)
        mom[tt[:, None], :, pp, jj[:, None]] = 0.0
    return mom
