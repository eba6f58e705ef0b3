"""Align stage: one timeline and one coordinate frame for all sensors.

``align_session(clean, params, calibrations=None) -> AlignResult`` (pure numpy):

1. facing, absolute: each sensor's mirror score (label-based vs label-free forward,
   :mod:`.facing`); provisionally relabel the sensors that look mirrored;
2. time: each sensor's clock offset and drift vs the reference from pose-invariant
   inter-joint distances (:mod:`.timesync`); a sensor without a clear peak against the
   reference is synchronised through another sensor and the two clocks composed;
3. resample every sensor onto the reference timeline (:mod:`.resample`);
4. facing, relative: fit each sensor to the reference with and without mirrored labels; the
   pairwise relations plus a vote of the absolute scores decide which sensors, the reference
   included, are mirrored;
5. space: robust errors-in-both-sets rigid fit sensor -> reference (:mod:`.rigid`), or the
   transform from a calibration file; sensors with too little overlap with the reference are
   fitted to an already aligned sensor (a spanning tree, ``rigid.chain``);
6. per-frame leg swaps left after clean: each sensor's legs vs the consensus of the others,
   with and without ``leg_mirror``, on the sensor's own frames; relabel, resample, refit.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinlog.errors import EmptyInputError, ParameterError, SchemaError, StageError
from kinlog.stages.align.facing import leg_swap_frames, mirror_score, relabel
from kinlog.stages.align.params import (
    AlignParams,
    FacingParams,
    ResampleParams,
    RigidParams,
    TimeSyncParams,
    params_from_dict,
)
from kinlog.stages.align.reference import AUTO, ReferenceChoice, choose_reference
from kinlog.stages.align.resample import dropped_frames, nominal_period_ns, resample
from kinlog.stages.align.rigid import RigidFit, fit_rigid
from kinlog.stages.align.timesync import (
    ClockFit,
    CoarseLag,
    calibration_clock,
    coarse_lags,
    estimate_clock,
    identity_clock,
)
from kinlog.stages.robust import masked_median
from kinlog.types import Calibration, Correction, Reason, RigidTransform, Skeletons, TrackingState

log = logging.getLogger(__name__)

_CHUNK = 8192  # frames per chunk of the consensus temporaries

__all__ = [
    "AlignParams", "AlignResult", "ClockFit", "FacingParams", "ResampleParams", "RigidParams",
    "TimeSyncParams", "align_session", "compose_clocks", "params_from_dict",
]


@dataclass(frozen=True, eq=False)
class AlignResult:
    """What align produced.

    Attributes:
        aligned: sensor -> Skeletons in the reference frame on the reference timeline
            (``t_ns`` = the reference's ``t_ns``, ``frame`` = reference name).
        calibrations: sensor -> Calibration (the reference gets identity).
        reference: the reference sensor's name.
        summary: JSON-able figures per sensor and totals.
        clocks: sensor -> ClockFit.
        residual_rms_m: sensor -> float64 (n_ref_frames,), per-frame RMS distance to the
            reference over joints valid in both (NaN where none).
        leg_swaps: sensor -> bool (n_clean_frames,), the sensor's own frames align relabelled.
        mirror_scores: sensor -> absolute mirror score of the input labels (< 0: mirrored).
        native_t_ns: sensor -> int64 (n_clean_frames,), the input host timestamps (index of
            ``leg_swaps``).
    """

    aligned: dict[str, Skeletons]
    calibrations: dict[str, Calibration]
    reference: str
    summary: dict[str, Any]
    clocks: dict[str, ClockFit] = field(default_factory=dict)
    residual_rms_m: dict[str, np.ndarray] = field(default_factory=dict)
    leg_swaps: dict[str, np.ndarray] = field(default_factory=dict)
    mirror_scores: dict[str, float] = field(default_factory=dict)
    native_t_ns: dict[str, np.ndarray] = field(default_factory=dict)


def _reference_choice(clean: dict[str, Skeletons], reference: str,
                      calibrations: dict[str, Calibration] | None) -> ReferenceChoice:
    """The reference as given, or for ``auto`` the one a given calibration maps into, else the
    one the data suggest (:func:`.reference.choose_reference`)."""
    if reference != AUTO:
        return ReferenceChoice(reference, "given")
    refs = {c.reference for c in (calibrations or {}).values()}
    if len(refs) == 1 and next(iter(refs)) in clean:
        return ReferenceChoice(next(iter(refs)), "auto: the reference of the given calibration")
    return choose_reference(clean)


def _check_inputs(clean: dict[str, Skeletons], params: AlignParams) -> None:
    if not clean:
        raise EmptyInputError("align: no sensors to align")
    if params.reference not in clean:
        msg = (f"reference sensor {params.reference!r} is not in the session (sensors: {', '.join(sorted(clean))}); "
               f"give one of them with --reference NAME, or --reference auto to choose from the data")
        raise ParameterError(msg)
    js = clean[params.reference].joint_set
    for s, sk in clean.items():
        if sk.joint_set.name != js.name:
            raise SchemaError(f"{s}: joint set {sk.joint_set.name} differs from the reference's ({params.reference}: "
                              f"{js.name}); kinlog aligns sensors of one joint set: process the {sk.joint_set.name} "
                              f"and {js.name} sensors as separate sessions")
        if sk.n_frames < 2:
            raise EmptyInputError(f"{s}: {sk.n_frames} frames, nothing to align")
        if np.any(np.diff(sk.t_ns) <= 0):
            raise StageError(f"{s}: timestamps are not strictly increasing")


def _usable(sk: Skeletons, rp: RigidParams) -> np.ndarray:
    """Joint-frames a rigid fit may use: valid, and TRACKED when ``rp.tracked_only``."""
    ok = sk.valid & np.isfinite(sk.positions).all(2)
    return ok & (sk.state == TrackingState.TRACKED) if rp.tracked_only else ok


def _pairs(a: Skeletons, b_pos: np.ndarray, b_valid: np.ndarray, rp: RigidParams,
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    ok = _usable(a, rp) & b_valid & np.isfinite(b_pos).all(2)
    n_ok = int(ok.sum())
    if n_ok > rp.max_pairs:
        # long sessions: every k-th frame (the transform is constant; far fewer pairs pin it)
        k = -(-n_ok // rp.max_pairs)
        ok = ok & (np.arange(ok.shape[0]) % k == 0)[:, None]
    frames = int(ok.any(axis=1).sum())
    j = np.broadcast_to(np.arange(a.n_joints), ok.shape)[ok]
    return a.positions[ok], b_pos[ok], j, frames


def _fit(src: Skeletons, dst_pos: np.ndarray, dst_valid: np.ndarray, rp: RigidParams, name: str) -> RigidFit:
    p, q, j, frames = _pairs(src, dst_pos, dst_valid, rp)
    return fit_rigid(p, q, rp, name=name, n_frames=frames, joint=j)


def _transformed(sk: Skeletons, tf: RigidTransform, frame: str) -> Skeletons:
    return sk.with_(positions=tf.apply(sk.positions), frame=frame)


def _median_residual(src: Skeletons, dst: Skeletons, rp: RigidParams, name: str,
                     given: RigidTransform | None) -> float:
    if given is None:
        return float(np.median(_fit(src, dst.positions, _usable(dst, rp), rp, name).residuals))
    p, q, _j, _f = _pairs(src, dst.positions, _usable(dst, rp), rp)
    if len(p) < rp.min_pairs:
        raise StageError(f"{name}: only {len(p)} joint pairs")
    return float(np.median(np.linalg.norm(given.apply(p) - q, axis=1)))


def _resolve_mirrors(rs: dict[str, Skeletons], ref: str, scores: dict[str, float], params: AlignParams,
                     given: dict[str, RigidTransform]) -> tuple[dict[str, bool], dict[str, str]]:
    """Extra flips (on top of the provisional absolute decision) and the relative relations."""
    fp = params.facing
    js = rs[ref].joint_set
    # which labelling fits better shows at once (residuals differ by the hip width): a short
    # plain robust fit on every k-th frame (at most ~10 000 pairs) is enough
    quick = dataclasses.replace(params.rigid, max_iter=8, joint_offsets=False,
                                max_pairs=min(params.rigid.max_pairs, 10_000))
    rel: dict[str, str] = {}
    for s in rs:
        if s == ref:
            continue
        try:
            keep = _median_residual(rs[s], rs[ref], quick, s, given.get(s))
            flip = _median_residual(relabel(rs[s], js.mirror, None, Correction.MIRRORED), rs[ref], quick, s,
                                    given.get(s))
        except StageError as err:
            log.info("%s: relative mirror check skipped (%s)", s, err)
            rel[s] = "unknown"
            continue
        if flip < fp.min_mirror_residual_ratio * keep:
            rel[s] = "flipped"
        elif keep < fp.min_mirror_residual_ratio * flip:
            rel[s] = "same"
        else:
            rel[s] = "unknown"
    w = {s: (abs(v) if np.isfinite(v) else 0.0) for s, v in scores.items()}
    best_g, best_score = False, -np.inf
    for g in (False, True):
        total = w[ref] * (-1 if g else 1)
        for s, r in rel.items():
            if r == "unknown":
                continue
            f = (r == "flipped") != g
            total += w[s] * (-1 if f else 1)
        if total > best_score + 1e-12:
            best_g, best_score = g, total
    flips = {ref: best_g}
    for s in rs:
        if s != ref:
            flips[s] = ((rel.get(s) == "flipped") != best_g) if rel.get(s, "unknown") != "unknown" else False
    return flips, rel


def _consensus(views: dict[str, tuple[np.ndarray, np.ndarray]], exclude: str) -> tuple[np.ndarray, int]:
    """Coordinate-wise median of the other sensors' joints (n_frames, n_sel, 3); NaN where fewer
    than two others have the joint. Also returns how many other sensors there are.

    views: sensor -> (positions float64 (n_frames, n_sel, 3) in the reference frame on the
    reference timeline, valid bool (n_frames, n_sel)).
    """
    others = [v for k, v in views.items() if k != exclude]
    n, n_sel = next(iter(views.values()))[1].shape
    if len(others) < 2:
        return np.full((n, n_sel, 3), np.nan), len(others)
    med = np.empty((n, n_sel, 3))
    for c0 in range(0, n, _CHUNK):  # chunks of frames: the stacked temporaries stay bounded
        c1 = min(n, c0 + _CHUNK)
        ok = np.stack([v[c0:c1] & np.isfinite(p[c0:c1]).all(axis=2) for p, v in others], axis=1)
        mc = masked_median(np.stack([p[c0:c1] for p, _v in others], axis=1), ok)
        mc[ok.sum(axis=1) < 2] = np.nan  # one other sensor is no consensus
        med[c0:c1] = mc
    return med, len(others)


def align_session(clean: dict[str, Skeletons], params: AlignParams,
                  calibrations: dict[str, Calibration] | None = None, *,
                  use_calibration_clocks: bool = False) -> AlignResult:
    """Bring every sensor onto the reference's timeline and into its frame.

    clean: sensor -> cleaned Skeletons (own host clock, own frame; rejected joints NaN).
    calibrations: optional sensor -> Calibration with known transforms (from a file) to use
        instead of estimating them; mirroring and leg swaps are still estimated.
    A calibration whose ``extra["clock_given"]`` is set (a calibration file entry with
    ``clock_offset_ns``) gives its sensor's clock in any case.
    use_calibration_clocks: also take each calibrated sensor's clock (``clock_offset_ns``,
        ``clock_drift``, t0 = ``extra["clock_t0_ns"]``, else the sensor's first timestamp)
        from ``calibrations`` instead of estimating it - for calibrations of THIS session
        (its aligned.mcap), e.g. re-aligning the same recording cleaned differently. Off by
        default: a rig calibration file comes from another session, whose host clocks differ
        (the file keeps them as information only). Sensors without a calibration are estimated.
    ``params.reference = "auto"`` picks the reference from the data (:mod:`.reference`); the
    summary's ``reference_choice`` says which and why.
    Raises ParameterError for an unknown reference or a calibration for another reference,
    StageError naming the sensor when its clock or transform cannot be estimated
    trustworthily (too little overlap, no motion, degenerate pose set).
    """
    if not clean:
        raise EmptyInputError("align: no sensors to align")
    choice = _reference_choice(clean, params.reference, calibrations)
    params = dataclasses.replace(params, reference=choice.name)
    _check_inputs(clean, params)
    ref = params.reference
    js = clean[ref].joint_set
    given: dict[str, RigidTransform] = {}
    given_method: dict[str, str] = {}
    for s, calib in (calibrations or {}).items():
        if calib.reference != ref:
            msg = f"calibration for {s} maps into {calib.reference!r}, but the reference is {ref!r}"
            raise ParameterError(msg)
        if s in clean and s != ref:
            given[s] = calib.transform
            given_method[s] = calib.method
    sensors = sorted(clean, key=lambda s: (s != ref, s))
    native = dict(clean)

    # 1. absolute mirror scores, provisional relabelling
    scores: dict[str, float] = {}
    mirrored = dict.fromkeys(sensors, False)
    for s in sensors:
        scores[s] = mirror_score(native[s])[0]
        if params.facing.detect_mirror and np.isfinite(scores[s]) and scores[s] < 0:
            mirrored[s] = True
            native[s] = relabel(native[s], js.mirror, None, Correction.MIRRORED)

    # 2. clocks
    clocks: dict[str, ClockFit] = {ref: identity_clock(native[ref])}
    failed: dict[str, StageError] = {}
    given_clock = {s for s, c in (calibrations or {}).items() if s in clean and s != ref and
                   (use_calibration_clocks or (c.extra or {}).get("clock_given"))}
    coarse = coarse_lags({s: native[s] for s in sensors if s not in given_clock}, ref, params.timesync,
                         max_gap_s=params.resample.max_gap_s) \
        if params.timesync.enabled and params.timesync.max_offset_s == "auto" and len(given_clock) < len(sensors) - 1 \
        else {}
    for s in sensors[1:]:
        cal = (calibrations or {}).get(s)
        if s in given_clock and cal is not None:
            clocks[s] = calibration_clock(cal, native[s].t_ns)
            continue
        lag = coarse.get(s)
        if isinstance(lag, StageError):
            raise lag  # the data cannot decide this sensor's clock (the message says what to do)
        try:
            clocks[s] = estimate_clock(native[ref], native[s], params.timesync, max_gap_s=params.resample.max_gap_s,
                                       center_s=lag.lag_s if lag is not None else None,
                                       half_s=lag.half_s if lag is not None else None)
        except StageError as err:
            if not params.timesync.chain:
                raise
            failed[s] = err
    if failed:
        _chain_clocks(native, clocks, failed, params, coarse)
    ref_t = native[ref].t_ns
    gap = params.resample.max_gap_s

    def resample_all() -> dict[str, Skeletons]:
        return {s: resample(native[s], ref_t, clocks[s], gap, exact=(s == ref)) for s in sensors}  # noqa: F821 - lane D1 fixes

    rs = resample_all()

    # 3. relative mirror check and vote
    relation: dict[str, str] = {}
    if params.facing.detect_mirror and len(sensors) > 1:
        flips, relation = _resolve_mirrors(rs, ref, scores, params, given)
        for s, f in flips.items():
            if f:
                mirrored[s] = not mirrored[s]
                native[s] = relabel(native[s], js.mirror, None, Correction.MIRRORED)
                rs[s] = relabel(rs[s], js.mirror, None, Correction.MIRRORED)
                log.info("%s: mirror decision flipped by the cross-sensor check", s)
        for s in sensors:
            if np.isfinite(scores[s]) and abs(scores[s]) >= params.facing.min_mirror_score and \
                    (scores[s] < 0) != mirrored[s]:
                log.warning("%s: mirrored=%s disagrees with its own facing score %.2f", s, mirrored[s], scores[s])

    # 4./5. transforms and per-frame leg swaps
    leg_swaps = {s: np.zeros(clean[s].n_frames, dtype=bool) for s in sensors}
    legs = np.flatnonzero(js.leg_mirror != np.arange(len(js)))
    rounds = params.facing.leg_swap_rounds if params.facing.detect_leg_swaps and len(sensors) >= 3 else 0
    dirty: set[str] = set()  # sensors relabelled in the last round
    last: dict[str, tuple[RigidTransform, RigidFit, str]] = {}  # the last round's direct fits
    for rnd in range(rounds + 1):
        # a fit whose two inputs did not change since the last round is the same fit
        keep = {} if ref in dirty else {s: v for s, v in last.items() if s not in dirty}
        transforms, fits, methods = _fit_all(rs, ref, sensors, params.rigid, given, given_method, keep)
        last = {s: (transforms[s], fits[s], methods[s]) for s in fits if "-via:" not in methods[s]}
        dirty = set()
        if rnd == rounds:
            break
        # only the legs are compared: transform just those (long sessions: memory)
        leg_views = {s: (transforms[s].apply(rs[s].positions[:, legs]), rs[s].valid[:, legs]) for s in sensors}
        changed = False
        for s in sensors:
            cons, n_other = _consensus(leg_views, s)
            if n_other < 2:
                continue
            full = np.full((len(ref_t), len(js), 3), np.nan)
            full[:, legs] = cons
            cons_sk = Skeletons.from_positions("consensus", ref_t, full, ref, js)
            t_nat = np.rint(clocks[s].to_reference(native[s].t_ns)).astype(np.int64)
            ident = ClockFit(0, 0.0, int(ref_t[0]), method="assumed")
            cons_nat = resample(cons_sk, t_nat, ident, gap)
            own = transforms[s].apply(native[s].positions)
            swap, _dk, _ds = leg_swap_frames(own, native[s].valid, cons_nat.positions, js,
                                             params.facing.leg_swap_margin_m, params.facing.leg_swap_ratio)
            if swap.any():
                native[s] = relabel(native[s], js.leg_mirror, swap, Correction.LEG_SWAP)
                leg_swaps[s] ^= swap
                changed = True
                dirty.add(s)
        if not changed:
            break
        # the relabels act on the native frames; resampling carries them (drop the previous
        # round's series first: on long sessions they are the bulk of the memory)
        del leg_views, rs
        rs = resample_all()
    # into the reference frame one sensor at a time, dropping what is no longer needed as we
    # go: on long sessions the relabelled and resampled series are most of the memory
    del native
    aligned = {}
    for s in sensors:
        aligned[s] = _transformed(rs.pop(s), transforms[s], ref)

    # residuals, calibrations, summary
    calibs: dict[str, Calibration] = {}
    resid: dict[str, np.ndarray] = {}
    summ: dict[str, Any] = {}
    refa = aligned[ref]
    for s in sensors:
        a = aligned[s]
        ok = a.valid & refa.valid
        d = np.linalg.norm(a.positions - refa.positions, axis=2)
        d = np.where(ok, d, np.nan)
        with np.errstate(all="ignore"):
            n_j = ok.sum(axis=0)
            rms_j = np.sqrt(np.nansum(d * d, axis=0) / np.maximum(n_j, 1))
            rms_j[n_j == 0] = np.nan
            n_f = ok.sum(axis=1)
            resid[s] = np.where(n_f > 0, np.sqrt(np.nansum(d * d, axis=1) / np.maximum(n_f, 1)), np.nan)
        c = clocks[s]
        fit = fits.get(s)
        period = nominal_period_ns(clean[s].t_ns)
        n_drop = dropped_frames(clean[s].t_ns, period)
        extra = {
            "clock_t0_ns": float(c.t0_ns), "clock_drift_std": float(c.drift_std),
            "clock_peak_corr": float(c.peak_corr), "clock_peak_margin": float(c.peak_margin),
            "mirror_score": float(scores[s]), "dropped_frames": float(n_drop),
            "leg_swaps": float(leg_swaps[s].sum()),
        }
        if fit is not None:
            extra.update({"rotation_std_deg": fit.rotation_std_deg, "sigma_m": fit.sigma_m,
                          "posterior_rotation_std_deg": fit.posterior_rotation_std_deg,
                          "position_std_m": fit.position_std_m,
                          "motion_rms_m": float(fit.motion_m[0]),
                          "n_inliers": float(fit.n_inliers), "irls_iterations": float(fit.iterations)})
        calibs[s] = Calibration(
            sensor=s, reference=ref, transform=transforms[s],
            rms_residual_m=rms_j if s != ref else np.zeros(len(js)), method=methods[s],
            clock_offset_ns=int(c.offset_ns), clock_drift=float(c.drift), clock_offset_std_ns=float(c.offset_std_ns),
            mirrored=bool(mirrored[s]), n_pairs=int(fit.n_pairs) if fit is not None else int(ok.sum()),
            extra=extra,
        )
        summ[s] = {
            "method": methods[s], "mirrored": bool(mirrored[s]), "mirror_score": _num(scores[s]),
            "mirror_relation": relation.get(s, "reference" if s == ref else "unchecked"),
            "clock_offset_ms": c.offset_ns / 1e6, "clock_drift_ppm": c.drift * 1e6,
            "clock_offset_std_ms": _num(c.offset_std_ns / 1e6), "clock_peak_corr": _num(c.peak_corr),
            "clock_peak_margin": _num(c.peak_margin), "clock_method": c.method,
            "nominal_rate_hz": _num(1e9 / period) if np.isfinite(period) else None,
            "frames_in": int(clean[s].n_frames), "dropped_frames": n_drop,
            "leg_swaps_clean": int(((clean[s].correction & Correction.LEG_SWAP) != 0).sum()),
            "leg_swaps_align": int(leg_swaps[s].sum()),
            "interpolated_frames": int(((a.correction & Correction.INTERPOLATED) != 0).sum()),
            "gap_joint_frames": int((a.reason == Reason.GAP).sum()),
            "valid_joint_frames": int(a.valid.sum()),
            "n_pairs": calibs[s].n_pairs,
            "rms_residual_mm": _num(float(np.sqrt(np.nanmean(resid[s] ** 2))) * 1e3) if s != ref else 0.0,
            "rotation_std_deg": _num(fit.posterior_rotation_std_deg) if fit is not None else None,
            "position_std_cm": _num(fit.position_std_m * 100) if fit is not None else None,
        }
    suspects = _suspect_fits(fits)
    for s in summ:
        summ[s]["suspect_fit"] = s in suspects
    summary = {
        "reference": ref, "reference_choice": choice.to_json(), "sensors": summ, "suspect_fits": sorted(suspects),
        "corrections": {
            "mirrored_sensors": [s for s in sensors if mirrored[s]],
            "leg_swaps_align": int(sum(int(v.sum()) for v in leg_swaps.values())),
            "leg_swaps_clean": int(sum(summ[s]["leg_swaps_clean"] for s in sensors)),
        },
        "max_gap_s": gap,
    }
    return AlignResult(aligned=aligned, calibrations=calibs, reference=ref, summary=summary, clocks=clocks,
                       residual_rms_m=resid, leg_swaps=leg_swaps, mirror_scores=scores,
                       native_t_ns={s: clean[s].t_ns for s in sensors})


def _chain_clocks(native: dict[str, Skeletons], clocks: dict[str, ClockFit], failed: dict[str, StageError],
                  params: AlignParams, coarse: dict[str, Any] | None = None) -> None:
    """Synchronise the sensors in ``failed`` through already synchronised ones (in place).

    Repeats while it makes progress (a sensor synchronised this way can serve the next);
    each sensor takes the intermediate with the clearest peak. Raises the first sensor's
    original error, naming what was tried, when one cannot be synchronised at all.
    """
    tried: dict[str, list[str]] = {s: [] for s in failed}
    progress = True
    while failed and progress:
        progress = False
        for s in list(failed):
            best: ClockFit | None = None
            for k in [k for k in clocks if k != params.reference and k not in tried[s]]:
                tried[s].append(k)
                cs, ck = (coarse or {}).get(s), (coarse or {}).get(k)
                center_s: float | None = None
                half_s: float | None = None
                if isinstance(cs, CoarseLag) and isinstance(ck, CoarseLag):
                    center_s, half_s = cs.lag_s - ck.lag_s, max(cs.half_s, ck.half_s)
                try:
                    via = estimate_clock(native[k], native[s], params.timesync, max_gap_s=params.resample.max_gap_s,
                                         center_s=center_s, half_s=half_s)
                except StageError as err:
                    log.info("%s: clock against %s failed too (%s)", s, k, err)
                    continue
                c = compose_clocks(via, clocks[k], native[s].t_ns, k)
                if best is None or c.peak_margin > best.peak_margin:
                    best = c
            if best is not None:
                log.warning("%s: no clear clock peak against the reference; synchronised %s", s, best.method)
                clocks[s] = best
                del failed[s]
                progress = True
    if failed:
        s, first = next(iter(failed.items()))
        others = ", ".join(tried[s]) or "none synchronised"
        raise StageError(f"{first} (tried through the other sensors too: {others})") from first


def compose_clocks(a: ClockFit, b: ClockFit, host_t_ns: np.ndarray, via: str) -> ClockFit:
    """The clock of a sensor relative to the reference from its clock ``a`` relative to sensor
    ``via`` and ``via``'s clock ``b`` relative to the reference (both maps are affine, so is
    their composition). host_t_ns: the sensor's host timestamps (int64 ns); t0 = the first.
    """
    t0 = int(host_t_ns[0])
    t1 = int(host_t_ns[-1]) if host_t_ns[-1] > host_t_ns[0] else t0 + 1_000_000_000
    f = b.to_reference(np.rint(a.to_reference(np.array([t0, t1], dtype=np.int64))).astype(np.int64))
    slope = (f[1] - f[0]) / (t1 - t0)
    # the windowed offsets (for plots): each window's offset to ``via`` plus via's offset then
    h_via = a.window_t_ns - a.window_offset_ns
    win = a.window_offset_ns + np.rint(b.offset_ns + b.drift * (h_via - b.t0_ns)).astype(np.int64)
    return ClockFit(int(round(t0 - f[0])), float(1.0 - slope), t0,
                    offset_std_ns=float(np.hypot(a.offset_std_ns, b.offset_std_ns)),
                    drift_std=float(np.hypot(a.drift_std, b.drift_std)),
                    peak_corr=float(min(a.peak_corr, b.peak_corr)),
                    peak_margin=float(min(a.peak_margin, b.peak_margin)),
                    lateral_swapped=a.lateral_swapped != b.lateral_swapped, method=f"{a.method}-via:{via}",
                    window_t_ns=a.window_t_ns, window_offset_ns=win)


SUSPECT_SIGMA_RATIO = 1.5  # residual scale vs the median of the other fits
SUSPECT_SIGMA_EXCESS_M = 0.01  # ... and above it by this much (noise-free data: ratios of mm)


def _suspect_fits(fits: dict[str, RigidFit]) -> set[str]:
    """Sensors whose robust residual scale is far above the others' (a wrong clock alias, a
    wrong mirror decision or another subject leave ~2x, centimetres more), each with a warning;
    needs >= 3 fits.
    On the simulator the residual scales of one session lie within ~1.25x of their median."""
    if len(fits) < 3:
        return set()
    out = set()
    for s, f in fits.items():
        others = float(np.median([g.sigma_m for k, g in fits.items() if k != s]))
        if f.sigma_m > SUSPECT_SIGMA_RATIO * others and f.sigma_m - others > SUSPECT_SIGMA_EXCESS_M:
            log.warning("%s: its fit's residual scale %.1f cm is %.1fx the other sensors' (%.1f cm): check its "
                        "clock, facing and subject (summary: suspect_fit)", s, f.sigma_m * 100, f.sigma_m / others,
                        others * 100)
            out.add(s)
    return out


def _num(v: float) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None


def _fit_all(rs: dict[str, Skeletons], ref: str, sensors: list[str], rp: RigidParams,
             given: dict[str, RigidTransform], given_method: dict[str, str],
             keep: dict[str, tuple[RigidTransform, RigidFit, str]] | None = None,
             ) -> tuple[dict[str, RigidTransform], dict[str, RigidFit], dict[str, str]]:
    """Every sensor's transform to the reference; ``keep``: sensor -> (transform, fit, method)
    of a previous round whose inputs are unchanged (taken as they are)."""
    transforms: dict[str, RigidTransform] = {ref: RigidTransform.identity()}
    methods: dict[str, str] = {ref: "identity"}
    fits: dict[str, RigidFit] = {}
    errors: dict[str, StageError] = {}
    method = "tls-irls" if rp.robust != "none" else "tls"
    for s in sensors[1:]:
        if s in given:
            transforms[s] = given[s]
            methods[s] = given_method[s]
            continue
        if keep and s in keep:
            transforms[s], fits[s], methods[s] = keep[s]
            continue
        try:
            fits[s] = _fit(rs[s], rs[ref].positions, _usable(rs[ref], rp), rp, s)
            transforms[s] = fits[s].transform
            methods[s] = f"{method}-{rp.robust}" if rp.robust != "none" else method
        except StageError as err:
            errors[s] = err
    # a spanning tree: fit what lacks overlap with the reference to an aligned sensor
    while errors and rp.chain:
        progress = False
        for s in list(errors):
            for k in [k for k in sensors if k in transforms and k != ref]:
                tk = _transformed(rs[k], transforms[k], ref)
                try:
                    fits[s] = _fit(rs[s], tk.positions, _usable(tk, rp), rp, f"{s} via {k}")
                except StageError:
                    continue
                transforms[s] = fits[s].transform
                methods[s] = f"{method}-{rp.robust}-via:{k}"
                del errors[s]
                progress = True
                break
        if not progress:
            break
    if errors:
        s, first = next(iter(errors.items()))
        raise StageError(f"cannot estimate the transform of {s} to the reference {ref}: {first}") from first
    return transforms, fits, methods
