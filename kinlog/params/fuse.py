"""Fuse-stage parameters: typed frozen dataclasses, defaults in one place.

A pipeline TOML ``[fuse]`` table maps 1:1 onto :class:`FuseParams` (nested dataclasses are
nested tables: ``[fuse.consensus]``, ``[fuse.pairwise_variance]``, ``[fuse.kalman]``, ``[fuse.confidence]``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass

from kinlog.params.constraints import Interval, OneOf, Params, Rule, param

R_SOURCES = ("estimate", "class")
METHOD_NAMES = ("single", "average", "awf-paper", "confidence", "kalman", "pairwise-variance")
OLD_METHOD_NAMES = {"kinlog": "pairwise-variance"}  # old name -> name: old pipelines and files still load
SMOOTHERS = ("cv", "savgol", "none")


def method_names() -> tuple[str, ...]:
    """The fusion methods ``FuseParams.method`` accepts, asked at validation time.

    They are the names in :mod:`kinlog.stages.fuse.registry` once that module is loaded (a
    method can only have been registered through it); before, the built-ins ``METHOD_NAMES``
    (the same names: ``tests/stages/fuse/test_registry.py`` checks it), so reading a pipeline
    file imports no stage.
    """
    registry = sys.modules.get("kinlog.stages.fuse.registry")
    return tuple(registry.names()) if registry is not None else METHOD_NAMES


_POS = Interval(float, 0, None, closed="neither", finite=True)
_NONNEG = Interval(float, 0, None, finite=True)


@dataclass(frozen=True)
class ConfidenceParams(Params):
    """Weights from the Kinect tracking state (method ``confidence``; also the variance inflation
    of method ``pairwise-variance``: an inferred joint's variance is divided by ``inferred``).

    Attributes:
        tracked: weight of a joint the sensor reported TRACKED.
        inferred: weight of a joint reported INFERRED (0.1-0.3 are sensible; the SDK's inferred
            joints are guesses from the visible body, typically several cm off).
        not_tracked: weight of a NOT_TRACKED joint that is nevertheless valid (clean normally
            rejects these; 0 keeps them out).
    """

    _section = "fuse.confidence"

    tracked: float = param(1.0, _POS)
    inferred: float = param(0.2, _NONNEG)
    not_tracked: float = param(0.0, _NONNEG)



@dataclass(frozen=True)
class ConsensusParams(Params):
    """Cross-view consistency (beyond the paper): reject a sensor's joint that is far from the
    other sensors' robust consensus in that frame (``Reason.CROSS_VIEW``).

    Attributes:
        enabled: run the check (used by method ``pairwise-variance``; other methods only when ``all_methods``).
        all_methods: also apply it before ``average``/``awf-paper``/``confidence``/``kalman``
            (off by default so the baselines stay as the paper describes them).
        max_dev_m: a joint farther than this from the consensus (coordinate-wise median of the
            sensors valid at that frame) is rejected. Kinect v2 joint noise is 1-3 cm, so 0.15 m
            is more than 5 sigma of the noise while a mis-tracked limb or a swapped leg (tens of
            cm) is far beyond it. Metres, > 0.
        min_sensors: the median consensus is used with at least this many valid sensors (3).
        two_sensors: what happens when exactly two valid sensors are more than ``2 * max_dev_m``
            apart. ``"keep"`` (default): neither can be blamed from geometry, both are kept and
            the fused joint is marked INFERRED (counted as ``ambiguous``). ``"state"``: the one
            whose tracking state is worse (INFERRED vs TRACKED) is rejected, equal states as
            ``"keep"``. How the two compare on the real NTU set: docs/fuse.md.
    """

    _section = "fuse.consensus"

    enabled: bool = True
    all_methods: bool = False
    max_dev_m: float = param(0.15, _POS)
    min_sensors: int = param(3, Interval(int, 3, None))
    two_sensors: str = param("keep", OneOf("keep", "state"))


@dataclass(frozen=True)
class CvSmootherParams(Params):
    """The windowed constant-velocity smoother of the fused series and the bone-length
    projection (the default method ``pairwise-variance``; :mod:`kinlog.stages.fuse.smoother`, docs/fuse.md).

    Per joint class (trunk: spine, neck, head, hips; arm: shoulders, elbows; hand: wrists,
    hands, hand tips, thumbs; knee; foot: ankles, feet) a white-acceleration spectral density
    ``q_*`` (m^2/s^3) and the fused estimate's per-axis noise variance ``r_*`` (m^2); only
    ``q dt^3 / r`` matters; all > 0. With the default ``r_source = "estimate"`` the ``r_*`` are
    only the prior of each joint's own running estimate. Knees and feet get the largest ``q``:
    they accelerate hardest, at heel strike and toe-off. How the defaults were chosen:
    docs/CHANGELOG.md.

    Attributes:
        half_window: H; the smoother uses frames t-H..t+H and the streaming output is H frames
            late (10 = 0.33 s at 30 Hz; the RTS kernel has decayed to < 1 % by then).
        rate_hz: nominal frame rate (the model is in frames; the aligned timeline is the
            reference sensor's, whose frames are regular).
        r_source: where the measurement variance ``r`` of each joint comes from. ``"estimate"``
            (default): per joint, from kinlog's own fused-variance estimates, causally: the mean
            of ``sum_i W_i^2 sigma_i^2 / 3`` over the joint's fused frames up to t, with the
            class's ``r_*`` as a prior worth ``r_prior_frames`` frames (so it needs no constants
            from the simulator once a session has run a few seconds, and the noisiest joints,
            thumbs and hand tips, are smoothed more than the wrists of their class).
            ``"class"``: the fixed ``r_*`` per class (docs/fuse.md compares the two).
        r_prior_frames: weight of the class prior in the ``"estimate"`` mean, in frames.
        r_every_frames: the per-joint ``r`` is re-evaluated at the end of every block of this
            many frames (frame t uses the running mean up to the last block end <= t; before the
            first, the class prior); 10 like ``update_every``, so the streaming form pays for the
            evaluation once per block.
        lam_steps_per_octave: ``q dt^3 / r`` is rounded to this many steps per factor 2 (4:
            within +-9 %, far inside the flat region of the RMSE), so that a few kernels serve a
            whole session (one convolution per distinct value) and the streaming form finds the
            same kernels.
        bones: project the smoothed skeleton onto constant bone lengths.
        pelvis: also hold the hip-to-hip distance constant (the two hip joint centres sit on one
            rigid bone, the pelvis, which the Kinect bone tree does not contain).
        bone_window_frames: causal window of the bone-length means (frames).
        bone_min_samples: a bone needs this many frames in its window before it is projected.
        bone_iterations: sweeps of the projection (>= 0; 0 = none).
    """

    _section = "fuse.pairwise_variance.cv"

    half_window: int = param(10, Interval(int, 0, 30))
    rate_hz: float = param(30.0, _POS)
    q_trunk: float = param(2.0, _POS)
    q_arm: float = param(1.0, _POS)
    q_hand: float = param(0.5, _POS)
    q_knee: float = param(4.0, _POS)
    q_foot: float = param(4.0, _POS)
    r_trunk: float = param(3.1e-5, _POS)
    r_arm: float = param(1.04e-4, _POS)
    r_hand: float = param(2.82e-4, _POS)
    r_knee: float = param(2.2e-4, _POS)
    r_foot: float = param(1.31e-4, _POS)
    r_source: str = param("estimate", OneOf(*R_SOURCES))
    r_prior_frames: float = param(30.0, _POS)
    r_every_frames: int = param(10, Interval(int, 1, None))
    lam_steps_per_octave: int = param(4, Interval(int, 1, None))
    bones: bool = True
    pelvis: bool = True
    bone_window_frames: int = param(300, Interval(int, 1, None))
    bone_min_samples: int = param(10, Interval(int, 1, None))
    bone_iterations: int = param(3, Interval(int, 0, None))


    def q(self) -> tuple[float, ...]:
        """q per class, in the order of :data:`kinlog.stages.fuse.smoother.CLASSES`."""
        return (self.q_trunk, self.q_arm, self.q_hand, self.q_knee, self.q_foot)

    def r(self) -> tuple[float, ...]:
        """r per class, same order."""
        return (self.r_trunk, self.r_arm, self.r_hand, self.r_knee, self.r_foot)


@dataclass(frozen=True)
class PairwiseVarianceParams(Params):
    """kinlog's default estimator: per-joint noise variances from pairwise differences between
    sensors, in a sliding window, solved by least squares (optionally inflated for inferred
    joints), then a fixed-lag state-space smoother and a bone-length projection (``cv``).

    Attributes:
        window_frames: window length in frames, >= 2 (300 = 10 s at 30 Hz, about ten gait
            cycles: long enough to average over the gait, short enough to follow a sensor whose
            view of the subject changes over a session; docs/fuse.md).
        centered: False (default): the window ends at the frame (causal), so the streaming
            form gives the batch result. True: a centred window in the batch form (slightly
            lower RMSE, docs/fuse.md) with no streaming equivalent; the streaming form always
            uses the causal window.
        min_pair_samples: a sensor pair needs at least this many joint samples in the window for
            its difference variance to enter the least-squares solve.
        update_every: with the causal window, the variances are re-estimated every frame
            while the window fills (the first ``window_frames``, rounded down to whole blocks)
            and every this many frames after it (10 = 0.33 s; the frames in between use the
            last estimate), which saves most of the solve at a negligible cost against a 10 s
            window (batch and streaming alike, so they stay equal). 1 = every frame.
        prior_var_m2: prior variance (m^2, 3-D, i.e. summed over axes) for a sensor whose variance
            the pairs cannot identify (two sensors; a sensor without partners in the window). It
            enters the solve as a weak ridge term of weight ``prior_weight``.
        prior_weight: ridge weight relative to one pair equation.
        shrink_samples: n0. Each sensor's variance is shrunk toward the sample-weighted mean of
            the sensors' variances of that joint (that is, its weight toward the average's) with
            weight ``n0 / (n + n0)``, n = the sensor's samples in the window: a variance from n
            samples has a relative sampling error of about sqrt(2 / (3 (n - 1))), so the weights
            of the first seconds of a session are mostly noise (the posterior mean under a prior
            worth n0 samples that the sensors are equally noisy). Samples, >= 0; 30 = 1 s
            (docs/fuse.md). 0 = off.
        state_weights: also use the tracking state: variance / confidence weight (inferred joints
            get 1/0.2 = 5x the variance with the default ConfidenceParams). Off by default
            (why: docs/fuse.md). The cross-view check uses the state regardless (two
            disagreeing sensors).
        smooth_frames: after fusion, a local polynomial (Savitzky-Golay) fit over this many frames
            around each fused joint-frame, using only the valid fused samples in the window
            (0 or 1 = off). Kinect joint noise is correlated over only ~2 frames, so a short fit
            removes much of it while a quadratic follows gait motion. Centred (an odd number is
            required). Not applied in the causal variant (streaming, ``centered=False``) unless
            ``smooth_causal``: a fit evaluated at the end of its window extrapolates
            (docs/fuse.md).
        smooth_order: polynomial order of that fit (2 = quadratic).
        smooth_causal: apply the fit in the causal variant too (window ending at the frame).
        smoother: what follows the weighted fusion: ``"cv"`` (default) the windowed
            constant-velocity state-space smoother and the bone-length projection
            (``cv``), ``"savgol"`` the fit above (``smooth_*``), ``"none"``.
        cv: CvSmootherParams.
    """

    _section = "fuse.pairwise_variance"
    _rules = (
        Rule(("smooth_frames", "centered"),
             lambda p: not (p.smooth_frames > 1 and p.centered and p.smooth_frames % 2 == 0),
             "must be 0, 1 or an odd number in 3..61 with a centred window"),
        Rule(("smooth_order", "smooth_frames"),
             lambda p: p.smooth_frames <= 1 or 0 <= p.smooth_order <= p.smooth_frames - 2,
             "must be in 0..smooth_frames-2"),
    )

    window_frames: int = param(300, Interval(int, 2, None))
    centered: bool = False
    min_pair_samples: int = param(8, Interval(int, 2, None))
    update_every: int = param(10, Interval(int, 1, None))
    prior_var_m2: float = param(3e-4, _POS)
    prior_weight: float = param(1e-3, _POS)
    shrink_samples: float = param(30.0, _NONNEG)
    state_weights: bool = False
    smooth_frames: int = param(9, Interval(int, 0, 61))
    smooth_order: int = param(2, Interval(int, None, None))
    smooth_causal: bool = False
    smoother: str = param("cv", OneOf(*SMOOTHERS))
    cv: CvSmootherParams = param(factory=CvSmootherParams)



@dataclass(frozen=True)
class KalmanParams(Params):
    """Per-joint, per-axis constant-velocity Kalman filter over all sensors' measurements
    (the paper's ref. [15]).

    Attributes:
        accel_psd: white-acceleration process-noise spectral density q (m^2/s^3); the discrete
            process noise for a step dt is q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]. 2.0 lets a limb
            accelerate by several m/s^2 between frames, as in gait.
        meas_var_m2: measurement-noise variance per axis per sensor (m^2); (1.5 cm)^2.
        init_vel_var: velocity variance ((m/s)^2) when a track (re)starts at a measurement (its
            position variance is then that of the measurement).
        max_gap_s: a joint unseen for longer than this restarts its track (NaN meanwhile).
    """

    _section = "fuse.kalman"

    accel_psd: float = param(2.0, _POS)
    meas_var_m2: float = param(2.25e-4, _POS)
    init_vel_var: float = param(1.0, _POS)
    max_gap_s: float = param(0.5, _POS)



@dataclass(frozen=True)
class FuseParams(Params):
    """Parameters of the fuse stage.

    Attributes:
        method: one of ``single``, ``average`` (the paper's AF), ``awf-paper`` (the paper's AWF,
            eqs. 6 and 17-19), ``confidence``, ``kalman``, ``pairwise-variance`` (default; its
            old name ``kinlog`` is still accepted, docs/CHANGELOG.md).
        sensor: the sensor used by ``single`` ("" = the reference, i.e. the aligned frame name).
        var_floor_m2: variance estimates below this (zero or negative, which the paper's
            R_ii - R_ij gives) are raised to it and counted (``summary["floored"]``). 1e-6 m^2 is
            (1 mm)^2, below any real Kinect noise.
        foxglove: an output option, not used by the stage: also write the ``/foxglove/scene``
            and ``/foxglove/tf`` channels into fused.mcap (``kinlog.viz.foxglove``).
        chunk_s: seconds of log time fused at once (0 = the whole session): a longer session
            is read, fused and written a chunk at a time with the overlap its method needs, so
            memory does not grow with its length (``kinlog.stages.fuse.chunked``); its frames
            equal a whole-session run's to rounding. A session no longer is one chunk.
    """

    _section = "fuse"

    method: str = param("pairwise-variance", OneOf(method_names), value_aliases=OLD_METHOD_NAMES)
    sensor: str = ""
    var_floor_m2: float = param(1e-6, _POS)
    consensus: ConsensusParams = param(factory=ConsensusParams)
    pairwise_variance: PairwiseVarianceParams = param(factory=PairwiseVarianceParams, aliases=("kinlog",))
    kalman: KalmanParams = param(factory=KalmanParams)
    confidence: ConfidenceParams = param(factory=ConfidenceParams)
    foxglove: bool = True
    chunk_s: float = param(120.0, _NONNEG)


    @classmethod
    def presets(cls) -> dict[str, Callable[[], FuseParams]]:
        """The fuse presets: default, paper (``preset = "paper"`` in a ``[fuse]`` table)."""
        return {"default": cls, "paper": cls.paper}

    @staticmethod
    def paper() -> FuseParams:
        """The paper's AWF as written (no cross-view check)."""
        return FuseParams(method="awf-paper", consensus=ConsensusParams(enabled=False))
