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

Where exactly two others have the joint and no consensus exists (a 3-sensor rig with
``two_others = "small_rigs"``, the default; anywhere with ``"evidence"``), ``two_others.decide``
chooses what the sample is compared with from more than the two's midpoint: whether they agree,
a 2-of-3 majority, the agreed track of the surrounding frames, tracking states, the subject's
session bone lengths and each sensor's agreement over the surrounding frames; the rule that
decided is counted per sensor (summary ``cross_view.rules``).

Only samples the first pass accepted are judged; nothing is reinstated. With fewer than
``min_others + 1`` sensors (3 with the two-others rule) nothing is flagged (a warning says so).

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
from kinlog.joints import JointSet
from kinlog.stages.align.facing import leg_swap_frames
from kinlog.stages.align.params import FacingParams
from kinlog.stages.align.resample import frame_geometry
from kinlog.stages.align.timesync import ClockFit, calibration_clock
from kinlog.stages.clean.arrays import finite3, norm3, rep3
from kinlog.stages.clean.params import CrossViewParams
from kinlog.stages.clean.resampled import Resampler
from kinlog.stages.clean.two_others import Rule, bone_error, decide, session_bone_lengths, window_share
from kinlog.stages.robust import CHI3_MEDIAN, masked_median, median_of
from kinlog.types import Calibration, Reason, Skeletons, TrackingState

log = logging.getLogger(__name__)

__all__ = ["CrossViewInfo", "RoundInputs", "calibration_clock", "cross_view_deviation", "cross_view_pass",
           "label_index"]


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
        rule: int8 (n_frames, n_joints), the :class:`two_others.Rule` that decided each judged
            sample in the last round (NONE: not judged).
    """

    deviation_m: np.ndarray
    threshold_m: np.ndarray
    flagged: np.ndarray
    se_m: np.ndarray
    rule: np.ndarray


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


def two_others_on(params: CrossViewParams, n_sensors: int) -> bool:
    """Whether the two-others rule runs in a session of ``n_sensors`` sensors: always with
    ``two_others = "evidence"``; with ``"small_rigs"`` (default) only where no sensor can have
    ``min_others`` others (a 3-sensor rig with the default 3); never with ``"off"``."""
    return params.two_others == "evidence" or (params.two_others == "small_rigs" and n_sensors <= params.min_others)


def _median_others(xs: list[np.ndarray], oks: list[np.ndarray], min_others: int) -> np.ndarray:
    """Coordinate-wise median of the valid entries of the others: xs one float64 (n, J, 3) and
    oks one bool (n, J) per other; NaN where fewer than ``min_others`` are valid."""
    med = median_of(xs, oks)
    cnt = np.zeros(oks[0].shape, dtype=np.int16)
    for ok in oks:
        cnt += ok
    med[cnt < min_others] = np.nan
    return med


def _weighted_others(xs: list[np.ndarray], oks: list[np.ndarray], sigma: np.ndarray, params: CrossViewParams,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-variance weighted mean of the others that agree with their median.

    xs one float64 (n, J, 3) and oks one bool (n, J) per other, sigma (m, J) each other's
    deviation scale (m). An other farther than ``max(gate_m, gate_k * sigma)`` from the median
    is left out (its own outlier); NaN where fewer than ``min_others`` others remain. One other
    at a time (the sums over the others in their order, as a sum over a stacked axis 0 adds).
    """
    med = _median_others(xs, oks, params.min_others)
    sig = np.where(np.isfinite(sigma) & (sigma > 0), sigma, np.nan)[:, None, :]
    inv = 1.0 / np.where(np.isfinite(sig), sig, np.inf) ** 2
    n_in = np.zeros(oks[0].shape, dtype=np.int16)
    for i, (x, ok) in enumerate(zip(xs, oks, strict=True)):
        with np.errstate(invalid="ignore"):
            inl = ok & (norm3(x - med) <= np.maximum(params.gate_m, params.gate_k * sig[i]))
        w = np.where(inl, inv[i], 0.0)
        n_in += inl
        term = rep3(w) * np.where(rep3(inl), x, 0.0)
        if i == 0:  # the first term as it is (0.0 + -0.0 would lose a sign)
            sw, tot = w, term
        else:
            sw += w
            tot += term
    cons = tot / rep3(np.where(sw > 0, sw, 1.0))
    # fewer than min_others agreeing others: no consensus there (the median of two is their
    # midpoint: it cannot out-vote an error in one of them, hence the default of three)
    none = n_in < params.min_others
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
        rule: int8 (n_frames, n_joints), the :class:`two_others.Rule` that chose what the
            sample was compared with (``CONSENSUS``: three or more others; NONE: not compared).
            Where a rule kept the sample as the most credible, ``e`` is 0.
        bones_fit: bool (n_frames, n_joints), samples judged with the TRACKED threshold even
            when INFERRED (``pair`` rule, bones no worse than the others', ``two_others.decide``).
    """

    e: np.ndarray
    n_cmp: np.ndarray
    residual: np.ndarray
    leg_swaps: np.ndarray
    se: np.ndarray
    rule: np.ndarray
    bones_fit: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class RoundInputs:
    """What one round of :func:`cross_view_deviation` compares with (every field optional).

    Attributes:
        leg_swaps: sensor -> bool (n_frames,), frames to compare with the legs relabelled (as
            align does); None: found per sensor against the consensus with align's rule
            (``facing.leg_swap_frames``, when ``params.leg_swaps``).
        exclude: sensor -> bool (n_frames, n_joints), samples to leave out of the consensus.
        sigma: sensor -> float64 (n_joints,), each sensor-joint's deviation scale (m) in clean
            labels: the consensus is then the inverse-variance weighted mean of the others that
            agree with the median (``_weighted_others``); None: the plain median.
        bone_lengths: float64 (n_bones,), the subject's bone lengths (m, ``joint_set.bones``
            order) for the two-others rule; None: the medians over the sensors compared.
    """

    leg_swaps: dict[str, np.ndarray] | None = None
    exclude: dict[str, np.ndarray] | None = None
    sigma: dict[str, np.ndarray] | None = None
    bone_lengths: np.ndarray | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class _View:
    """One sensor in the reference frame with aligned labels (its own frames and host times).

    Attributes:
        own: Skeletons, positions float64 (n, J, 3) m in the reference frame, aligned labels;
            judged on all its valid samples.
        other: the same without the excluded samples (what it contributes as one of the others).
        idx: int64 (n, J), the clean-label joint of each aligned joint (:func:`label_index`).
        clock: ClockFit, the sensor's host clock -> the reference clock.
    """

    own: Skeletons
    other: Skeletons
    idx: np.ndarray
    clock: ClockFit


def _view(s: str, sk: Skeletons, cal: Calibration, js: JointSet, leg_swaps: np.ndarray | None,
          exclude: np.ndarray | None, cache: Resampler) -> _View:
    """``sk`` of sensor ``s`` (own frame, clean labels) relabelled as align does and moved into
    the reference frame by ``cal``; ``exclude`` bool (n, J) (clean labels) or None: samples
    kept out of ``other``."""
    idx = label_index(sk.n_frames, js.mirror, js.leg_mirror, cal.mirrored, leg_swaps)
    flat = _flat_index(idx)
    pos, ok = cache.placed(s, sk.positions, sk.valid, cal.transform)
    own = sk.with_(positions=_take(pos, flat), valid=_take(ok, flat), reason=_take(sk.reason, flat),
                   state=_take(sk.state, flat), frame=cal.reference)
    # as one of the others: without the excluded samples (the sensor is still judged on all)
    ok_o = ok & ~exclude if exclude is not None else ok
    other = own if ok_o is ok else own.with_(
        positions=_take(np.where(rep3(ok_o), pos, np.nan), flat), valid=_take(ok_o, flat))
    return _View(own, other, idx, calibration_clock(cal, sk.t_ns))


def _flat_index(idx: np.ndarray) -> np.ndarray:
    """int64 (n * J,): ``idx`` int64 (n, J) (a joint per frame and joint) as flat indices into
    the rows of an (n * J, ...) array, so that ``_take(a, _flat_index(idx))`` is
    ``a[np.arange(n)[:, None], idx]`` (one contiguous take instead of a 2-D fancy index)."""
    n, nj = idx.shape
    return (np.arange(n, dtype=np.int64)[:, None] * nj + idx).ravel()


def _inverse_index(flat: np.ndarray) -> np.ndarray:
    """The flat index of the inverse permutation: with ``idx`` a permutation in every frame,
    ``_take(v, _inverse_index(_flat_index(idx)))`` is the array ``out`` written by
    ``out[np.arange(n)[:, None], idx] = v``."""
    inv = np.empty_like(flat)
    inv[flat] = np.arange(flat.size, dtype=flat.dtype)
    return inv


def _take(a: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """``a`` (n, J, ...) with its (frame, joint) entries taken at ``flat`` (``_flat_index``)."""
    return np.take(a.reshape(flat.size, *a.shape[2:]), flat, axis=0).reshape(a.shape)


@dataclasses.dataclass(frozen=True, eq=False)
class _Round:
    """Everything one round shares between the sensors it judges.

    Attributes:
        views: sensor -> _View; js: the joint set (the first sensor's); params:
            CrossViewParams; inputs: RoundInputs.
        two_on: the two-others rule runs (:func:`two_others_on`).
        detecting: own leg swaps are still to be found (pair rule only for two others).
        bone_lengths: float64 (n_bones,) m, or None when the two-others rule is off.
        with4: sensor -> float64 (n, J, 4), each other's joints (m) with an INFERRED flag as a
            4th coordinate (empty when the two-others rule is off).
        cache: what the rounds share (the caller's, kept between rounds).
    """

    views: dict[str, _View]
    js: JointSet
    params: CrossViewParams
    inputs: RoundInputs
    two_on: bool
    detecting: bool
    bone_lengths: np.ndarray | None
    with4: dict[str, np.ndarray]
    cache: Resampler


def _round(skeletons: dict[str, Skeletons], calibrations: dict[str, Calibration], params: CrossViewParams,
           inputs: RoundInputs, cache: Resampler | None) -> _Round:
    """Every sensor's view in the reference frame and what the round shares (see ``_Round``)."""
    names = list(skeletons)
    js = skeletons[names[0]].joint_set
    cache = cache if cache is not None else Resampler()
    views = {s: _view(s, skeletons[s], calibrations[s], js, (inputs.leg_swaps or {}).get(s),
                      inputs.exclude[s] if inputs.exclude is not None and s in inputs.exclude else None, cache)
             for s in names}
    two_on = two_others_on(params, len(names))
    bone_lengths = inputs.bone_lengths
    if two_on and bone_lengths is None:
        bone_lengths = session_bone_lengths([views[k].own.positions for k in names],
                                            [views[k].own.valid & (views[k].own.state == TrackingState.TRACKED)
                                             for k in names], js.bone_index)
    # each other's joints with an INFERRED flag as a 4th coordinate: interpolated with them
    # (> 0 after interpolation: a bracketing sample was not TRACKED)
    with4 = {k: np.concatenate([views[k].other.positions, (views[k].other.state != TrackingState.TRACKED)[..., None]
                                .astype(np.float64)], axis=2) for k in names} if two_on else {}
    return _Round(views=views, js=js, params=params, inputs=inputs, two_on=two_on,
                  detecting=inputs.leg_swaps is None and params.leg_swaps,  # own legs not final yet
                  bone_lengths=bone_lengths, with4=with4, cache=cache)


def cross_view_deviation(
    skeletons: dict[str, Skeletons],
    calibrations: dict[str, Calibration],
    params: CrossViewParams,
    inputs: RoundInputs | None = None,
    *,
    cache: Resampler | None = None,
) -> dict[str, Deviation]:
    """Deviation of each sensor's joint-frames from the other sensors' consensus.

    Args:
        skeletons: sensor -> cleaned Skeletons (own frame, own host clock, clean labels).
        calibrations: sensor -> Calibration into one common reference (transform, clock,
            ``mirrored``), e.g. a first-pass align of the same session.
        params: CrossViewParams.
        inputs: RoundInputs (leg swaps, samples excluded from the consensus, weights, bone
            lengths); None: all defaults (leg swaps found here, plain median, nothing excluded).
        cache: a :class:`resampled.Resampler` kept between calls on the same session (each
            sensor in the reference frame, the resampling geometry of each pair of sensors,
            the resampled others: only the joints that changed are resampled again).

    Returns:
        sensor -> Deviation. A sensor with fewer than ``min_others`` others (two with
        ``two_others = "evidence"``): nothing compared. Where exactly two others have a joint
        (``two_others``), :func:`two_others.decide` chooses what the sample is compared with;
        while leg swaps are still to be found (``inputs.leg_swaps`` None), only where the two agree.
    """
    rnd = _round(skeletons, calibrations, params, inputs or RoundInputs(), cache)
    return {s: _deviation(s, rnd) for s in skeletons}


def _deviation(s: str, rnd: _Round) -> Deviation:
    """Sensor ``s`` against the consensus of the others of ``rnd`` (see ``Deviation``)."""
    params, leg_swaps = rnd.params, rnd.inputs.leg_swaps
    own = rnd.views[s].own
    n, nj = own.n_frames, len(rnd.js)
    swap = np.zeros(n, dtype=bool) if leg_swaps is None or s not in leg_swaps else np.asarray(leg_swaps[s], bool)
    others = [k for k in rnd.views if k != s and rnd.views[k].own.n_frames >= 2]
    if n == 0 or len(others) < (min(2, params.min_others) if rnd.two_on else params.min_others):
        return Deviation(np.full((n, nj), np.nan), np.zeros(nj, dtype=np.int64), np.full((n, nj, 3), np.nan), swap,
                         np.full((n, nj), np.nan), np.zeros((n, nj), np.int8), np.zeros((n, nj), bool))
    cons = _consensus(s, others, rnd)
    own_pos, own_ok, idx = own.positions, own.valid, rnd.views[s].idx
    if rnd.detecting:
        # legs the Kinect swapped in this frame (align would relabel them): compare swapped
        js = rnd.js
        fp = FacingParams()
        swap, _dk, _ds = leg_swap_frames(own_pos, own_ok, cons.cons, js, fp.leg_swap_margin_m, fp.leg_swap_ratio)
        if swap.any():
            own_pos, own_ok, idx = own_pos.copy(), own_ok.copy(), idx.copy()
            own_pos[swap] = own_pos[swap][:, js.leg_mirror]
            own_ok[swap] = own_ok[swap][:, js.leg_mirror]
            idx[swap] = idx[swap][:, js.leg_mirror]
    return _compared(own_pos, own_ok, idx, rnd.views[s].idx[0], cons, swap, params)


@dataclasses.dataclass(frozen=True, eq=False)
class _Consensus:
    """The others' consensus at one sensor's frames (reference frame, aligned labels).

    Attributes:
        cons: float64 (n, J, 3) m, NaN where there is none.
        var: float64 (n, J), its per-axis variance (m^2; weighted consensus or pair rule, else NaN).
        rule: int8 (n, J), the :class:`two_others.Rule` that chose each sample's comparison.
        bones_fit: bool (n, J) (``_TwoOthers.bones_fit``), None when the two-others rule is off.
    """

    cons: np.ndarray
    var: np.ndarray
    rule: np.ndarray
    bones_fit: np.ndarray | None


def _consensus(s: str, others: list[str], rnd: _Round) -> _Consensus:
    """The consensus of ``others`` at sensor ``s``'s frame times on the reference clock
    (each other resampled with align's rule, then median, weighted mean or two-others rule)."""
    params = rnd.params
    own = rnd.views[s].own
    n, nj = own.n_frames, len(rnd.js)
    target = np.rint(rnd.views[s].clock.to_reference(own.t_ns)).astype(np.int64)
    geometry = rnd.cache.geometry
    for k in others:
        if (k, s) not in geometry:
            geometry[(k, s)] = frame_geometry(rnd.views[k].other.t_ns, rnd.views[k].clock, target)
    # each other's scale in ITS aligned labels (its mirror permutation)
    sigma = rnd.inputs.sigma
    sg = None if sigma is None else np.stack([sigma[k][rnd.views[k].idx[0]] for k in others])
    cons = np.empty((n, nj, 3))
    var = np.full((n, nj), np.nan)  # per-axis variance of the consensus (weighted only)
    tw = _TwoOthers(n, nj, len(others)) if rnd.two_on else None
    for c0 in range(0, n, _CHUNK):  # chunks of frames: the stacked temporaries stay bounded
        c = slice(c0, min(n, c0 + _CHUNK))
        xs, oks = [], []
        for k in others:
            src = rnd.with4[k] if rnd.two_on else rnd.views[k].other.positions
            xk, okk = rnd.cache.resample(k, s, src, rnd.views[k].other.valid, params.max_gap_s * 1e9, c)
            xs.append(xk)
            oks.append(okk)
        if rnd.two_on:
            inf = np.stack([xk[..., 3] > 0 for xk in xs])
            xs = [xk[..., :3] for xk in xs]
        if sg is None:
            cons[c] = _median_others(xs, oks, params.min_others)
        else:
            cons[c], var[c] = _weighted_others(xs, oks, sg, params)
        if tw is not None:
            x, ok = np.stack(xs), np.stack(oks)
            tw.gather(c, x, ok, inf, sg, own.positions[c], own.valid[c], cons[c], var[c], params, rnd.detecting)
    rule = np.where(np.isfinite(cons).all(axis=2), Rule.CONSENSUS, Rule.NONE).astype(np.int8)
    if tw is not None:
        assert rnd.bone_lengths is not None  # set whenever the two-others rule is on
        tw.finish(cons, var, rule, own.positions, own.state != TrackingState.TRACKED, rnd.js.bone_index,
                  rnd.bone_lengths, params, rnd.detecting)
    return _Consensus(cons, var, rule, None if tw is None else tw.bones_fit)


def _compared(own_pos: np.ndarray, own_ok: np.ndarray, idx: np.ndarray, idx0: np.ndarray, cons: _Consensus,
              swap: np.ndarray, params: CrossViewParams) -> Deviation:
    """The Deviation of one sensor from its consensus, back in clean labels.

    own_pos float64 (n, J, 3) m and own_ok bool (n, J): the sensor in the reference frame,
    aligned labels (legs swapped where compared swapped); idx int64 (n, J) their clean labels;
    idx0 int64 (J,) the mirror permutation (for the per-joint counts); swap bool (n,) the
    frames compared leg-swapped.
    """
    n, nj = own_ok.shape
    res = own_pos - cons.cons
    cmp_ok = own_ok & finite3(res)
    np.copyto(res, np.nan, where=rep3(~cmp_ok))
    n_cmp = cmp_ok.sum(axis=0)
    if params.subtract_offset:
        res -= np.nan_to_num(_nanmedian0(res))[None]  # (J, 3) the view's systematic offset
    # back to clean labels (idx is a permutation per frame)
    inv = _inverse_index(_flat_index(idx))
    e_cl = _take(norm3(res), inv)
    r_cl = _take(res, inv)
    se_cl = _take(np.sqrt(np.where(cmp_ok, cons.var, np.nan)), inv)
    rule_cl = _take(np.where(cmp_ok, cons.rule, Rule.NONE).astype(np.int8), inv)
    fit_cl = _take(cons.bones_fit & cmp_ok, inv) if cons.bones_fit is not None else np.zeros((n, nj), bool)
    n_cl = np.zeros(nj, dtype=np.int64)
    n_cl[idx0] = n_cmp  # joint counts: the mirror permutation (leg swaps are rare)
    return Deviation(e_cl, n_cl, r_cl, swap, se_cl, rule_cl, fit_cl)


class _TwoOthers:
    """What the two-others rule needs of one judged sensor, gathered chunk by chunk (others
    ``a``, ``b`` where exactly two have the joint, agreement flags, the neighbours' median),
    then decided on the whole series (the window rules need the surrounding frames)."""

    def __init__(self, n: int, nj: int, m: int) -> None:
        self.two = np.zeros((n, nj), bool)
        self.a = np.full((n, nj, 3), np.nan)
        self.b = np.full((n, nj, 3), np.nan)
        self.inf = np.zeros((2, n, nj), bool)
        self.w = np.ones((2, n, nj))
        self.ia = np.zeros((2, n, nj), np.intp)
        self.nb = np.full((n, nj, 3), np.nan)
        self.agree = np.zeros((m + 1, n, nj), bool)  # row 0: the judged sensor, then the others
        self.compared = np.zeros((m + 1, n, nj), bool)
        self.bones_fit = np.zeros((n, nj), bool)

    def gather(self, c: slice, x: np.ndarray, ok: np.ndarray, inf: np.ndarray, sg: np.ndarray | None,
               own: np.ndarray, own_ok: np.ndarray, cons: np.ndarray, var: np.ndarray,
               params: CrossViewParams, detecting: bool) -> None:
        two = ok.sum(axis=0) == 2
        order = np.argsort(~ok, axis=0, kind="stable")[:2]  # (2, c, J): the two valid others first
        xa = np.take_along_axis(x, order[..., None], axis=0)
        self.two[c] = two
        self.a[c], self.b[c] = xa[0], xa[1]
        self.inf[:, c] = np.take_along_axis(inf, order, axis=0)
        self.ia[:, c] = order
        if sg is not None:
            s2 = np.where(np.isfinite(sg) & (sg > 0), sg, np.nan)[:, None, :] ** 2  # (m, 1, J)
            w = 1.0 / np.broadcast_to(s2, ok.shape)
            w = np.where(np.isfinite(w), w, 1.0)
            self.w[:, c] = np.take_along_axis(w, order, axis=0)
        if detecting:
            return
        # agreement flags (within agree_m) of every candidate with some other, for the window share
        cand = np.concatenate([own[None], x])
        cok = np.concatenate([own_ok[None], ok])
        ag = params.agree_m
        for i in range(len(cand)):
            close = np.zeros(cok.shape[1:], bool)
            for j in range(len(cand)):
                if j != i:
                    with np.errstate(invalid="ignore"):
                        close |= cok[j] & (np.linalg.norm(cand[i] - cand[j], axis=-1) <= ag)
            self.agree[i, c] = cok[i] & close
            self.compared[i, c] = cok[i] & (cok.sum(axis=0) >= 2)
        self.nb[c] = masked_median(np.moveaxis(cand, 0, -3), np.moveaxis(cok, 0, -2))

    def finish(self, cons: np.ndarray, var: np.ndarray, rule: np.ndarray, own: np.ndarray, own_inf: np.ndarray,
               bones: np.ndarray, lengths: np.ndarray, params: CrossViewParams, detecting: bool) -> None:
        """Write the decisions into ``cons``/``var``/``rule`` (n, J[, 3]) in place."""
        two = self.two & ~np.isfinite(cons).all(axis=2)  # a >= 3 consensus (min_others 2) is kept
        if not two.any():
            return
        a, b, wa, wb = self.a, self.b, self.w[0], self.w[1]
        if detecting:
            with np.errstate(invalid="ignore"):
                pair = two & (np.linalg.norm(a - b, axis=-1) <= params.agree_m)
            cons[pair] = ((wa[..., None] * a + wb[..., None] * b) / (wa + wb)[..., None])[pair]
            var[pair] = (CHI3_MEDIAN**-2 / (wa + wb))[pair]
            rule[pair] = Rule.PAIR
            return
        ok_o = np.isfinite(own).all(axis=2)
        two &= ok_o
        # the agreed track: the consensus where there is one, else an agreeing pair of the three
        with np.errstate(invalid="ignore"):
            d_ab = np.linalg.norm(a - b, axis=-1)
            d_oa = np.linalg.norm(own - a, axis=-1)
            d_ob = np.linalg.norm(own - b, axis=-1)
        ag = params.agree_m
        track = np.where(np.isfinite(cons), cons, np.nan)
        for m_, val in ((self.two & (d_ab <= ag), 0.5 * (a + b)), (self.two & (d_oa <= ag) & (d_oa <= d_ob),
                        0.5 * (own + a)), (self.two & (d_ob <= ag), 0.5 * (own + b))):
            m_ = m_ & ~np.isfinite(track).all(axis=2)
            track[m_] = val[m_]
        track_ok = np.asarray(np.isfinite(track).all(axis=2))
        share = window_share(self.agree, self.compared, params.window_frames)
        s_ab = np.take_along_axis(share[1:], self.ia, axis=0)
        errs = (bone_error(own, self.nb, bones, lengths), bone_error(a, self.nb, bones, lengths),
                bone_error(b, self.nb, bones, lengths))
        anchor, r2, fit = decide(own, own_inf, a, b, self.inf[0], self.inf[1], wa, wb, two, track, track_ok, errs,
                            (share[0], s_ab[0], s_ab[1]), params)
        cons[two] = anchor[two]
        var[two] = np.where(r2 == Rule.PAIR, CHI3_MEDIAN**-2 / (wa + wb), np.nan)[two]
        rule[two] = r2[two]
        self.bones_fit = fit & two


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
    calls = _Calls.empty(sks, nj)
    warn = ""
    need = min(2, params.min_others) if two_others_on(params, len(names)) else params.min_others
    if len(names) < need + 1:
        warn = (f"cross-view pass: {len(names)} sensor(s), a consensus needs {need} others: "
                "nothing flagged")
        log.warning("%s", warn)
    else:
        _judge(results, calibrations, params, leg_swaps, calls)
    out: dict[str, Any] = {}
    info: dict[str, CrossViewInfo] = {}
    for s in names:
        out[s] = _with_calls(results[s], calls, s, warn)
        info[s] = CrossViewInfo(deviation_m=calls.dev[s], threshold_m=calls.thr[s], flagged=calls.flagged[s],
                                se_m=calls.ses[s], rule=calls.rules[s])
    return out, info


@dataclasses.dataclass(eq=False)
class _Calls:
    """The pass's per-sensor state (own frames, clean labels), replaced round by round.

    Attributes (each sensor -> array):
        flagged: bool (n, J), the CROSS_VIEW calls.
        dev: float64 (n, J), ``e`` (m) of the last round; ses: float64 (n, J), its consensus'
            per-axis standard error (m); thr: float64 (2, J), the TRACKED / INFERRED thresholds (m).
        swaps: bool (n,), frames compared leg-swapped; rules: int8 (n, J), the deciding Rule.
    """

    flagged: dict[str, np.ndarray]
    dev: dict[str, np.ndarray]
    ses: dict[str, np.ndarray]
    thr: dict[str, np.ndarray]
    swaps: dict[str, np.ndarray]
    rules: dict[str, np.ndarray]

    @classmethod
    def empty(cls, sks: dict[str, Skeletons], nj: int) -> _Calls:
        """Nothing flagged, nothing compared (NaN deviations and thresholds)."""
        return cls(flagged={s: np.zeros((sk.n_frames, nj), dtype=bool) for s, sk in sks.items()},
                   dev={s: np.full((sk.n_frames, nj), np.nan) for s, sk in sks.items()},
                   ses={s: np.full((sk.n_frames, nj), np.nan) for s, sk in sks.items()},
                   thr={s: np.full((2, nj), np.nan) for s in sks},
                   swaps={s: np.zeros(sk.n_frames, dtype=bool) for s, sk in sks.items()},
                   rules={s: np.zeros((sk.n_frames, nj), np.int8) for s, sk in sks.items()})


def _judge(results: dict[str, Any], calibrations: dict[str, Calibration], params: CrossViewParams,
           leg_swaps: dict[str, np.ndarray] | None, calls: _Calls) -> None:
    """The rounds of the pass, written into ``calls``: round 0 (the plain median) gives each
    sensor-joint's scale (the weights) and the frames to compare with the legs relabelled;
    then ``params.rounds`` rounds, each leaving the previous round's calls out of the consensus."""
    names = list(results)
    sks = {s: results[s].skeletons for s in names}
    judged = {s: sks[s].valid & ~results[s].unusable[None] for s in names}
    two_on = two_others_on(params, len(names))
    cache = Resampler()
    lengths = None
    if two_on:  # the subject's bone lengths over the session (frame-free: own frames will do)
        js = sks[names[0]].joint_set
        lengths = session_bone_lengths([sks[s].positions for s in names],
                                       [judged[s] & (sks[s].state == TrackingState.TRACKED) for s in names],
                                       js.bone_index)
    d0 = cross_view_deviation(sks, calibrations, params, RoundInputs(leg_swaps=leg_swaps, bone_lengths=lengths),
                              cache=cache)
    calls.swaps = {s: d0[s].leg_swaps for s in names}
    sigma = None
    if params.consensus == "weighted":
        sigma = {s: _nanmedian0(np.where(judged[s], d0[s].e, np.nan)) for s in names}
    for _ in range(params.rounds):
        d = cross_view_deviation(sks, calibrations, params, RoundInputs(leg_swaps=calls.swaps, exclude=calls.flagged,
                                                                        sigma=sigma, bone_lengths=lengths),
                                 cache=cache)
        for s in names:
            _judge_sensor(s, d[s], judged[s], sks[s].state, params, two_on, calls)


def _judge_sensor(s: str, d: Deviation, judged: np.ndarray, state: np.ndarray, params: CrossViewParams,
                  two_on: bool, calls: _Calls) -> None:
    """One round's calls of sensor ``s`` from its Deviation ``d`` (judged bool (n, J): the
    samples the first pass accepted and that are usable; state uint8 (n, J) clean labels)."""
    e = d.e
    nj = e.shape[1]
    scale = params.k_scale * _nanmedian0(np.where(judged, e, np.nan)) if params.k_scale > 0 else np.zeros(nj)
    t = np.stack([np.maximum(params.max_dev_m, scale), np.maximum(params.max_dev_inferred_m, scale)])
    t[:, d.n_cmp < params.min_frames] = np.nan
    inferred = (state != TrackingState.TRACKED) & ~d.bones_fit
    c = _calls(e, d.se, inferred, t, params)
    if two_on:
        # a call stands where this round cannot compare the sample any more: in a
        # 3-sensor rig, leaving out the previous calls of the others can leave one
        c |= calls.flagged[s] & ~np.isfinite(e)
    calls.flagged[s] = judged & c
    calls.dev[s], calls.thr[s], calls.ses[s] = e, t, d.se
    calls.rules[s] = np.where(judged & np.isfinite(t[0])[None], d.rule, Rule.NONE).astype(np.int8)


def _with_calls(r: Any, calls: _Calls, s: str, warn: str) -> Any:
    """CleanResult ``r`` of sensor ``s`` with its CROSS_VIEW calls rejected and counted in its
    summary (``warn``, when not empty, added to the summary's warnings)."""
    sk = r.skeletons
    js = sk.joint_set
    nj = len(js)
    f, thr, rules = calls.flagged[s], calls.thr[s], calls.rules[s]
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
        "calls": int(f.sum()), "leg_swap_frames": int(calls.swaps[s].sum()),
        "threshold_mm": {js.joints[j]: round(float(thr[0, j]) * 1e3, 1) for j in range(nj)
                         if np.isfinite(thr[0, j])},
        "not_judged": [js.joints[j] for j in range(nj) if not np.isfinite(thr[0, j])],
        # which rule chose what each judged sample was compared with, and its calls
        "rules": {rl.name.lower(): {"decided": int((rules == rl).sum()), "calls": int((f & (rules == rl)).sum())}
                  for rl in Rule if rl != Rule.NONE},
    }
    if warn:
        summ["warnings"] = [*summ.get("warnings", []), warn]
    return dataclasses.replace(r, skeletons=sk.with_(positions=pos, valid=valid, reason=reason), summary=summ)
