"""Align stage parameters: typed, frozen, defaults and constraints in this one place.

A pipeline TOML section ``[align]`` maps 1:1 onto :class:`AlignParams`; the nested
dataclasses are the sub-tables ``[align.timesync]``, ``[align.resample]``, ``[align.facing]``
and ``[align.rigid]``, read by :func:`kinlog.params.loader.from_table`.
"""

from __future__ import annotations

from dataclasses import dataclass

from kinlog.params.constraints import AnyOf, Interval, OneOf, Params, Rule, Satisfies, Type, param

_POS = Interval(float, 0, None, closed="neither")
_NONNEG = Interval(float, 0, None)
_FRACTION = Interval(float, 0, 1, closed="left")  # [0, 1)


@dataclass(frozen=True)
class TimeSyncParams(Params):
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
            this fraction (in (0, 1]) of the largest overlap any lag reaches are not
            considered: the sensors of one session record the same walk, and a partial overlap
            of two walks can correlate by chance about as well as a true match (figures:
            docs/CHANGELOG.md). With 0.8 a sensor started or stopped up to a fifth of the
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
            gait alias beyond the edge; the case that showed it: docs/CHANGELOG.md), seconds,
            in [0, half search window). Such a sensor goes to ``chain``.
        offset_std_floor_s: added (in quadrature) to the offset's standard error from the
            spread of the windowed offsets: noise that grows with the distance to the camera
            distorts a sensor's distance signals by gait phase, the same in every window, so
            the windows' spread alone understates the error (seconds, in [0, 1); the
            measurements behind the default: docs/CHANGELOG.md).
        chain: a sensor whose clock has no clear peak against the reference (a gait alias as
            high as the peak: short sessions, a view that sees the legs badly) is synchronised
            against every other sensor already synchronised to the reference instead, and the
            two clock maps are composed; the clearest peak (largest margin) wins. Off: such
            a sensor is an error.
    """

    _section = "align.timesync"
    _rules = (
        Rule(("edge_guard_s",), lambda p: p.edge_guard_s < p.half_window_s,
             'must be < max_offset_s (fine_window_s with max_offset_s = "auto")'),
        Rule(("window_search_s",), lambda p: p.window_search_s <= p.half_window_s,
             'must be <= max_offset_s (fine_window_s with max_offset_s = "auto")'),
        Rule(("window_s", "window_search_s"), lambda p: p.window_s > 2 * p.window_search_s,
             "must exceed twice window_search_s"),
        Rule(("global_span_s", "min_overlap_s"), lambda p: p.global_span_s >= 2 * p.min_overlap_s,
             "must be >= 2 * min_overlap_s"),
    )

    enabled: bool = True
    search_center_s: float = param(0.0, Interval(float, None, None, finite=True))
    max_offset_s: float | str = param("auto", AnyOf(OneOf("auto"), Interval(float, 0, 10, closed="right")))
    fine_window_s: float = param(0.25, Interval(float, 0, 0.5, closed="right"))
    coarse_rate_hz: float = param(30.0, Interval(float, 1, 240))
    coarse_min_score: float = param(0.3, _FRACTION)
    coarse_min_margin: float = param(0.005, _FRACTION)
    coarse_min_overlap: float = param(0.8, Interval(float, 0, 1, closed="right"))
    prior_window_s: float = param(0.5, Interval(float, 0, 10))
    signal_rate_hz: float = param(240.0, Interval(float, 10, 2000))
    min_peak_corr: float = param(0.5, Interval(float, 0, 1, closed="neither"))
    min_peak_margin: float = param(0.1, _FRACTION)
    min_overlap_s: float = param(5.0, _POS)
    fit_drift: bool = True
    window_s: float = 10.0
    window_step_s: float = param(5.0, _POS)
    min_drift_span_s: float = param(30.0, _POS)
    window_search_s: float = param(0.1, _POS)
    global_span_s: float = 120.0
    min_signal_std_m: float = param(0.01, _NONNEG)
    tracked_only: bool = True
    edge_guard_s: float = param(0.05, _NONNEG)
    offset_std_floor_s: float = param(0.002, _FRACTION)
    chain: bool = True


    @property
    def half_window_s(self) -> float:
        """Half width of the fine search: ``fine_window_s`` with ``max_offset_s = "auto"``, else
        ``max_offset_s``."""
        return self.fine_window_s if self.max_offset_s == "auto" else float(self.max_offset_s)


@dataclass(frozen=True)
class ResampleParams(Params):
    """Resampling every sensor onto the reference timeline.

    Attributes:
        max_gap_s: interpolate linearly between two measured frames only when they are at
            most this far apart (seconds, on the sensor's clock); longer gaps become missing with
            ``Reason.GAP``. 0.1 s is three Kinect frames: one or two dropped frames are bridged,
            a lost body is not.
    """

    _section = "align.resample"

    max_gap_s: float = param(0.1, Interval(float, 0, 2.0, closed="right"))



@dataclass(frozen=True)
class FacingParams(Params):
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

    _section = "align.facing"

    detect_mirror: bool = True
    min_mirror_score: float = param(0.2, _FRACTION)
    min_mirror_residual_ratio: float = param(0.7, Interval(float, 0, 1, closed="neither"))
    detect_leg_swaps: bool = True
    leg_swap_margin_m: float = param(0.03, _NONNEG)
    leg_swap_ratio: float = param(0.6, Interval(float, 0, 1, closed="right"))
    leg_swap_rounds: int = param(2, Interval(int, 0, 10))



@dataclass(frozen=True)
class RigidParams(Params):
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
            this RMS along its main direction (IRLS-weighted), metres, >= 0. A walking
            subject's joints move several cm about their means, a subject standing still only
            by the noise (~1-1.5 cm for Kinect joints); the measured margins: docs/CHANGELOG.md.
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

    _section = "align.rigid"
    _rules = (Rule(("max_pairs", "min_pairs"), lambda p: p.max_pairs >= p.min_pairs, "must be >= rigid.min_pairs"),)

    robust: str = param("tukey", OneOf("huber", "tukey", "none"))
    robust_k: float = param(6.0, _POS)
    max_iter: int = param(30, Interval(int, 1, 1000))
    tol: float = param(1e-7, _POS)
    min_pairs: int = param(300, Interval(int, 3, None))
    min_frames: int = param(30, Interval(int, 1, None))
    max_rotation_std_deg: float = param(0.25, _POS)
    min_spread_m: float = param(0.05, _NONNEG)
    min_motion_m: float = param(0.03, _NONNEG)
    joint_weights: bool = False
    joint_offsets: bool = True
    bias_prior_m: float = param(0.015, _POS)
    noise_corr_frames: float = param(15.0, Interval(float, 1, None))
    tracked_only: bool = True
    max_pairs: int = param(120_000, Interval(int, 1, None))
    chain: bool = True



@dataclass(frozen=True)
class AlignParams(Params):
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
        chunk_s: seconds of log time per chunk (0 = the whole session at once). A session
            longer than this is aligned in chunks (``kinlog.stages.align.chunked``): the clocks
            from windowed offsets gathered chunk by chunk (each estimation chunk at least
            ``timesync.global_span_s`` long) and fitted once, the reference, mirroring and rigid
            transforms from a bounded subsample of frames, then each chunk resampled,
            transformed and written before the next is read. Shorter sessions: one chunk,
            computed exactly as the whole session.
    """

    _section = "align"

    reference: str = param("auto", Type((str,)), Satisfies(bool, "must be a sensor name or \"auto\""))
    timesync: TimeSyncParams = param(factory=TimeSyncParams)
    resample: ResampleParams = param(factory=ResampleParams)
    facing: FacingParams = param(factory=FacingParams)
    rigid: RigidParams = param(factory=RigidParams)
    calibration: str = param("", Type((str,)))
    foxglove: bool = True
    chunk_s: float = param(120.0, Interval(float, 0, None, finite=True))
