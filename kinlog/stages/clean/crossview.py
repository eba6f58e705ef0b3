"""Cross-view pass (beyond the paper): a sensor's joint that disagrees with the other sensors.

The per-sensor checks cannot see a joint whose error is as smooth and as small as its noise
(hand tips, thumbs), a limb hidden at mirrored phases on both sides, or a hidden run the
Kinect still reports TRACKED. The other sensors see the same joint at the same time: after
a first clean -> align pass, their calibrations (transform, clock, mirror flag) put every
sensor in the reference frame on one clock, and each sensor's joint-frame is compared with
the consensus of the OTHER sensors there.

For a sensor ``s`` (own raw frames, own labels):

1. every sensor's cleaned samples are relabelled as align does (whole-body mirror from its
   calibration, then per-frame leg swaps) and transformed into the reference frame;
2. each other sensor is interpolated at ``s``'s frame times on the reference clock (align's
   resampling rule: linear between valid samples at most ``max_gap_s`` apart);
3. the consensus is the inverse-variance weighted mean of the others that lie within
   ``max(gate_m, gate_k * scale)`` of the others' coordinate-wise median (``consensus =
   "weighted"``; each sensor-joint's scale = its median deviation from the plain median), or
   that median (``"median"``); at least ``min_others`` (3) others must have the joint and, when
   weighted, agree: the median of two others is their midpoint, which cannot out-vote an error
   in one of them (breakdown point 0), so two agreeing others are not a consensus;
4. ``e = |own - consensus|`` above ``max_dev_m`` (``max_dev_inferred_m`` for a sample the
   Kinect reported INFERRED) -> ``Reason.CROSS_VIEW``. The thresholds are absolute because the
   target is: a gross error is > 10 cm from the truth, and the consensus itself is off by a
   few centimetres (its noise), hence the margin. Optionally (``se_k`` > 0, off by default)
   each sample's threshold also grows by ``se_k`` standard errors of its consensus (from the
   weights of the others that formed it, and ``se_cal_m`` for the calibration);
5. repeated ``rounds`` times, each round's calls left out of the next round's consensus.
   Frames where ``s``'s legs fit the consensus clearly better swapped (align's rule) are
   compared swapped: a leg swap is align's to correct, not an outlier.

Only samples the first pass accepted are judged; nothing is reinstated. With fewer than
``min_others + 1`` sensors nothing is flagged (a warning says so).

Pure numpy (no I/O); the label permutations, the leg-swap rule and the resampling rule are
align's (``kinlog.stages.align``).
"""

from __future__ import annotations

import dataclasses
import logging
import warnings
from typing import Any

import numpy as np

from kinlog.errors import ParameterError
from kinlog.stages.align.facing import leg_swap_frames
from kinlog.stages.align.params import FacingParams
from kinlog.stages.align.resample import Geometry, frame_geometry, interpolate, valid_brackets
from kinlog.stages.align.timesync import ClockFit, calibration_clock
from kinlog.stages.clean.params import CrossViewParams
from kinlog.stages.robust import CHI3_MEDIAN, masked_median
from kinlog.types import Calibration, Reason, Skeletons, TrackingState

log = logging.getLogger(__name__)

__all__ = ["CrossViewInfo", "calibration_clock", "cross_view_deviation", "cross_view_pass", "label_index"]


@dataclasses.dataclass(frozen=True, eq=False)
class CrossViewInfo:
    """Per-sensor evidence of the cross-view pass (own frames, own clean labels).

    Attributes:
        deviation_m: float64 (n_frames, n_joints), ``e`` of the last round (NaN: not compared).
        threshold_m: float64 (2, n_joints), the thresholds used for TRACKED (row 0) and
            INFERRED (row 1) samples (NaN: joint not judged).
        flagged: bool (n_frames, n_joints), the CROSS_VIEW calls.
        se_m: float64 (n_frames, n_joints), the consensus' per-axis standard error of the last
            round (m, calibration error not included; NaN: not compared or median consensus).
            With ``se_k`` > 0 a sample's threshold is its row of ``threshold_m`` plus
            ``se_k * sqrt(se_m**2 + se_cal_m**2)``.
    """

    deviation_m: np.ndarray
    threshold_m: np.ndarray
    flagged: np.ndarray
    se_m: np.ndarray


def label_index(n_frames: int, js_mirror: np.ndarray, js_leg_mirror: np.ndarray, mirrored: bool,
                leg_swaps: np.ndarray | None) -> np.ndarray:
    """int64 (n_frames, n_joints): ``idx[i, k]`` = the clean-label joint that is joint ``k`` of
    the aligned output in frame ``i`` (align relabels ``new[:, k] = old[:, perm[k]]``: first the
    whole-body ``mirror`` when ``mirrored``, then ``leg_mirror`` on the leg-swapped frames)."""
    nj = len(js_mirror)
    base = np.asarray(js_mirror if mirrored else np.arange(nj), dtype=np.int64)
    idx = np.broadcast_to(base, (n_frames, nj)).copy()
    if leg_swaps is not None and np.any(leg_swaps):
        idx[np.asarray(leg_swaps, dtype=bool)] = base[np.asarray(js_leg_mirror)]
    return idx


def _median_others(x: np.ndarray, ok: np.ndarray, min_others: int) -> np.ndarray:
    """Coordinate-wise median over axis 0 of the valid entries: x (m, n, J, 3), ok (m, n, J);
    NaN where fewer than ``min_others`` are valid."""
    med = masked_median(np.moveaxis(x, 0, -3), np.moveaxis(ok, 0, -2))
    med[ok.sum(axis=0) < min_others] = np.nan
    return med


def _weighted_others(x: np.ndarray, ok: np.ndarray, sigma: np.ndarray, params: CrossViewParams,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-variance weighted mean of the others that agree with their median.

    x (m, n, J, 3), ok (m, n, J), sigma (m, J) each other's deviation scale (m). An other
    farther than ``max(gate_m, gate_k * sigma)`` from the median is left out (its own outlier);
    NaN where fewer than ``min_others`` others remain.
    """
    med = _median_others(x, ok, params.min_others)
    d = np.linalg.norm(x - med[None], axis=3)
    sig = np.where(np.isfinite(sigma) & (sigma > 0), sigma, np.nan)[:, None, :]
    with np.errstate(invalid="ignore"):
        inl = ok & (d <= np.maximum(params.gate_m, params.gate_k * sig))
    w = np.where(inl, 1.0 / np.where(np.isfinite(sig), sig, np.inf) ** 2, 0.0)
    sw = w.sum(axis=0)
    cons = (w[..., None] * np.where(inl[..., None], x, 0.0)).sum(axis=0) / np.where(sw > 0, sw, 1.0)[..., None]
    # fewer than min_others agreeing others: no consensus there (the median of two is their
    # midpoint: it cannot out-vote an error in one of them, hence the default of three)
    none = inl.sum(axis=0) < params.min_others
    cons[none] = np.nan
    # per-axis variance of the weighted mean: each other's per-axis sigma is its median 3-D
    # distance / CHI3_MEDIAN (an isotropic Gaussian), so var = 1 / sum(1 / sigma_axis^2)
    var = np.where(sw > 0, CHI3_MEDIAN**-2 / np.where(sw > 0, sw, 1.0), np.nan)
    var[none] = np.nan
    return cons, var


_CHUNK = 8192  # frames per chunk of the (others, frames, joints, 3) temporaries


@dataclasses.dataclass(frozen=True, eq=False)
class Deviation:
    """One sensor against the others' consensus (own frames, clean labels).

    Attributes:
        e: float64 (n_frames, n_joints), |own - consensus| in metres (minus the sensor-joint's
            median offset with ``subtract_offset``); NaN where not compared.
        n_cmp: int64 (n_joints,), frames compared per joint.
        residual: float64 (n_frames, n_joints, 3), own - consensus in the reference frame.
        leg_swaps: bool (n_frames,), frames whose legs were compared relabelled.
        se: float64 (n_frames, n_joints), the consensus' own per-axis standard error (m) from
            the weights of the others that formed it (weighted consensus; NaN otherwise or
            where not compared), calibration error not included.
    """

    e: np.ndarray
    n_cmp: np.ndarray
    residual: np.ndarray
    leg_swaps: np.ndarray
    se: np.ndarray


def cross_view_deviation(
    skeletons: dict[str, Skeletons],
    calibrations: dict[str, Calibration],
    params: CrossViewParams,
    *,
    leg_swaps: dict[str, np.ndarray] | None = None,
    exclude: dict[str, np.ndarray] | None = None,
    sigma: dict[str, np.ndarray] | None = None,
    cache: dict[tuple[str, str], Geometry] | None = None,
) -> dict[str, Deviation]:
    """Deviation of each sensor's joint-frames from the other sensors' consensus.

    Args:
        skeletons: sensor -> cleaned Skeletons (own frame, own host clock, clean labels).
        calibrations: sensor -> Calibration into one common reference (transform, clock,
            ``mirrored``), e.g. a first-pass align of the same session.
        params: CrossViewParams.
        leg_swaps: sensor -> bool (n_frames,), frames to compare with the legs relabelled (as
            align does); None: found here per sensor against the consensus with align's rule
            (``facing.leg_swap_frames``, when ``params.leg_swaps``).
        exclude: sensor -> bool (n_frames, n_joints), samples to leave out of the consensus.
        sigma: sensor -> float64 (n_joints,), each sensor-joint's deviation scale (m) in clean
            labels: the consensus is then the inverse-variance weighted mean of the others that
            agree with the median (``_weighted_others``); None: the plain median.
        cache: a dict kept between calls on the same session (the resampling geometry of
            each pair of sensors, which depends only on the timestamps and clocks).

    Returns:
        sensor -> Deviation. A sensor with fewer than ``min_others`` others: nothing compared.
    """
    names = list(skeletons)
    js = skeletons[names[0]].joint_set
    nj = len(js)
    fp = FacingParams()
    al: dict[str, Skeletons] = {}
    as_other: dict[str, Skeletons] = {}
    idxs: dict[str, np.ndarray] = {}
    clocks: dict[str, ClockFit] = {}
    for s in names:
        sk = skeletons[s]
        cal = calibrations[s]
        idx = label_index(sk.n_frames, js.mirror, js.leg_mirror, cal.mirrored, (leg_swaps or {}).get(s))
        rows = np.arange(sk.n_frames)[:, None]
        ok = sk.valid & np.isfinite(sk.positions).all(axis=2)
        pos = cal.transform.apply(np.where(ok[..., None], sk.positions, np.nan))
        al[s] = sk.with_(positions=pos[rows, idx], valid=ok[rows, idx], reason=sk.reason[rows, idx],
                         state=sk.state[rows, idx], frame=cal.reference)
        # as one of the others: without the excluded samples (the sensor is still judged on all)
        ok_o = ok & ~exclude[s] if exclude is not None and s in exclude else ok
        as_other[s] = al[s] if ok_o is ok else al[s].with_(
            positions=np.where(ok_o[..., None], pos, np.nan)[rows, idx], valid=ok_o[rows, idx])
        idxs[s] = idx
        clocks[s] = calibration_clock(cal, sk.t_ns)
    out: dict[str, Deviation] = {}
    brackets: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    geometry = cache if cache is not None else {}
    for s in names:
        own = al[s]
        n = own.n_frames
        e_cl = np.full((n, nj), np.nan)
        r_cl = np.full((n, nj, 3), np.nan)
        swap = np.zeros(n, dtype=bool) if leg_swaps is None or s not in leg_swaps else np.asarray(leg_swaps[s], bool)
        others = [k for k in names if k != s and al[k].n_frames >= 2]
        if n == 0 or len(others) < params.min_others:
            out[s] = Deviation(e_cl, np.zeros(nj, dtype=np.int64), r_cl, swap, np.full((n, nj), np.nan))
            continue
        target = np.rint(clocks[s].to_reference(own.t_ns)).astype(np.int64)
        for k in others:
            if k not in brackets:
                brackets[k] = valid_brackets(as_other[k].valid)
            if (k, s) not in geometry:
                geometry[(k, s)] = frame_geometry(as_other[k].t_ns, clocks[k], target)
        # each other's scale in ITS aligned labels (its mirror permutation)
        sg = None if sigma is None else np.stack([sigma[k][idxs[k][0]] for k in others])
        cons = np.empty((n, nj, 3))
        var = np.full((n, nj), np.nan)  # per-axis variance of the consensus (weighted only)
        for c0 in range(0, n, _CHUNK):  # chunks of frames: the stacked temporaries stay bounded
            c = slice(c0, min(n, c0 + _CHUNK))
            xs, oks = [], []
            for k in others:
                xk, okk = interpolate(as_other[k].positions, as_other[k].valid, brackets[k], geometry[(k, s)],
                                      params.max_gap_s * 1e9, c)
                xs.append(xk)
                oks.append(okk)
            x, ok = np.stack(xs), np.stack(oks)
            if sg is None:
                cons[c] = _median_others(x, ok, params.min_others)
            else:
                cons[c], var[c] = _weighted_others(x, ok, sg, params)
        own_pos, own_ok, idx = own.positions, own.valid, idxs[s]
        if leg_swaps is None and params.leg_swaps:
            # legs the Kinect swapped in this frame (align would relabel them): compare swapped
            swap, _dk, _ds = leg_swap_frames(own_pos, own_ok, cons, js, fp.leg_swap_margin_m, fp.leg_swap_ratio)
            if swap.any():
                own_pos, own_ok, idx = own_pos.copy(), own_ok.copy(), idx.copy()
                own_pos[swap] = own_pos[swap][:, js.leg_mirror]
                own_ok[swap] = own_ok[swap][:, js.leg_mirror]
                idx[swap] = idx[swap][:, js.leg_mirror]
        res = own_pos - cons
        cmp_ok = own_ok & np.isfinite(res).all(axis=2)
        res[~cmp_ok] = np.nan
        n_cmp = cmp_ok.sum(axis=0)
        if params.subtract_offset:
            res -= np.nan_to_num(_nanmedian0(res))[None]  # (J, 3) the view's systematic offset
        e = np.linalg.norm(res, axis=2)
        rows = np.arange(n)[:, None]
        e_cl[rows, idx] = e  # back to clean labels (idx is a permutation per frame)
        r_cl[rows, idx] = res
        se_cl = np.full((n, nj), np.nan)
        se_cl[rows, idx] = np.sqrt(np.where(cmp_ok, var, np.nan))
        n_cl = np.zeros(nj, dtype=np.int64)
        n_cl[idxs[s][0]] = n_cmp  # joint counts: the mirror permutation (leg swaps are rare)
        out[s] = Deviation(e_cl, n_cl, r_cl, swap, se_cl)
    return out


def _nanmedian0(x: np.ndarray) -> np.ndarray:
    """nanmedian over axis 0, NaN (silently) for all-NaN columns."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(x, axis=0)


def _calls(e: np.ndarray, se: np.ndarray, inferred: np.ndarray, t: np.ndarray,
           params: CrossViewParams) -> np.ndarray:
    """bool (n, J): the samples farther from the consensus than their threshold ``t`` (2, J)
    (row 0 TRACKED, row 1 INFERRED) plus ``se_k`` x the standard error of the consensus
    (its per-axis SE ``se`` combined with ``se_cal_m``)."""
    thr = np.where(inferred, t[1][None], t[0][None])
    if params.se_k > 0:
        tot = np.sqrt(np.nan_to_num(se) ** 2 + params.se_cal_m ** 2)
        thr = thr + params.se_k * tot
    with np.errstate(invalid="ignore"):
        return e > thr


def cross_view_pass(
    results: dict[str, Any],
    calibrations: dict[str, Calibration],
    params: CrossViewParams,
    *,
    leg_swaps: dict[str, np.ndarray] | None = None,
) -> tuple[dict[str, Any], dict[str, CrossViewInfo]]:
    """Add CROSS_VIEW calls to first-pass clean results.

    Args:
        results: sensor -> CleanResult of the first (per-sensor) pass.
        calibrations: sensor -> Calibration of the same session (transform into one reference,
            clock, ``mirrored``); every sensor of ``results`` needs one.
        params: CrossViewParams (``enabled`` is not looked at: calling is asking).
        leg_swaps: sensor -> bool (n_frames,), frames align leg-relabelled (AlignResult.leg_swaps);
            None: found here against the consensus with align's rule.

    Returns:
        (sensor -> updated CleanResult, sensor -> CrossViewInfo). Rejected samples become NaN,
        valid False, ``Reason.CROSS_VIEW``; the unusable flags are kept; the summary gains
        ``cross_view`` and the joints' counts a ``cross_view`` entry (added to ``rejected``).
        With fewer than ``min_others + 1`` sensors: a logged warning, nothing flagged.

    Raises:
        ParameterError when a sensor has no calibration or calibrations disagree on the reference.
    """
    names = list(results)
    missing = [s for s in names if s not in calibrations]
    if missing:
        raise ParameterError(f"clean.cross_view: no calibration for {', '.join(missing)}")
    refs = {calibrations[s].reference for s in names}
    if len(refs) > 1:
        raise ParameterError(f"clean.cross_view: calibrations map into different references {sorted(refs)}")
    sks = {s: results[s].skeletons for s in names}
    nj = len(sks[names[0]].joint_set) if names else 0
    flagged = {s: np.zeros((sks[s].n_frames, nj), dtype=bool) for s in names}
    dev = {s: np.full((sks[s].n_frames, nj), np.nan) for s in names}
    ses = {s: np.full((sks[s].n_frames, nj), np.nan) for s in names}
    thr = {s: np.full((2, nj), np.nan) for s in names}
    swaps = {s: np.zeros(sks[s].n_frames, dtype=bool) for s in names}
    warn = ""
    if len(names) < params.min_others + 1:
        warn = (f"cross-view pass: {len(names)} sensor(s), a consensus needs {params.min_others} others: "
                "nothing flagged")
        log.warning("%s", warn)
    else:
        judged = {s: sks[s].valid & ~results[s].unusable[None] for s in names}
        # round 0: the plain median; it gives each sensor-joint's scale (the weights) and the
        # frames to compare with the legs relabelled
        cache: dict[tuple[str, str], Geometry] = {}
        d0 = cross_view_deviation(sks, calibrations, params, leg_swaps=leg_swaps, cache=cache)
        swaps = {s: d0[s].leg_swaps for s in names}
        sigma = None
        if params.consensus == "weighted":
            sigma = {s: _nanmedian0(np.where(judged[s], d0[s].e, np.nan)) for s in names}
        for _ in range(params.rounds):
            d = cross_view_deviation(sks, calibrations, params, leg_swaps=swaps, exclude=flagged, sigma=sigma,
                                     cache=cache)
            for s in names:
                e = d[s].e
                scale = params.k_scale * _nanmedian0(np.where(judged[s], e, np.nan)) if params.k_scale > 0 \
                    else np.zeros(nj)
                t = np.stack([np.maximum(params.max_dev_m, scale), np.maximum(params.max_dev_inferred_m, scale)])
                t[:, d[s].n_cmp < params.min_frames] = np.nan
                inferred = sks[s].state != TrackingState.TRACKED
                flagged[s] = judged[s] & _calls(e, d[s].se, inferred, t, params)
                dev[s], thr[s], ses[s] = e, t, d[s].se
    out: dict[str, Any] = {}
    info: dict[str, CrossViewInfo] = {}
    for s in names:
        r = results[s]
        sk = r.skeletons
        js = sk.joint_set
        f = flagged[s]
        reason = sk.reason.copy()
        reason[f] = Reason.CROSS_VIEW
        valid = sk.valid & ~f
        pos = np.where(valid[..., None], sk.positions, np.nan)
        summ = dict(r.summary)
        joints = {k: dict(v) for k, v in summ.get("joints", {}).items()}
        for j in np.flatnonzero(f.any(axis=0)):
            jd = joints.setdefault(js.joints[j], {})
            c = int(f[:, j].sum())
            jd["cross_view"] = c
            jd["rejected"] = int(jd.get("rejected", 0)) + c
        summ["joints"] = joints
        summ["cross_view"] = {
            "calls": int(f.sum()), "leg_swap_frames": int(swaps[s].sum()),
            "threshold_mm": {js.joints[j]: round(float(thr[s][0, j]) * 1e3, 1) for j in range(nj)
                             if np.isfinite(thr[s][0, j])},
            "not_judged": [js.joints[j] for j in range(nj) if not np.isfinite(thr[s][0, j])],
        }
        if warn:
            summ["warnings"] = [*summ.get("warnings", []), warn]
        out[s] = dataclasses.replace(r, skeletons=sk.with_(positions=pos, valid=valid, reason=reason), summary=summ)
        info[s] = CrossViewInfo(deviation_m=dev[s], threshold_m=thr[s], flagged=f, se_m=ses[s])
    return out, info
