"""Accuracy against an external reference skeleton (marker-based motion capture, or any
ground truth with its own clock and frame): alignment, joint errors and gait agreement.

A reference is a ``ReferenceSeries``: times int64 ns on its own clock, joint positions
float64 (n, J, 3) metres in its own (lab) frame, a valid mask and the joints' names (kinlog
joint names, e.g. Kinect v2's ``KneeLeft``; names the series' joint set does not have are
left out).

Alignment, the way align brings a sensor to the reference sensor: the clock offset (and drift)
of the reference's clock relative to the fused timeline from the pose-invariant inter-joint
distances (``kinlog.stages.align.timesync.estimate_clock``), then the reference resampled
onto the fused timeline (``resample``), then the rigid transform reference frame -> fused
frame (``rigid.fit_rigid``, robust, with per-joint offsets: a mocap joint centre and a Kinect
joint are not the same point). Either can be given instead. The transform is fitted
against one series (the kinlog fusion) and then used for every series on that timeline
(the other fusions, each aligned sensor, the simulator's truth).

Errors of a series (n_frames, n_joints, 3) against the aligned reference, over the
joint-frames where both have a value: per-joint RMSE of the distance, per-joint bias (the
norm of the mean error vector), and the overall RMSE.

Gait agreement: the stride tables (``kinlog.metrics.gait_events``) of the series and of the
reference are paired stride by stride (same side, heel strikes within ``PAIR_S``); per gait
parameter the Bland-Altman statistics and ICC(2,1) of the pairs
(``kinlog.metrics.agreement``). The knee-flexion curve RMSE of a stride is the RMSE between
the two knee flexion curves, each low-passed as the stride table's
(``gait_events.filtered_knee_flexion``) and time-normalised to 101 points over the
reference's stride.

Pure numpy: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.errors import InputError
from kinlog.joints import JointSet
from kinlog.metrics.agreement import agreement
from kinlog.metrics.gait_events import StrideTable, filtered_knee_flexion, stride_table
from kinlog.stages.align.params import RigidParams, TimeSyncParams
from kinlog.stages.align.resample import resample
from kinlog.stages.align.rigid import fit_rigid
from kinlog.stages.align.timesync import ClockFit, estimate_clock
from kinlog.types import RigidTransform, Skeletons, TrackingState

PAIR_S = 0.2  # two strides are the same stride when their heel strikes are this close
# the gait parameters whose agreement is reported (stride-table keys, plus the knee curve)
AGREEMENT_PARAMETERS = ("step_width_m", "step_length_m", "stride_time_s", "cadence_steps_per_min",
                        "knee_flexion_range_deg", "knee_flexion_curve_rmse_deg")
CURVE_POINTS = 101


@dataclass(frozen=True)
class ReferenceSeries:
    """An external reference: ``t_ns`` int64 (n,) on its own clock, ``positions`` float64
    (n, J, 3) metres in its own frame, ``valid`` bool (n, J), ``joints`` the J joint names."""

    t_ns: np.ndarray
    positions: np.ndarray
    valid: np.ndarray
    joints: tuple[str, ...]
    source: str = "reference"

    def __post_init__(self) -> None:
        n = len(self.t_ns)
        if self.positions.shape != (n, len(self.joints), 3) or self.valid.shape != (n, len(self.joints)):
            raise InputError(f"{self.source}: reference shapes disagree: t {n}, positions {self.positions.shape}, "
                             f"valid {self.valid.shape}, {len(self.joints)} joint names")


def reference_skeletons(ref: ReferenceSeries, js: JointSet) -> Skeletons:
    """The reference in ``js``'s joint order (its joints ``js`` lacks dropped, the ones it
    lacks missing), every value TRACKED, frame ``"reference"``.

    Raises:
        InputError: no joint name in common with ``js``, or fewer than two frames.
    """
    idx = {n: i for i, n in enumerate(ref.joints)}
    common = [j for j, n in enumerate(js.joints) if n in idx]
    if not common:
        raise InputError(f"{ref.source}: no joint of the reference ({', '.join(ref.joints[:6])} ...) is in the "
                         f"{js.name} joint set")
    n = len(ref.t_ns)
    if n < 2:
        raise InputError(f"{ref.source}: {n} reference frames")
    pos = np.full((n, len(js), 3), np.nan)
    for j in common:
        k = idx[js.joints[j]]
        pos[:, j] = np.where(ref.valid[:, k, None], ref.positions[:, k], np.nan)
    order = np.argsort(ref.t_ns, kind="stable")
    sk = Skeletons.from_positions(ref.source, np.asarray(ref.t_ns, dtype=np.int64)[order], pos[order], "reference", js)
    return sk.with_(state=np.where(sk.valid, TrackingState.TRACKED, TrackingState.NOT_TRACKED).astype(np.uint8))


@dataclass(frozen=True, eq=False)
class ReferenceAlignment:
    """How the reference was brought onto the fused timeline and frame.

    ``clock``: reference host clock relative to the fused timeline (``ClockFit``);
    ``transform``: reference frame -> fused frame; ``clock_method``/``transform_method``:
    ``"estimated"`` or ``"given"``; ``fit_rms_m``: RMS residual of the rigid fit (or of the
    given transform) over the pairs; ``against``: the series it was estimated against;
    ``on_timeline``: the reference on the fused timeline in the fused frame (Skeletons).
    """

    clock: ClockFit
    transform: RigidTransform
    clock_method: str
    transform_method: str
    fit_rms_m: float
    against: str
    on_timeline: Skeletons


def _given_clock(ref: Skeletons, offset_ns: int) -> ClockFit:
    return ClockFit(int(offset_ns), 0.0, int(ref.t_ns[0]), method="given")


def align_reference(ref: Skeletons, target: Skeletons, *, clock_offset_ns: int | None = None,
                    transform: RigidTransform | None = None, timesync: TimeSyncParams | None = None,
                    rigid: RigidParams | None = None, max_gap_s: float = 0.1) -> ReferenceAlignment:
    """Clock and rigid transform of ``ref`` (``reference_skeletons``) against ``target`` (a
    fused series: its timeline and frame), estimated unless given.

    clock_offset_ns: reference host time - target time (no drift), when known.
    transform: reference frame -> target frame, when known.
    Raises:
        StageError: the clock or the transform cannot be estimated (no clear peak, too few
            pairs, degenerate motion: the messages of align's functions, naming the reference).
    """
    ts = timesync or TimeSyncParams(tracked_only=False)
    rp = rigid or RigidParams(tracked_only=False)
    if clock_offset_ns is None:
        clock, clock_method = estimate_clock(target, ref, ts, max_gap_s=max_gap_s), "estimated"
    else:
        clock, clock_method = _given_clock(ref, clock_offset_ns), "given"
    on = resample(ref, target.t_ns, clock, max_gap_s)
    ok = on.valid & target.valid & np.isfinite(target.positions).all(axis=2)
    src, dst = on.positions[ok], target.positions[ok]
    if transform is None:
        joint = np.broadcast_to(np.arange(on.n_joints), ok.shape)[ok]
        fit = fit_rigid(src, dst, rp, name=ref.sensor, n_frames=int(ok.any(axis=1).sum()), joint=joint)
        tf, tf_method = fit.transform, "estimated"
    else:
        tf, tf_method = transform, "given"
    res = np.linalg.norm(tf.apply(src) - dst, axis=1)
    placed = on.with_(positions=tf.apply(on.positions), frame=target.frame)
    rms = float(np.sqrt(np.mean(res**2))) if res.size else float("nan")
    return ReferenceAlignment(clock, tf, clock_method, tf_method, rms, target.sensor, placed)


def joint_errors(sk: Skeletons, ref_on: Skeletons) -> dict[str, object]:
    """Errors of ``sk`` against the aligned reference (same timeline and frame).

    Returns {"rmse_m": float, "per_joint_rmse_m": {joint: float}, "per_joint_bias_m": {joint:
    float}, "n": joint-frames compared}; NaN for a joint never compared, only the joints the
    reference has are listed.
    Raises:
        InputError: the two series are not on the same timeline.
    """
    if not np.array_equal(sk.t_ns, ref_on.t_ns):
        raise InputError(f"{sk.sensor}: not on the reference's timeline")
    ok = sk.valid & ref_on.valid & np.isfinite(sk.positions).all(axis=2)
    err = np.where(ok[..., None], sk.positions - ref_on.positions, np.nan)
    d2 = np.where(ok, (err**2).sum(axis=2), np.nan)
    has = np.asarray(ref_on.valid.any(axis=0))
    per_rmse: dict[str, float] = {}
    per_bias: dict[str, float] = {}
    for j, name in enumerate(sk.joint_set.joints):
        if not has[j]:
            continue
        if ok[:, j].any():
            per_rmse[name] = float(np.sqrt(np.nanmean(d2[:, j])))
            per_bias[name] = float(np.linalg.norm(np.nanmean(err[:, j], axis=0)))
        else:
            per_rmse[name] = per_bias[name] = float("nan")
    total = float(np.sqrt(np.nanmean(d2))) if ok.any() else float("nan")
    return {"rmse_m": total, "per_joint_rmse_m": per_rmse, "per_joint_bias_m": per_bias, "n": int(ok.sum())}


def _masked(sk: Skeletons) -> np.ndarray:
    return np.where(sk.valid[..., None], sk.positions, np.nan)


def pair_strides(a: StrideTable, b: StrideTable, max_s: float = PAIR_S) -> tuple[np.ndarray, np.ndarray]:
    """(index into ``a``, index into ``b``) of the strides that are the same stride: same side,
    heel strikes within ``max_s``; each stride of ``b`` is paired at most once (the nearest)."""
    ia, ib = [], []
    used: set[int] = set()
    for i in range(len(b)):
        same = np.flatnonzero(a.side == b.side[i])
        if same.size == 0:
            continue
        d = np.abs(a.start_ns[same] - b.start_ns[i]) / 1e9
        k = int(same[np.argmin(d)])
        if d.min() <= max_s and k not in used:
            used.add(k)
            ia.append(k)
            ib.append(i)
    return np.asarray(ia, dtype=np.int64), np.asarray(ib, dtype=np.int64)


def _cycle(t_ns: np.ndarray, x: np.ndarray, a: int, b: int, margin_ns: int = 100_000_000) -> np.ndarray:
    """x over [a, b] time-normalised to CURVE_POINTS (frames up to ``margin_ns`` outside
    bracket the ends); NaN when under 80 % of the frames inside have a value."""
    sel = (t_ns >= a) & (t_ns <= b)
    near = (t_ns >= a - margin_ns) & (t_ns <= b + margin_ns) & np.isfinite(x)
    if sel.sum() < 5 or (sel & np.isfinite(x)).sum() < 0.8 * sel.sum():
        return np.full(CURVE_POINTS, np.nan)
    return np.interp(np.linspace(a, b, CURVE_POINTS), t_ns[near].astype(np.float64), x[near], left=np.nan,
                     right=np.nan)


def _flexions(sk: Skeletons, ref_t_ns: np.ndarray, ref_pos: np.ndarray) -> tuple[dict, dict]:
    """side -> low-passed knee flexion (``filtered_knee_flexion``) of ``sk`` and of the reference."""
    js = sk.joint_set
    return ({s: filtered_knee_flexion(sk.t_ns, _masked(sk), js, s) for s in ("left", "right")},
            {s: filtered_knee_flexion(ref_t_ns, ref_pos, js, s) for s in ("left", "right")})


def knee_curve_rmse(sk: Skeletons, ref_t_ns: np.ndarray, ref_pos: np.ndarray, strides: StrideTable,
                    js: JointSet) -> np.ndarray:
    """float64 (len(strides),): RMSE (deg) between the knee flexion curves of ``sk`` and of
    the reference over each reference stride (its own leg), time-normalised; NaN where a
    curve covers less than 80 % of the stride."""
    own, ref = _flexions(sk, ref_t_ns, ref_pos)
    out = np.full(len(strides), np.nan)
    for i in range(len(strides)):
        s, a, b = str(strides.side[i]), int(strides.start_ns[i]), int(strides.end_ns[i])
        ca, cb = _cycle(sk.t_ns, own[s], a, b), _cycle(ref_t_ns, ref[s], a, b)
        if np.isfinite(ca).all() and np.isfinite(cb).all():
            out[i] = float(np.sqrt(np.mean((ca - cb) ** 2)))
    return out


@dataclass
class ReferenceGait:
    """The reference's strides on the target clock, for pairing with every series."""

    t_ns: np.ndarray
    positions: np.ndarray
    strides: StrideTable


def reference_gait(ref: Skeletons, alignment: ReferenceAlignment) -> ReferenceGait:
    """The reference's own stride table at its own rate, its times on the fused timeline."""
    t = np.rint(alignment.clock.to_reference(ref.t_ns)).astype(np.int64)
    pos = _masked(ref)
    return ReferenceGait(t, pos, stride_table(t, pos, ref.joint_set))


def paired_values(sk: Skeletons, rg: ReferenceGait) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """parameter -> (values of ``sk``, values of the reference), float64 (n_pairs,) each, over
    the paired strides (``AGREEMENT_PARAMETERS`` except the knee curve)."""
    own = stride_table(sk.t_ns, _masked(sk), sk.joint_set)
    ia, ib = pair_strides(own, rg.strides)
    return {p: (own.values[p][ia], rg.strides.values[p][ib]) for p in AGREEMENT_PARAMETERS
            if p != "knee_flexion_curve_rmse_deg"}


def gait_agreement(sk: Skeletons, rg: ReferenceGait,
                   pairs: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> dict[str, dict[str, float | int]]:
    """parameter -> ``Agreement.as_dict()`` of ``sk``'s strides against the reference's
    (``AGREEMENT_PARAMETERS``; ``pairs`` from ``paired_values`` when already computed). The
    knee flexion curve is compared point by point: its entry holds the Bland-Altman
    statistics and ICC of the pooled time-normalised curve points (``n_points``), ``n``
    strides, and ``rmse_mean`` / ``rmse_sd`` of the per-stride RMSE."""
    pairs = pairs if pairs is not None else paired_values(sk, rg)
    out: dict[str, dict[str, float | int]] = {p: agreement(a, b).as_dict() for p, (a, b) in pairs.items()}
    out["knee_flexion_curve_rmse_deg"] = _curve_agreement(sk, rg)
    return out


def _curve_agreement(sk: Skeletons, rg: ReferenceGait) -> dict[str, float | int]:
    js = sk.joint_set
    rm = knee_curve_rmse(sk, rg.t_ns, rg.positions, rg.strides, js)
    own, ref = _flexions(sk, rg.t_ns, rg.positions)
    a_pts, b_pts = [], []
    for i in np.flatnonzero(np.isfinite(rm)):
        s, a, b = str(rg.strides.side[i]), int(rg.strides.start_ns[i]), int(rg.strides.end_ns[i])
        a_pts.append(_cycle(sk.t_ns, own[s], a, b))
        b_pts.append(_cycle(rg.t_ns, ref[s], a, b))
    pooled = agreement(np.concatenate(a_pts), np.concatenate(b_pts)) if a_pts else agreement(np.zeros(0), np.zeros(0))
    ok = rm[np.isfinite(rm)]
    d = pooled.as_dict()
    d.update({"n": int(ok.size), "n_points": pooled.n, "rmse_mean": float(ok.mean()) if ok.size else float("nan"),
              "rmse_sd": float(ok.std(ddof=1)) if ok.size > 1 else float("nan")})
    return d
