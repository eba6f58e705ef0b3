"""``align_session``: the align stage's steps, one function each (see the package docstring).

Throughout, ``native`` is sensor -> Skeletons on the sensor's own host clock and in its own
frame (the clean stage's output, relabelled as align decides), ``rs`` the same resampled onto
the reference's timeline (still in each sensor's own frame), positions in metres, times int64
ns. ``sensors`` lists every sensor, the reference first.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from typing import Any

import numpy as np

from kinlog.errors import EmptyInputError, ParameterError, SchemaError, StageError
from kinlog.stages.align.facing import leg_swap_frames, mirror_score, relabel
from kinlog.stages.align.params import AlignParams, FacingParams
from kinlog.stages.align.reference import AUTO, ReferenceChoice, choose_reference
from kinlog.stages.align.resample import frame_geometry, interpolate, resample, valid_brackets
from kinlog.stages.align.result import AlignResult, Decisions, assemble
from kinlog.stages.align.rigid import RigidFit
from kinlog.stages.align.timesync import (
    ClockFit,
    CoarseLag,
    calibration_clock,
    coarse_lags,
    estimate_clock,
    identity_clock,
)
from kinlog.stages.align.transforms import fit_all, median_residual, transformed
from kinlog.stages.robust import masked_median
from kinlog.types import Calibration, Correction, RigidTransform, Skeletons

log = logging.getLogger(__name__)

_CHUNK = 8192  # frames per chunk of the consensus temporaries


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
    given, given_method = _given_transforms(clean, ref, calibrations)
    sensors = sorted(clean, key=lambda s: (s != ref, s))
    # 1. facing, absolute
    native, scores, mirrored = _absolute_facing(clean, sensors, params.facing)
    # 2. time
    clocks = _clocks(native, sensors, params, calibrations, use_calibration_clocks)
    # 3. onto the reference timeline
    rs = _resample_all(native, sensors, clocks, params.resample.max_gap_s)
    # 4. facing, relative
    before = dict(mirrored)
    relation = _relative_facing(native, rs, sensors, scores, mirrored, params, given)
    # 5. space, and 6. the leg swaps left after clean (refitting after each relabelling)
    flipped = {s for s in sensors if mirrored[s] != before[s]}
    transforms, fits, methods, leg_swaps = _fit_and_fix_legs(native, rs, sensors, clocks, params, given,
                                                             given_method, flipped)
    # into the reference frame one sensor at a time, dropping what is no longer needed as we
    # go: on long sessions the relabelled and resampled series are most of the memory
    del native
    aligned = {s: transformed(rs.pop(s), transforms[s], ref) for s in sensors}
    dec = Decisions(scores=scores, mirrored=mirrored, relation=relation, clocks=clocks, transforms=transforms,
                    fits=fits, methods=methods, leg_swaps=leg_swaps)
    return assemble(clean, aligned, sensors, choice, params.resample.max_gap_s, dec)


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
    """ParameterError for a reference not in the session; SchemaError, EmptyInputError or
    StageError naming the sensor whose joint set differs, that has < 2 frames or whose
    timestamps do not increase."""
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


def _given_transforms(clean: dict[str, Skeletons], ref: str, calibrations: dict[str, Calibration] | None,
                      ) -> tuple[dict[str, RigidTransform], dict[str, str]]:
    """The transforms (own frame -> reference frame) the calibrations give, sensor -> transform
    and sensor -> method, for the session's sensors other than the reference. Raises
    ParameterError for a calibration into another reference."""
    given: dict[str, RigidTransform] = {}
    given_method: dict[str, str] = {}
    for s, c in (calibrations or {}).items():
        if c.reference != ref:
            msg = f"calibration for {s} maps into {c.reference!r}, but the reference is {ref!r}"
            raise ParameterError(msg)
        if s in clean and s != ref:
            given[s] = c.transform
            given_method[s] = c.method
    return given, given_method


def _absolute_facing(clean: dict[str, Skeletons], sensors: list[str], fp: FacingParams,
                     ) -> tuple[dict[str, Skeletons], dict[str, float], dict[str, bool]]:
    """Step 1: each sensor's absolute mirror score (:func:`.facing.mirror_score`) and the
    provisional relabelling (``js.mirror``) of those that look mirrored.

    Returns (native: sensor -> Skeletons, own clock and frame, relabelled where mirrored;
    sensor -> score, < 0: mirrored, NaN: unknown; sensor -> mirrored).
    """
    js = clean[sensors[0]].joint_set
    native = dict(clean)
    scores: dict[str, float] = {}
    mirrored = dict.fromkeys(sensors, False)
    for s in sensors:
        scores[s] = mirror_score(native[s])[0]
        if fp.detect_mirror and np.isfinite(scores[s]) and scores[s] < 0:
            mirrored[s] = True
            native[s] = relabel(native[s], js.mirror, None, Correction.MIRRORED)
    return native, scores, mirrored


def _clocks(native: dict[str, Skeletons], sensors: list[str], params: AlignParams,
            calibrations: dict[str, Calibration] | None, use_calibration_clocks: bool) -> dict[str, ClockFit]:
    """Step 2: each sensor's clock (host -> reference time) from the pose-invariant distances
    (:mod:`.timesync`), or from its calibration when that gives the clock (``clock_given``, or
    every calibrated sensor with ``use_calibration_clocks``). With ``max_offset_s = "auto"`` the
    coarse offsets are chosen jointly over all sensors first. A sensor without a clear peak
    against the reference is synchronised through another (``timesync.chain``).

    Returns sensor -> ClockFit (the reference's the identity). Raises StageError naming the
    sensor whose clock the data cannot decide.
    """
    ref = sensors[0]
    clocks: dict[str, ClockFit] = {ref: identity_clock(native[ref])}
    failed: dict[str, StageError] = {}
    given_clock = {s for s, c in (calibrations or {}).items() if s in native and s != ref and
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
        c = coarse.get(s)
        if isinstance(c, StageError):
            raise c  # the data cannot decide this sensor's clock (the message says what to do)
        try:
            clocks[s] = estimate_clock(native[ref], native[s], params.timesync, max_gap_s=params.resample.max_gap_s,
                                       center_s=c.lag_s if c is not None else None,
                                       half_s=c.half_s if c is not None else None)
        except StageError as err:
            if not params.timesync.chain:
                raise
            failed[s] = err
    if failed:
        _chain_clocks(native, clocks, failed, params, coarse)
    return clocks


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
                center_s, half_s = (cs.lag_s - ck.lag_s, max(cs.half_s, ck.half_s)) \
                    if isinstance(cs, CoarseLag) and isinstance(ck, CoarseLag) else (None, None)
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


def _resample_all(native: dict[str, Skeletons], sensors: list[str], clocks: dict[str, ClockFit],
                  max_gap_s: float) -> dict[str, Skeletons]:
    """Step 3: every sensor resampled onto the reference's timestamps (:func:`.resample.resample`;
    the reference copied exactly), still in its own frame; sensor -> Skeletons (n_ref_frames, ...)."""
    ref_t = native[sensors[0]].t_ns
    return {s: resample(native[s], ref_t, clocks[s], max_gap_s, exact=(s == sensors[0])) for s in sensors}


def _relative_facing(native: dict[str, Skeletons], rs: dict[str, Skeletons], sensors: list[str],
                     scores: dict[str, float], mirrored: dict[str, bool], params: AlignParams,
                     given: dict[str, RigidTransform]) -> dict[str, str]:
    """Step 4: each sensor fitted to the reference with and without mirrored labels; the
    pairwise relations plus a vote of the absolute scores decide which sensors, the reference
    included, are mirrored. Relabels the sensors whose decision flips in ``native`` and ``rs``
    and updates ``mirrored`` (in place); warns where the decision disagrees with a sensor's
    own clear score. Returns sensor -> relation to the reference (empty when not checked).
    """
    relation: dict[str, str] = {}
    if not (params.facing.detect_mirror and len(sensors) > 1):
        return relation
    js = native[sensors[0]].joint_set
    flips, relation = _resolve_mirrors(rs, sensors[0], scores, params, given)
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
    return relation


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
            keep = median_residual(rs[s], rs[ref], quick, s, given.get(s))
            flip = median_residual(relabel(rs[s], js.mirror, None, Correction.MIRRORED), rs[ref], quick, s,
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


def _fit_and_fix_legs(native: dict[str, Skeletons], rs: dict[str, Skeletons], sensors: list[str],
                      clocks: dict[str, ClockFit], params: AlignParams, given: dict[str, RigidTransform],
                      given_method: dict[str, str], relabelled: set[str] | None = None,
                      ) -> tuple[dict[str, RigidTransform], dict[str, RigidFit], dict[str, str], dict[str, np.ndarray]]:
    """Steps 5 and 6: the transforms (:func:`.transforms.fit_all`), then, with >= 3 sensors and
    ``facing.detect_leg_swaps``, rounds of per-frame leg-swap checks (:func:`_leg_swaps_round`):
    a sensor relabelled in a round is resampled again and refitted (the fits whose inputs did not
    change are kept). ``native`` and ``rs`` are updated in place. relabelled: the sensors whose
    ``rs`` was relabelled rather than resampled (step 4), resampled afresh with the first
    relabelled round's (a relabelled series marks frames outside the sensor's recording too).

    Returns (sensor -> transform own frame -> reference frame, sensor -> RigidFit of the fitted
    sensors, sensor -> method, sensor -> bool (n_clean_frames,) the own frames relabelled here).
    """
    ref = sensors[0]
    leg_swaps = {s: np.zeros(native[s].n_frames, dtype=bool) for s in sensors}
    rounds = params.facing.leg_swap_rounds if params.facing.detect_leg_swaps and len(sensors) >= 3 else 0
    dirty: set[str] = set()  # sensors relabelled in the last round
    last: dict[str, tuple[RigidTransform, RigidFit, str]] = {}  # the last round's direct fits
    for rnd in range(rounds + 1):
        # a fit whose two inputs did not change since the last round is the same fit
        keep = {} if ref in dirty else {s: v for s, v in last.items() if s not in dirty}
        transforms, fits, methods = fit_all(rs, ref, sensors, params.rigid, given, given_method, keep)
        last = {s: (transforms[s], fits[s], methods[s]) for s in fits if "-via:" not in methods[s]}
        if rnd == rounds:
            break
        dirty = _leg_swaps_round(native, rs, sensors, transforms, clocks, params, leg_swaps)
        if not dirty:
            break
        # the relabels act on the native frames; resampling carries them
        for s in dirty | (relabelled or set()):  # the others' series are unchanged
            rs[s] = resample(native[s], native[ref].t_ns, clocks[s], params.resample.max_gap_s, exact=(s == ref))
        relabelled = None
    return transforms, fits, methods, leg_swaps


def _leg_swaps_round(native: dict[str, Skeletons], rs: dict[str, Skeletons], sensors: list[str],
                     transforms: dict[str, RigidTransform], clocks: dict[str, ClockFit], params: AlignParams,
                     leg_swaps: dict[str, np.ndarray], t0_ns: int | None = None) -> set[str]:
    """Step 6, one round: each sensor's legs (in the reference frame) against the consensus of
    the others (:func:`_consensus`, brought back onto the sensor's own timestamps), with and
    without ``leg_mirror``, on its own frames (:func:`.facing.leg_swap_frames`). Relabels the
    swapped frames in ``native`` and toggles them in ``leg_swaps`` (in place).

    t0_ns: the origin of the consensus' times (the reference's first timestamp of the session
    when ``native`` holds a time chunk of it). Returns the sensors relabelled in this round.
    """
    ref = sensors[0]
    js = native[ref].joint_set
    ref_t = native[ref].t_ns
    legs = np.flatnonzero(js.leg_mirror != np.arange(len(js)))
    dirty: set[str] = set()
    for s, cons in leg_consensus(rs, sensors, transforms, legs):
        t_nat = np.rint(clocks[s].to_reference(native[s].t_ns)).astype(np.int64)
        ident = ClockFit(0, 0.0, int(ref_t[0]) if t0_ns is None else t0_ns, method="assumed")
        cons_nat = np.full((t_nat.size, len(js), 3), np.nan)
        cons_nat[:, legs] = _legs_at(cons, ref_t, t_nat, ident, params.resample.max_gap_s)
        own = transforms[s].apply(native[s].positions)
        swap, _dk, _ds = leg_swap_frames(own, native[s].valid, cons_nat, js,
                                         params.facing.leg_swap_margin_m, params.facing.leg_swap_ratio)
        if swap.any():
            native[s] = relabel(native[s], js.leg_mirror, swap, Correction.LEG_SWAP)
            leg_swaps[s] ^= swap
            dirty.add(s)
    return dirty


def leg_consensus(rs: dict[str, Skeletons], sensors: list[str], transforms: dict[str, RigidTransform],
                  legs: np.ndarray) -> Iterator[tuple[str, np.ndarray]]:
    """(sensor, the other sensors' consensus of the leg joints ``legs`` float64 (n_ref, n_legs, 3)
    in the reference frame) for each sensor with at least two others (:func:`_consensus`), all
    from the series ``rs`` as they are when the first is asked for."""
    # only the legs are compared: transform just those (long sessions: memory)
    views = {s: (transforms[s].apply(rs[s].positions[:, legs]), rs[s].valid[:, legs]) for s in sensors}
    for s in sensors:
        cons, n_other = _consensus(views, s)
        if n_other >= 2:
            yield s, cons


def _legs_at(cons: np.ndarray, ref_t: np.ndarray, t_ns: np.ndarray, clock: ClockFit, max_gap_s: float) -> np.ndarray:
    """The consensus legs (float64 (n_ref, n_legs, 3) on the reference times ``ref_t``, NaN where
    none) at the times ``t_ns`` (int64, reference clock): :func:`.resample.resample` of just
    those joints (each joint is interpolated on its own, so the values are the same)."""
    valid = np.isfinite(cons).all(axis=2)
    geo = frame_geometry(ref_t, clock, t_ns)
    out = np.empty((t_ns.size, cons.shape[1], 3))
    brackets = valid_brackets(valid)
    for c0 in range(0, t_ns.size, _CHUNK):
        rows = slice(c0, min(t_ns.size, c0 + _CHUNK))
        out[rows] = interpolate(cons, valid, brackets, geo, max_gap_s * 1e9, rows)[0]
    return out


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
