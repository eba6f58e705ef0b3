"""Batch fusion: ``fuse(aligned, params) -> FuseResult``."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from kinlog.errors import EmptyInputError, StageError
from kinlog.joints import JointSet
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse import registry
from kinlog.stages.fuse.carry import Carry
from kinlog.stages.fuse.consensus import cross_view_check
from kinlog.stages.fuse.params import CvSmootherParams, FuseParams
from kinlog.stages.fuse.smoother import CvSetup
from kinlog.stages.fuse.subset import Subset
from kinlog.types import FusionWeights, Reason, Skeletons, TrackingState

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class FuseResult:
    """What the fuse stage produced.

    Attributes:
        fused: Skeletons ``sensor="fused"`` in the reference frame on the common timeline; a
            joint no sensor gave is NaN + valid False (reason MISSING); ``state`` is TRACKED
            where a tracked sensor contributed, INFERRED where only inferred ones did or where
            two sensors disagreed without a way to tell which is right.
        weights: per frame, sensor and joint: weight used (0 = not used) and variance estimate.
        n_sensors: uint8 (n_frames, n_joints), sensors that contributed.
        method: the method name.
        cross_view: bool (n_frames, n_sensors, n_joints), joints rejected by the cross-view check.
        summary: JSON-able counts (coverage, floored variances, cross-view rejections, ...).
    """

    fused: Skeletons
    weights: FusionWeights
    n_sensors: np.ndarray
    method: str
    cross_view: np.ndarray
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Stacked:
    """The aligned inputs as one array set (see :mod:`methods` for the shapes). ``carry``: set
    when the arrays are one time chunk of a session (:class:`~kinlog.stages.fuse.carry.Carry`:
    where they start, which frames are the chunk's own, the state the methods carry on).
    ``subset``: set when the arrays are some of the sensors of a bigger stack (the leave-one-out;
    :class:`~kinlog.stages.fuse.subset.Subset`)."""

    sensors: tuple[str, ...]
    t_ns: np.ndarray
    x: np.ndarray
    valid: np.ndarray
    state: np.ndarray
    frame: str
    joint_set: JointSet
    carry: Carry | None = None
    subset: Subset | None = None

    def rows(self, r: slice) -> Stacked:
        """The frames ``r`` (views), without a carry."""
        return replace(self, t_ns=self.t_ns[r], x=self.x[r], valid=self.valid[r], state=self.state[r], carry=None,
                       subset=None)

    def take(self, keep: np.ndarray, subset: Subset, joint_set: JointSet) -> Stacked:
        """The sensors ``keep`` (intp, ascending) as :func:`stack` of those sensors alone gives them
        (``joint_set``: the first one's), with ``subset`` (whose ``full`` is this stack)."""
        return Stacked(tuple(self.sensors[i] for i in keep), self.t_ns.copy(), self.x[:, keep], self.valid[:, keep],
                       self.state[:, keep], self.frame, joint_set, subset=subset)


def stack(aligned: dict[str, Skeletons]) -> Stacked:
    """Check the inputs share one timeline, frame and joint set, and stack them.

    Raises:
        EmptyInputError: no sensors.
        StageError: timelines, frames or joint counts differ.
    """
    if not aligned:
        raise EmptyInputError("fuse: no aligned sensors to fuse")
    sensors = tuple(aligned)
    first = aligned[sensors[0]]
    for s in sensors[1:]:
        sk = aligned[s]
        if sk.t_ns.shape != first.t_ns.shape or not np.array_equal(sk.t_ns, first.t_ns):
            msg = f"fuse: sensor {s} is not on the timeline of {sensors[0]} (align puts all on one)"
            raise StageError(msg)
        if sk.frame != first.frame:
            msg = f"fuse: sensor {s} is in frame {sk.frame!r}, {sensors[0]} in {first.frame!r}"
            raise StageError(msg)
        if sk.positions.shape != first.positions.shape:
            msg = f"fuse: sensor {s} has positions {sk.positions.shape}, {sensors[0]} {first.positions.shape}"
            raise StageError(msg)
    x = np.stack([np.asarray(aligned[s].positions, dtype=np.float64) for s in sensors], axis=1)
    valid = np.stack([aligned[s].valid for s in sensors], axis=1).astype(bool)
    # NaN or inf in any coordinate (metres cannot overflow); three strided adds, 5x faster than
    # a reduction over the length-3 axis
    valid &= np.isfinite(x[..., 0] + x[..., 1] + x[..., 2])
    x[~valid] = np.nan  # a fresh array from np.stack: the inputs are not touched
    state = np.stack([aligned[s].state for s in sensors], axis=1).astype(np.uint8)
    return Stacked(sensors, np.asarray(first.t_ns, dtype=np.int64), x, valid, state, first.frame, first.joint_set)


def cv_setup(joint_set: JointSet | None, p: CvSmootherParams, n_joints: int) -> CvSetup:
    """The smoother's per-joint constants (classes, q dt^3 / r, bone groups). Positions whose
    joint count is not the joint set's (hand-made test arrays) get the trunk class and no bones."""
    if joint_set is not None and len(joint_set.joints) == n_joints:
        return CvSetup(tuple(joint_set.joints), joint_set.bone_index, p)
    return CvSetup(tuple(f"joint{i}" for i in range(n_joints)), np.zeros((0, 2), np.intp), p)


def uses_consensus(p: FuseParams) -> bool:
    """Whether the cross-view check runs before ``p.method`` (the method's own rule)."""
    return registry.get(p.method).uses_consensus(p)


def fused_state(state: np.ndarray, w: np.ndarray, ambiguous: np.ndarray) -> np.ndarray:
    """TRACKED where a tracked sensor contributed, INFERRED where only others did or ambiguous."""
    contrib = w > 0
    tracked = (contrib & (state == TrackingState.TRACKED)).any(axis=-2)
    any_c = contrib.any(axis=-2)
    out = np.where(tracked, TrackingState.TRACKED, TrackingState.INFERRED)
    out = np.where(ambiguous & any_c, TrackingState.INFERRED, out)
    return np.where(any_c, out, TrackingState.NOT_TRACKED).astype(np.uint8)


def fuse_stacked(st: Stacked, p: FuseParams, *, centered: bool | None = None, summary: bool = True) -> FuseResult:
    """:func:`fuse` on already stacked arrays (used by the leave-one-out, the benchmarks and the
    time chunks: with ``st.carry`` the result holds the chunk's core frames only). ``summary``
    False: ``FuseResult.summary`` is empty (the leave-one-out reads only the fused joints)."""
    f, s, j = st.valid.shape
    method = registry.get(p.method)
    if method.uses_consensus(p):
        rejected, ambiguous = cross_view_check(st.x, st.valid, st.state, p.consensus)
    else:
        rejected, ambiguous = np.zeros((f, s, j), bool), np.zeros((f, j), bool)
    valid = st.valid & ~rejected
    var, raw_w, n_floored = method.estimate(st, valid, p, centered)
    fused, w, n = m.combine(st.x, valid, raw_w)
    fused, var = method.finish(st, valid, fused, w, n, var, p, centered)
    if st.carry is not None:  # a time chunk: its own frames only
        c = st.carry.core
        st, fused, var, w, n, rejected, ambiguous = (st.rows(c), fused[c], var[c], w[c], n[c], rejected[c],
                                                     ambiguous[c])
        f = st.t_ns.shape[0]
    ok = n > 0
    fused[~ok] = np.nan
    sk = Skeletons(
        sensor="fused", t_ns=st.t_ns.copy(), positions=fused, valid=ok,
        reason=np.where(ok, Reason.OK, Reason.MISSING).astype(np.uint8),
        state=fused_state(st.state, w, ambiguous), correction=np.zeros(f, np.uint8),
        body_id=np.zeros(f, np.uint64), frame=st.frame, joint_set=st.joint_set,
    )
    weights = FusionWeights(sensors=st.sensors, t_ns=st.t_ns.copy(), weights=w, variances=var)
    info = make_summary(st, p, ok, w, rejected, ambiguous, n_floored) if summary else {}
    return FuseResult(fused=sk, weights=weights, n_sensors=n, method=p.method, cross_view=rejected,
                      summary=info)


def make_summary(st: Stacked, p: FuseParams, ok: np.ndarray, w: np.ndarray, rejected: np.ndarray,
                 ambiguous: np.ndarray, n_floored: int) -> dict[str, Any]:
    f, s, j = st.valid.shape
    used = w > 0
    return {
        "method": p.method,
        "sensors": list(st.sensors),
        "reference_frame": st.frame,
        "n_frames": int(f),
        "coverage": float(ok.mean()) if ok.size else 0.0,
        "missing_joint_frames": int((~ok).sum()),
        "floored": int(n_floored),
        "var_floor_m2": p.var_floor_m2,
        "cross_view": {
            "enabled": uses_consensus(p),
            "rejected": {st.sensors[i]: int(rejected[:, i].sum()) for i in range(s)},
            "rejected_by_joint": {st.sensors[i]: rejected[:, i].sum(axis=0).astype(int).tolist() for i in range(s)},
            "ambiguous": int(ambiguous.sum()),
        },
        "mean_weight": {st.sensors[i]: float(w[:, i][used[:, i]].mean()) if used[:, i].any() else 0.0
                        for i in range(s)},
        "used_joint_frames": {st.sensors[i]: int(used[:, i].sum()) for i in range(s)},
    }


def fuse(aligned: dict[str, Skeletons], params: FuseParams) -> FuseResult:
    """Fuse the aligned sensors' skeletons into one.

    Args:
        aligned: sensor -> Skeletons, all in the reference frame on one timeline (same ``t_ns``),
            NaN + valid False where missing or rejected, ``state`` = Kinect tracking state.
        params: FuseParams (``method`` selects the estimator).

    Returns:
        FuseResult; weights are renormalised at every frame over the sensors valid there.

    Raises:
        EmptyInputError: no sensors. StageError: inputs not on one timeline/frame.
        ParameterError: ``single`` with a sensor that is not there.
    """
    st = stack(aligned)
    res = fuse_stacked(st, params)
    log.info("fuse %s: coverage %.3f, floored %d", params.method, res.summary["coverage"], res.summary["floored"])
    return res
