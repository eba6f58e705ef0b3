"""Fuse-stage parameters: typed frozen dataclasses, defaults in one place.

A pipeline TOML ``[fuse]`` table maps 1:1 onto :class:`FuseParams` (nested dataclasses are
nested tables: ``[fuse.consensus]``, ``[fuse.kinlog]``, ``[fuse.kalman]``, ``[fuse.confidence]``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from kinlog.errors import ParameterError

R_SOURCES = ("estimate", "class")
METHOD_NAMES = ("single", "average", "awf-paper", "confidence", "kalman", "kinlog")


def _positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        msg = f"fuse parameter {name} must be a finite number {bound}, got {value!r}"
        raise ParameterError(msg)


def _at_least(name: str, value: int, lo: int) -> None:
    if value < lo:
        raise ParameterError(f"fuse parameter {name} must be >= {lo}, got {value!r}")


@dataclass(frozen=True)
class ConfidenceParams:
    """Weights from the Kinect tracking state (method ``confidence``; also the variance inflation
    of method ``kinlog``: an inferred joint's variance is divided by ``inferred``).

    Attributes:
        tracked: weight of a joint the sensor reported TRACKED.
        inferred: weight of a joint reported INFERRED (0.1-0.3 are sensible; the SDK's inferred
            joints are guesses from the visible body, typically several cm off).
        not_tracked: weight of a NOT_TRACKED joint that is nevertheless valid (clean normally
            rejects these; 0 keeps them out).
    """

    tracked: float = 1.0
    inferred: float = 0.2
    not_tracked: float = 0.0

    def __post_init__(self) -> None:
        _positive("confidence.tracked", self.tracked)
        _positive("confidence.inferred", self.inferred, allow_zero=True)
        _positive("confidence.not_tracked", self.not_tracked, allow_zero=True)


@dataclass(frozen=True)
class ConsensusParams:
    """Cross-view consistency (beyond the paper): reject a sensor's joint that is far from the
    other sensors' robust consensus in that frame (``Reason.CROSS_VIEW``).

    Attributes:
        enabled: run the check (used by method ``kinlog``; other methods only when ``all_methods``).
        all_methods: also apply it before ``average``/``awf-paper``/``confidence``/``kalman``
            (off by default so the baselines stay as the paper describes them).
        max_dev_m: a joint farther than this from the consensus (coordinate-wise median of the
            sensors valid at that frame) is rejected. Kinect v2 joint noise is 1-3 cm, so 0.15 m
            is more than 5 sigma of the noise while a mis-tracked limb (NTU C002: 42-49 cm) or a
            swapped leg (20-40 cm) is far beyond it.
        min_sensors: the median consensus is used with at least this many valid sensors (3).
        two_sensors: what happens when exactly two valid sensors are more than ``2 * max_dev_m``
            apart. ``"keep"`` (default): neither can be blamed from geometry, both are kept and
            the fused joint is marked INFERRED (counted as ``ambiguous``). ``"state"``: the one
            whose tracking state is worse (INFERRED vs TRACKED) is rejected, equal states as
            ``"keep"``. On the real NTU set ``"state"`` was worse with earlier clean/align versions
            and is equal now: the mis-tracking camera reports its wrong hand as TRACKED while
            the right one says INFERRED (docs/fuse.md).
    """

    enabled: bool = True
    all_methods: bool = False
    max_dev_m: float = 0.15
    min_sensors: int = 3
    two_sensors: str = "keep"

    def __post_init__(self) -> None:
        _positive("consensus.max_dev_m", self.max_dev_m)
        if self.two_sensors not in ("keep", "state"):
            msg = f"fuse parameter consensus.two_sensors must be 'keep' or 'state', got {self.two_sensors!r}"
            raise ParameterError(msg)
        _at_least("consensus.min_sensors", self.min_sensors, 3)


@dataclass(frozen=True)
class CvSmootherParams:
    """The windowed constant-velocity smoother of the fused series and the bone-length
    projection (kinlog default; :mod:`kinlog.stages.fuse.smoother`, docs/fuse.md).

    Per joint class (trunk: spine, neck, head, hips; arm: shoulders, elbows; hand: wrists,
    hands, hand tips, thumbs; knee; foot: ankles, feet) a white-acceleration spectral density
    ``q_*`` (m^2/s^3) and the fused estimate's per-axis noise variance ``r_*`` (m^2); only
    ``q dt^3 / r`` matters. The ``r_*`` defaults are the medians of kinlog's own fused-variance
    estimates (sum_i W_i^2 sigma_i^2 / 3) on the simulator's default rig; with the default
    ``r_source = "estimate"`` they are only the prior of each joint's own running estimate. The
    ``q_*`` were chosen by RMSE over seeds 0-7 in round 1 (gait: knees and feet accelerate
    hardest, at heel strike and toe-off).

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
            ``"class"``: the fixed ``r_*`` per class (round 1's default). Measured -0.2 to -0.3 %
            RMSE on every one of 20 simulated sessions (docs/fuse.md).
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
            rigid bone, the pelvis, which the Kinect bone tree does not contain; -0.2 % RMSE on
            every one of 20 simulated sessions).
        bone_window_frames: causal window of the bone-length means (frames).
        bone_min_samples: a bone needs this many frames in its window before it is projected.
        bone_iterations: sweeps of the projection (3 converges to < 0.1 mm on the simulator).
    """

    half_window: int = 10
    rate_hz: float = 30.0
    q_trunk: float = 2.0
    q_arm: float = 1.0
    q_hand: float = 0.5
    q_knee: float = 4.0
    q_foot: float = 4.0
    r_trunk: float = 3.1e-5
    r_arm: float = 1.04e-4
    r_hand: float = 2.82e-4
    r_knee: float = 2.2e-4
    r_foot: float = 1.31e-4
    r_source: str = "estimate"
    r_prior_frames: float = 30.0
    r_every_frames: int = 10
    lam_steps_per_octave: int = 4
    bones: bool = True
    pelvis: bool = True
    bone_window_frames: int = 300
    bone_min_samples: int = 10
    bone_iterations: int = 3

    def __post_init__(self) -> None:
        if self.r_source not in R_SOURCES:
            msg = f"fuse parameter kinlog.cv.r_source must be one of {', '.join(R_SOURCES)}; got {self.r_source!r}"
            raise ParameterError(msg)
        _positive("kinlog.cv.r_prior_frames", float(self.r_prior_frames))
        _at_least("kinlog.cv.r_every_frames", self.r_every_frames, 1)
        _at_least("kinlog.cv.lam_steps_per_octave", self.lam_steps_per_octave, 1)
        if not 0 <= self.half_window <= 30:
            msg = f"fuse parameter kinlog.cv.half_window must be in 0..30, got {self.half_window!r}"
            raise ParameterError(msg)
        for name in ("rate_hz", "q_trunk", "q_arm", "q_hand", "q_knee", "q_foot",
                     "r_trunk", "r_arm", "r_hand", "r_knee", "r_foot"):
            _positive(f"kinlog.cv.{name}", float(getattr(self, name)))
        for name, lo in (("bone_window_frames", 1), ("bone_min_samples", 1), ("bone_iterations", 0)):
            _at_least(f"kinlog.cv.{name}", getattr(self, name), lo)

    def q(self) -> tuple[float, ...]:
        """q per class, in the order of :data:`kinlog.stages.fuse.smoother.CLASSES`."""
        return (self.q_trunk, self.q_arm, self.q_hand, self.q_knee, self.q_foot)

    def r(self) -> tuple[float, ...]:
        """r per class, same order."""
        return (self.r_trunk, self.r_arm, self.r_hand, self.r_knee, self.r_foot)


SMOOTHERS = ("cv", "savgol", "none")


@dataclass(frozen=True)
class KinlogParams:
    """kinlog's default estimator: per-joint noise variances from pairwise differences between
    sensors, in a sliding window, solved by least squares (optionally inflated for inferred
    joints), then a fixed-lag state-space smoother and a bone-length projection (``cv``).

    Attributes:
        window_frames: window length in frames (300 = 10 s at 30 Hz, about ten gait cycles). On
            the simulator 15 frames (following noise within a gait cycle) was measurably worse,
            90 slightly worse, 900 no better (docs/fuse.md); the window still follows a sensor
            whose view of the subject changes over a session.
        centered: False (default): the window ends at the frame (causal), so the streaming
            form gives the batch result. True: a centred window in the batch form (0.7-0.8 %
            lower RMSE on the simulator, from the first 150 frames) with no streaming
            equivalent; the streaming form always uses the causal window.
        min_pair_samples: a sensor pair needs at least this many joint samples in the window for
            its difference variance to enter the least-squares solve.
        update_every: with the causal window, the variances are re-estimated every frame
            while the window fills (the first ``window_frames``, rounded down to whole blocks)
            and every this many frames after it (10 = 0.33 s; the frames in between use the
            last estimate). Against a 10 s window this changes the RMSE by < 0.1 % and saves
            most of the solve (batch and streaming alike, so they stay equal). 1 = every frame.
        prior_var_m2: prior variance (m^2, 3-D, i.e. summed over axes) for a sensor whose variance
            the pairs cannot identify (two sensors; a sensor without partners in the window). It
            enters the solve as a weak ridge term of weight ``prior_weight``.
        prior_weight: ridge weight relative to one pair equation.
        shrink_samples: n0. Each sensor's variance is shrunk toward the sample-weighted mean of
            the sensors' variances of that joint (that is, its weight toward the average's) with
            weight ``n0 / (n + n0)``, n = the sensor's samples in the window: a variance from n
            samples has a relative sampling error of about sqrt(2 / (3 (n - 1))), so the weights
            of the first seconds of a session are mostly noise (the posterior mean under a prior
            worth n0 samples that the sensors are equally noisy). 30 = 1 s; 10-100 give the same
            RMSE within 0.1 % on the simulator (docs/fuse.md). 0 = off.
        state_weights: also use the tracking state: variance / confidence weight (inferred joints
            get 1/0.2 = 5x the variance with the default ConfidenceParams). Off by default: after
            clean has rejected the bad inferred joints, the remaining ones were as accurate as
            tracked ones on the simulator and the inflation cost 1 % of RMSE (docs/fuse.md). The
            cross-view check uses the state regardless (two disagreeing sensors).
        smooth_frames: after fusion, a local polynomial (Savitzky-Golay) fit over this many frames
            around each fused joint-frame, using only the valid fused samples in the window
            (0 or 1 = off). Kinect joint noise is correlated over only ~2 frames, so a short fit
            removes much of it while a quadratic follows gait motion. Centred (an odd number is
            required). Not applied in the causal variant (streaming, ``centered=False``) unless
            ``smooth_causal``: a fit evaluated at the end of its window extrapolates, and on the
            simulator it made the error worse (docs/fuse.md).
        smooth_order: polynomial order of that fit (2 = quadratic).
        smooth_causal: apply the fit in the causal variant too (window ending at the frame).
        smoother: what follows the weighted fusion: ``"cv"`` (default) the windowed
            constant-velocity state-space smoother and the bone-length projection
            (``cv``), ``"savgol"`` the fit above (``smooth_*``), ``"none"``.
        cv: CvSmootherParams.
    """

    window_frames: int = 300
    centered: bool = False
    min_pair_samples: int = 8
    update_every: int = 10
    prior_var_m2: float = 3e-4
    prior_weight: float = 1e-3
    shrink_samples: float = 30.0
    state_weights: bool = False
    smooth_frames: int = 9
    smooth_order: int = 2
    smooth_causal: bool = False
    smoother: str = "cv"
    cv: CvSmootherParams = field(default_factory=CvSmootherParams)

    def __post_init__(self) -> None:
        if self.smoother not in SMOOTHERS:
            msg = f"fuse parameter kinlog.smoother must be one of {', '.join(SMOOTHERS)}; got {self.smoother!r}"
            raise ParameterError(msg)
        if self.smooth_frames < 0 or self.smooth_frames > 61 or (
                self.smooth_frames > 1 and self.centered and self.smooth_frames % 2 == 0):
            msg = (f"fuse parameter kinlog.smooth_frames must be 0, 1 or an odd number in 3..61, "
                   f"got {self.smooth_frames!r}")
            raise ParameterError(msg)
        if self.smooth_frames > 1 and not 0 <= self.smooth_order <= self.smooth_frames - 2:
            msg = (f"fuse parameter kinlog.smooth_order must be in 0..smooth_frames-2 "
                   f"({self.smooth_frames - 2}), got {self.smooth_order!r}")
            raise ParameterError(msg)
        _at_least("kinlog.window_frames", self.window_frames, 2)
        _at_least("kinlog.update_every", self.update_every, 1)
        _at_least("kinlog.min_pair_samples", self.min_pair_samples, 2)
        _positive("kinlog.prior_var_m2", self.prior_var_m2)
        _positive("kinlog.prior_weight", self.prior_weight)
        _positive("kinlog.shrink_samples", float(self.shrink_samples), allow_zero=True)


@dataclass(frozen=True)
class KalmanParams:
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

    accel_psd: float = 2.0
    meas_var_m2: float = 2.25e-4
    init_vel_var: float = 1.0
    max_gap_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("accel_psd", "meas_var_m2", "init_vel_var", "max_gap_s"):
            _positive(f"kalman.{name}", float(getattr(self, name)))


@dataclass(frozen=True)
class FuseParams:
    """Parameters of the fuse stage.

    Attributes:
        method: one of ``single``, ``average`` (the paper's AF), ``awf-paper`` (the paper's AWF,
            eqs. 6 and 17-19), ``confidence``, ``kalman``, ``kinlog`` (default).
        sensor: the sensor used by ``single`` ("" = the reference, i.e. the aligned frame name).
        var_floor_m2: variance estimates below this (zero or negative, which the paper's
            R_ii - R_ij gives) are raised to it and counted (``summary["floored"]``). 1e-6 m^2 is
            (1 mm)^2, below any real Kinect noise.
        foxglove: an output option, not used by the stage: also write the ``/foxglove/scene``
            and ``/foxglove/tf`` channels into fused.mcap (``kinlog.viz.foxglove``).
    """

    method: str = "kinlog"
    sensor: str = ""
    var_floor_m2: float = 1e-6
    consensus: ConsensusParams = field(default_factory=ConsensusParams)
    kinlog: KinlogParams = field(default_factory=KinlogParams)
    kalman: KalmanParams = field(default_factory=KalmanParams)
    confidence: ConfidenceParams = field(default_factory=ConfidenceParams)
    foxglove: bool = True

    def __post_init__(self) -> None:
        if self.method not in METHOD_NAMES:
            msg = f"fuse parameter method must be one of {', '.join(METHOD_NAMES)}; got {self.method!r}"
            raise ParameterError(msg)
        _positive("var_floor_m2", self.var_floor_m2)

    @staticmethod
    def paper() -> FuseParams:
        """The paper's AWF as written (no cross-view check)."""
        return FuseParams(method="awf-paper", consensus=ConsensusParams(enabled=False))


def params_from_dict(d: dict[str, Any], cls: type = FuseParams, where: str = "fuse") -> Any:
    """Build a parameter dataclass from a (TOML) dict; unknown keys raise ParameterError naming them.

    Raises:
        ParameterError: unknown key, a table where a value belongs (or the reverse), bad value.
    """
    if not isinstance(d, dict):
        msg = f"[{where}] must be a table, got {type(d).__name__}"
        raise ParameterError(msg)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in d.items():
        if key not in fields:
            msg = f"unknown parameter {where}.{key} (known: {', '.join(fields)})"
            raise ParameterError(msg)
        f = fields[key]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            kwargs[key] = params_from_dict(value, type(default), f"{where}.{key}")
            continue
        if isinstance(value, dict):
            msg = f"parameter {where}.{key} is a value, not a table"
            raise ParameterError(msg)
        if isinstance(default, bool) and not isinstance(value, bool):
            msg = f"parameter {where}.{key} must be true or false, got {value!r}"
            raise ParameterError(msg)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(default) is not type(value):
            msg = f"parameter {where}.{key} must be {type(default).__name__}, got {value!r}"
            raise ParameterError(msg)
        kwargs[key] = value
    return cls(**kwargs)
