"""Align stage parameters: typed, frozen, defaults in this one place.

A pipeline TOML section ``[align]`` maps 1:1 onto :class:`AlignParams`; the nested
dataclasses are the sub-tables ``[align.timesync]``, ``[align.resample]``, ``[align.facing]``
and ``[align.rigid]``. :func:`params_from_dict` builds one and rejects unknown keys.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from kinlog.errors import ParameterError


def _check(cond: bool, name: str, value: object, why: str) -> None:
    if not cond:
        raise ParameterError(f"align parameter {name}={value!r}: {why}")


@dataclass(frozen=True)
class TimeSyncParams:
    """Clock offset and drift of each sensor relative to the reference, from the data.

    Attributes:
        enabled: estimate clocks from the data; when false every host clock is taken as the
            reference clock (offset 0, drift 0), e.g. for hardware-synchronised rigs.
        search_center_s: centre of the offset search window when ``max_offset_s`` is a
            number, seconds (host clocks that are NTP-synchronised are within a few tens of ms
            of each other, so 0).
        max_offset_s: ``"auto"`` (default): any offset at which the two recordings overlap by
            ``min_overlap_s`` - a coarse search over the whole overlap (the lower trunk's 3-D path
            about its mean, correlated under the best rotation at every lag: the body's slow
            wander and sway do not repeat with the gait) picks the offset to within a few
            frames, the fine search then refines it within ``+- fine_window_s``. So device
            clocks that start at each camera's power-on (Azure Kinect offline-processor
            JSON) or PCs without NTP (seconds to minutes apart) synchronise as NTP clocks do.
            A number: only ``search_center_s +- max_offset_s`` is searched, by the fine search
            alone (the behaviour before the coarse search existed; gait is periodic - a step
            every ~0.55 s, a stride every ~1.1 s - so a window wider than one stride either
            side of the centre would let gait aliases in).
        fine_window_s: with ``max_offset_s = "auto"``, the fine search's half width around the
            coarse offset, seconds: less than half a step, so no step alias is inside it.
        coarse_rate_hz: grid rate of the coarse search (its peak is refined by a parabola).
        coarse_min_score: the coarse peak (trajectory correlation under the best rotation,
            0-1) must reach this; a subject standing still or recordings of different times
            stay below it.
        coarse_min_margin: ... and beat every other local maximum farther than
            ``fine_window_s`` away (the gait aliases one stride or more off) by this much.
        coarse_min_overlap: lags at which the recordings' trunk samples overlap by less than
            this fraction of the largest overlap any lag reaches are not considered: the
            sensors of one session record the same walk, and a partial overlap of two 20 s
            walks correlates by chance about as well as a true match (two simulated subjects:
            r 0.48-0.83 at 11-13 s of 20 s overlap, where the true match of either gave
            0.65-0.99 at full overlap). A sensor started or stopped up to a fifth of the
            shorter recording late is still searched.
        prior_window_s: the prior on small offsets (host clocks roughly synchronised, NTP):
            when the coarse search cannot tell two or more candidates apart (within
            ``coarse_min_margin``) and exactly one of them lies within ``search_center_s +-
            prior_window_s``, that one is taken - the assumption the fixed +-0.5 s window made
            for every sensor, used here only to break a tie. And when the trunk carries no
            timing at all (coarse r below ``coarse_min_score``: a trunk that does not move)
            while the recordings began within 10 s of each other, the fine search alone within
            ``search_center_s +- prior_window_s``. 0: no prior (clocks known to be far apart,
            or a tie is an error).
        signal_rate_hz: rate of the uniform grid the pose-invariant signals are interpolated
            onto before correlating (sub-frame precision before the parabolic refinement).
        min_peak_corr: the correlation peak (mean Pearson r over the channels) must reach this.
        min_peak_margin: the chosen peak must exceed the best other local maximum in the window
            by this much (difference of mean Pearson r): "a clear peak", not a gait alias.
        min_overlap_s: shortest common stretch of valid signal needed for an offset, seconds.
        fit_drift: fit a linear drift from windowed offsets.
        window_s: window length for the drift fit, seconds.
        window_step_s: hop between drift windows, seconds.
        min_drift_span_s: sessions shorter than this get drift 0 (too short to measure it).
        window_search_s: half width of the search around the global offset inside a window.
        global_span_s: the global offset search (and the channel weights) use the first this
            many seconds of the overlap; windows after it search around the offset predicted
            from the preceding windows, so a long session's drift (up to ~100 ppm between two
            PCs: 0.36 s an hour) is followed instead of smearing one whole-session peak.
        min_signal_std_m: a distance signal that varies less than this (standing still) carries
            no timing information.
        tracked_only: build the signals from joints the sensor reported TRACKED only; an
            inferred (occluded) joint follows the truth with a lag, which would bias the offset.
        edge_guard_s: a correlation peak closer than this to an edge of the search window is
            not taken (its far flank lies outside the window, so it may be the near side of a
            gait alias beyond the edge: seed 64, 20 s, kinect4 peaked at -499 ms, a step from
            the truth, inside a +-500 ms window). Such a sensor goes to ``chain``.
        offset_std_floor_s: added (in quadrature) to the offset's standard error from the
            spread of the windowed offsets: noise that grows with the distance to the camera
            distorts a sensor's distance signals by gait phase, the same in every window (with
            the noise as the only fault the signal of one sensor peaks 0.5-2.8 ms off the
            truth), so the windows' spread alone understates the error (short sessions: 20 s
            errors / reported std had a 90th percentile of 6 without it).
        chain: a sensor whose clock has no clear peak against the reference (a gait alias as
            high as the peak: short sessions, a view that sees the legs badly) is synchronised
            against every other sensor already synchronised to the reference instead, and the
            two clock maps are composed; the clearest peak (largest margin) wins. Off: such
            a sensor is an error.
    """

    enabled: bool = True
    search_center_s: float = 0.0
    max_offset_s: float | str = "auto"
    fine_window_s: float = 0.25
    coarse_rate_hz: float = 30.0
    coarse_min_score: float = 0.3
    coarse_min_margin: float = 0.005
    coarse_min_overlap: float = 0.8
    prior_window_s: float = 0.5
    signal_rate_hz: float = 240.0
    min_peak_corr: float = 0.5
    min_peak_margin: float = 0.1
    min_overlap_s: float = 5.0
    fit_drift: bool = True
    window_s: float = 10.0
    window_step_s: float = 5.0
    min_drift_span_s: float = 30.0
    window_search_s: float = 0.1
    global_span_s: float = 120.0
    min_signal_std_m: float = 0.01
    tracked_only: bool = True
    edge_guard_s: float = 0.05
    offset_std_floor_s: float = 0.002
    chain: bool = True

    def __post_init__(self) -> None:
        _check(math.isfinite(self.search_center_s), "timesync.search_center_s", self.search_center_s, "must be finite")
        auto = self.max_offset_s == "auto"
        _check(auto or (isinstance(self.max_offset_s, (int, float)) and not isinstance(self.max_offset_s, bool)
                        and 0 < self.max_offset_s <= 10),
               "timesync.max_offset_s", self.max_offset_s, "must be \"auto\" or in (0, 10] s")
        _check(0 < self.fine_window_s <= 0.5, "timesync.fine_window_s", self.fine_window_s, "must be in (0, 0.5] s")
        _check(1 <= self.coarse_rate_hz <= 240, "timesync.coarse_rate_hz", self.coarse_rate_hz,
               "must be in [1, 240] Hz")
        _check(0 <= self.coarse_min_score < 1, "timesync.coarse_min_score", self.coarse_min_score, "must be in [0, 1)")
        _check(0 <= self.coarse_min_margin < 1, "timesync.coarse_min_margin", self.coarse_min_margin,
               "must be in [0, 1)")
        _check(0 <= self.prior_window_s <= 10, "timesync.prior_window_s", self.prior_window_s, "must be in [0, 10] s")
        _check(0 < self.coarse_min_overlap <= 1, "timesync.coarse_min_overlap", self.coarse_min_overlap,
               "must be in (0, 1]")
        _check(0 <= self.offset_std_floor_s < 1, "timesync.offset_std_floor_s", self.offset_std_floor_s,
               "must be in [0, 1) s")
        _check(0 <= self.edge_guard_s < self.half_window_s, "timesync.edge_guard_s", self.edge_guard_s,
               "must be in [0, max_offset_s) s (fine_window_s with max_offset_s = \"auto\")")
        _check(10 <= self.signal_rate_hz <= 2000, "timesync.signal_rate_hz", self.signal_rate_hz,
               "must be in [10, 2000] Hz")
        _check(0 < self.min_peak_corr < 1, "timesync.min_peak_corr", self.min_peak_corr, "must be in (0, 1)")
        _check(0 <= self.min_peak_margin < 1, "timesync.min_peak_margin", self.min_peak_margin, "must be in [0, 1)")
        _check(self.min_overlap_s > 0, "timesync.min_overlap_s", self.min_overlap_s, "must be > 0")
        _check(self.window_s > 2 * self.window_search_s, "timesync.window_s", self.window_s,
               "must exceed twice window_search_s")
        _check(self.window_step_s > 0, "timesync.window_step_s", self.window_step_s, "must be > 0")
        _check(self.min_drift_span_s > 0, "timesync.min_drift_span_s", self.min_drift_span_s, "must be > 0")
        _check(0 < self.window_search_s <= self.half_window_s, "timesync.window_search_s", self.window_search_s,
               "must be in (0, max_offset_s] (fine_window_s with max_offset_s = \"auto\")")
        _check(self.global_span_s >= 2 * self.min_overlap_s, "timesync.global_span_s", self.global_span_s,
               "must be >= 2 * min_overlap_s")
        _check(self.min_signal_std_m >= 0, "timesync.min_signal_std_m", self.min_signal_std_m, "must be >= 0")

    @property
    def half_window_s(self) -> float:
        """Half width of the fine search: ``fine_window_s`` with ``max_offset_s = "auto"``, else
        ``max_offset_s``."""
        return self.fine_window_s if self.max_offset_s == "auto" else float(self.max_offset_s)


@dataclass(frozen=True)
class ResampleParams:
    """Resampling every sensor onto the reference timeline.

    Attributes:
        max_gap_s: interpolate linearly between two measured frames only when they are at
            most this far apart (seconds, on the sensor's clock); longer gaps become missing with
            ``Reason.GAP``. 0.1 s is three Kinect frames: one or two dropped frames are bridged,
            a lost body is not.
    """

    max_gap_s: float = 0.1

    def __post_init__(self) -> None:
        _check(0 < self.max_gap_s <= 2.0, "resample.max_gap_s", self.max_gap_s, "must be in (0, 2] s")


@dataclass(frozen=True)
class FacingParams:
    """Whole-recording mirror detection and per-frame leg-swap detection.

    Attributes:
        detect_mirror: detect sensors that see the subject from behind (left/right swapped for
            the whole recording) and relabel them.
        min_mirror_score: |score| below this (cosine between the label-based and the
            label-free forward directions, median over frames) is "undecided" for the absolute
            detector; the cross-sensor vote then decides.
        min_mirror_residual_ratio: the relative check (rigid fit of the sensor to the reference
            with and without mirrored labels) flips a sensor only when the better labelling's
            robust residual is below this fraction of the other's.
        detect_leg_swaps: relabel per-frame leg swaps against the consensus of the other sensors.
        leg_swap_margin_m: swapped legs must be closer to the consensus by at least this much
            (mean over the leg joints, metres) ...
        leg_swap_ratio: ... and their mean distance at most this fraction of the unswapped one.
        leg_swap_rounds: detect - refit rounds.
    """

    detect_mirror: bool = True
    min_mirror_score: float = 0.2
    min_mirror_residual_ratio: float = 0.7
    detect_leg_swaps: bool = True
    leg_swap_margin_m: float = 0.03
    leg_swap_ratio: float = 0.6
    leg_swap_rounds: int = 2

    def __post_init__(self) -> None:
        _check(0 <= self.min_mirror_score < 1, "facing.min_mirror_score", self.min_mirror_score, "must be in [0, 1)")
        _check(0 < self.min_mirror_residual_ratio < 1, "facing.min_mirror_residual_ratio",
               self.min_mirror_residual_ratio, "must be in (0, 1)")
        _check(self.leg_swap_margin_m >= 0, "facing.leg_swap_margin_m", self.leg_swap_margin_m, "must be >= 0")
        _check(0 < self.leg_swap_ratio <= 1, "facing.leg_swap_ratio", self.leg_swap_ratio, "must be in (0, 1]")
        _check(0 <= self.leg_swap_rounds <= 10, "facing.leg_swap_rounds", self.leg_swap_rounds, "must be in [0, 10]")


@dataclass(frozen=True)
class RigidParams:
    """Rigid transform sensor -> reference from time-aligned joints.

    Attributes:
        robust: IRLS weight function on the residual norms: ``"huber"``, ``"tukey"`` or
            ``"none"`` (plain weighted Procrustes, the TLS solution for isotropic errors).
        robust_k: cut-off in units of the robust per-coordinate residual scale sigma (median
            residual norm / 1.538, the chi-3 median). Residual norms of 3D Gaussian inliers
            exceed 4 sigma with probability 0.1 %, so 6 keeps inliers nearly at full weight
            while Tukey rejects anything beyond 6 sigma (Huber down-weights it as c / r).
        max_iter: IRLS iterations.
        tol: stop when the transform changes less than this (rotation rad + translation m).
        min_pairs: fewest joint pairs (valid in both sensors at the same reference time).
        min_frames: fewest distinct frames among the pairs.
        max_rotation_std_deg: a fit whose predicted rotation standard error (from the
            residual scale and the spread of the points) exceeds this is degenerate.
        min_spread_m: what determines the rotation (the joints' motion about their means with
            ``joint_offsets``, else the joints) must extend at least this much (RMS) along its
            second principal axis; a walking subject's joints swing ~0.1-0.2 m fore-aft and
            ~0.05 m up-down, a subject standing still only by the noise.
        min_motion_m: with ``joint_offsets``, the joints' motion about their means must reach
            this RMS along its main direction (IRLS-weighted). Walking: 8-14 cm in the final
            fits of 16 simulated 20 s sessions, less in an intermediate fit whose robust
            weights dropped much of a limb (4.6 cm once: seed 64, kinect4, which 5 cm refused);
            standing still: the noise, ~1-1.5 cm for Kinect joints.
        joint_weights: weight each joint by its inverse residual variance (a foot or a hand
            seen edge-on is far noisier than the pelvis), clipped to 1/9..9 of the average.
        joint_offsets: estimate a constant offset per joint between the two views (each
            view's systematic per-joint bias: Kinect puts joints on the surface it sees) as a
            MAP estimate under a Gaussian prior of RMS ``bias_prior_m`` per coordinate, jointly
            with the transform (alternating). Off: plain robust Procrustes.
        bias_prior_m: prior RMS per coordinate of the relative per-joint bias of two views.
        noise_corr_frames: consecutive frames whose noise is correlated (an effective sample
            is this many frames), for the offsets' shrinkage.
        tracked_only: use only joints both sensors reported TRACKED: an inferred joint is
            the sensor's guess at something it cannot see (drifting towards the visible side),
            a systematic, view-dependent error that robust weights do not fully remove.
        max_pairs: the IRLS fit uses at most about this many joint pairs: beyond it every k-th
            frame is kept (evenly over the session). 120 000 pairs are ~4 min of ~15 tracked
            joints at 30 Hz; consecutive frames' errors are correlated over ~``noise_corr_frames``
            anyway, so keeping every k-th frame (k <= 15 up to an hour) loses little, and the
            rotation's standard error from that many pairs is ~0.01 deg, far below the error
            budget. Long sessions then cost no more here than a 4-minute one.
        chain: when a sensor has too few pairs with the reference, fit it to an already
            fitted sensor instead and compose (a spanning tree over pairwise fits).
    """

    robust: str = "tukey"
    robust_k: float = 6.0
    max_iter: int = 30
    tol: float = 1e-7
    min_pairs: int = 300
    min_frames: int = 30
    max_rotation_std_deg: float = 0.25
    min_spread_m: float = 0.05
    min_motion_m: float = 0.03
    joint_weights: bool = False
    joint_offsets: bool = True
    bias_prior_m: float = 0.015
    noise_corr_frames: float = 15.0
    tracked_only: bool = True
    max_pairs: int = 120_000
    chain: bool = True

    def __post_init__(self) -> None:
        _check(self.robust in ("huber", "tukey", "none"), "rigid.robust", self.robust,
               "must be 'huber', 'tukey' or 'none'")
        _check(self.robust_k > 0, "rigid.robust_k", self.robust_k, "must be > 0")
        _check(1 <= self.max_iter <= 1000, "rigid.max_iter", self.max_iter, "must be in [1, 1000]")
        _check(self.tol > 0, "rigid.tol", self.tol, "must be > 0")
        _check(self.min_pairs >= 3, "rigid.min_pairs", self.min_pairs, "must be >= 3")
        _check(self.max_pairs >= self.min_pairs, "rigid.max_pairs", self.max_pairs, "must be >= rigid.min_pairs")
        _check(self.min_frames >= 1, "rigid.min_frames", self.min_frames, "must be >= 1")
        _check(self.max_rotation_std_deg > 0, "rigid.max_rotation_std_deg", self.max_rotation_std_deg, "must be > 0")
        _check(self.bias_prior_m > 0, "rigid.bias_prior_m", self.bias_prior_m, "must be > 0")
        _check(self.noise_corr_frames >= 1, "rigid.noise_corr_frames", self.noise_corr_frames, "must be >= 1")
        _check(self.min_spread_m >= 0, "rigid.min_spread_m", self.min_spread_m, "must be >= 0")


@dataclass(frozen=True)
class AlignParams:
    """All align parameters.

    Attributes:
        reference: the sensor whose clock and frame everything is brought into, or ``"auto"``
            (the default): chosen from the data, the sensor with the most TRACKED joint-frames
            among those overlapping every other in time and space (``reference.py``; on the
            paper's rig that is Kinect-3, the paper's reference).
        timesync, resample, facing, rigid: the sub-steps' parameters.
        calibration: a rig calibration JSON (``kinlog calibrate``, docs/align.md) whose
            transforms are used instead of estimating them; clocks, mirroring and leg swaps
            are still estimated from each session. ``""``: self-calibrate. In a pipeline file
            a relative path is relative to the pipeline file's folder. The align task reads
            it (this stage never opens files) and records it among its inputs.
        foxglove: an output option, not used by the stage: also write the ``/foxglove/scene``
            and ``/foxglove/tf`` channels into aligned.mcap (``kinlog.viz.foxglove``).
    """

    reference: str = "auto"
    timesync: TimeSyncParams = field(default_factory=TimeSyncParams)
    resample: ResampleParams = field(default_factory=ResampleParams)
    facing: FacingParams = field(default_factory=FacingParams)
    rigid: RigidParams = field(default_factory=RigidParams)
    calibration: str = ""
    foxglove: bool = True

    def __post_init__(self) -> None:
        _check(isinstance(self.reference, str) and bool(self.reference), "reference", self.reference,
               "must be a sensor name")
        _check(isinstance(self.calibration, str), "calibration", self.calibration, "must be a file path or ''")


def _build(cls: type, d: dict[str, Any], where: str) -> Any:
    if not isinstance(d, dict):
        raise ParameterError(f"align parameter {where or 'align'}: expected a table, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{where}.{key}" if where else key
        if key not in fields:
            known = ", ".join(fields)
            raise ParameterError(f"unknown align parameter {name!r} (known here: {known})")
        fk = fields[key]
        default = fk.default_factory() if fk.default_factory is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(default):
            kwargs[key] = _build(type(default), value, name)
            continue
        kwargs[key] = _coerce(value, fields[key].default, name)
    return cls(**kwargs)


def _coerce(value: Any, default: Any, name: str) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParameterError(f"align parameter {name}={value!r}: expected true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"align parameter {name}={value!r}: expected an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"align parameter {name}={value!r}: expected a number")
        return float(value)
    if default == "auto" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)  # "auto" or a number
    if isinstance(default, str) and not isinstance(value, str):
        raise ParameterError(f"align parameter {name}={value!r}: expected a string")
    return value


def params_from_dict(d: dict[str, Any] | None) -> AlignParams:
    """AlignParams from a pipeline ``[align]`` table (nested dicts for the sub-tables).

    Raises ParameterError naming the first unknown key or ill-typed / impossible value.
    """
    return _build(AlignParams, dict(d or {}), "")
