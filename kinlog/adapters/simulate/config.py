"""Simulator parameters: frozen dataclasses, every default in this one file.

Each field declares its constraints beside it (:func:`kinlog.params.param`; cross-field ones are
``_rules``); constructing a config checks them with the one validator of :mod:`kinlog.params`
and raises :class:`~kinlog.params.InvalidParameter` whose ``key`` names the field
(``subject.height_m``, ``rig.sensors[2].distance_m``, ``faults.spike_rate``, ``duration_s``).

``docs/simulator.md`` lists each parameter with the published Kinect v2 / gait figure its
default comes from, and says which defaults are estimates.

World frame (the simulator's ``"world"``): metres, right-handed, **y up**, origin on the
treadmill belt surface at the centre of the belt, the subject walks (in place) facing **+x**,
so **+z is the subject's right** and -z their left. A sensor's ``azimuth_deg`` is measured
around the treadmill from the subject's facing direction (+x, 0 deg) towards their right
(+z, 90 deg): 90 = the subject's right side, 180 = directly behind, 270 = their left side.

Sensor frames follow the Kinect v2 camera-space convention: camera at the origin, +x to the
camera's left (the SDK's +x), +y up, +z forward along the optical axis.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, replace
from typing import Any

import numpy as np

from kinlog.params import (
    AnyOf,
    Each,
    Increasing,
    Interval,
    InvalidParameter,
    Length,
    OneOf,
    Params,
    Rule,
    Satisfies,
    Type,
    param,
    validate,
)
from kinlog.params.constraints import Constraint

MIN_SENSOR_DISTANCE_M = 0.5  # closer than this to the treadmill centre = inside the subject
FAULT_NAMES = (
    "noise", "bias", "occlusion", "leg_swap", "mirror", "spikes", "body_lost", "drops",
    "clock", "second_person",
)
_NO_DEFAULT: Any = MISSING


def _in(lo: float, hi: float) -> Interval:
    """A finite number in [lo, hi]."""
    return Interval(float, lo, hi, finite=True)


_FINITE = Interval(float, None, None, finite=True)
_NONNEG = Interval(float, 0, None, finite=True)
_POS = Interval(float, 0, None, closed="neither", finite=True)
_UNIT = _in(0.0, 1.0)
_FLAG = Type((bool,))
# (low, high) of a uniformly drawn duration or size: 0 <= low <= high
_SPAN = (Length(2), Each((_NONNEG,)), Increasing(strict=False, what="must be (low, high) with low <= high"))


class _DistinctNames(Constraint):
    """Sensors whose names are all different (a sequence of objects with a ``name``)."""

    def problem(self, value: Any) -> str | None:
        names = [s.name for s in value]
        return None if len(set(names)) == len(names) else f"sensor names repeat: {names}"


@dataclass(frozen=True)
class SubjectConfig(Params):
    """The walking subject.

    Attributes:
        height_m: body height; every bone length is a fixed fraction of it (Winter 2009 /
            Drillis-Contini segment proportions, see ``body.py``).
        speed_mps: treadmill belt speed, m/s (a comfortable treadmill speed for adults; Xu et
            al. 2015 compared several speeds; the value is an estimate).
        cadence_spm: steps per minute; ``None`` derives it from speed and height with a step
            length of ``0.36 * height * sqrt(speed / 1.1)`` (an estimate in the spirit of
            Grieve 1968: step length grows with the square root of speed), clipped to 60-150.
        stride_cv: cycle-to-cycle coefficient of variation of stride time (Hausdorff et al.
            1995: ~2% in healthy adults).
        arm_swing_deg: shoulder flexion amplitude, +/- deg (Collins et al. 2009: ~15-20 deg).
        pelvis_rotation_deg: pelvis yaw amplitude, +/- deg (Perry 1992: ~4 deg).
        pelvis_obliquity_deg: pelvis list amplitude, +/- deg (Perry 1992: ~4 deg).
        lateral_sway_m: mediolateral pelvis sway amplitude, +/- m (~2 cm on a treadmill).
        wander_m: slow fore-aft/side wander on the belt, std in m (estimate: people drift).
        trunk_lean_deg: constant forward lean of the trunk, deg (estimate).
        limp: 0 (symmetric gait) .. 1: an antalgic limp of the RIGHT leg (estimate of its
            typical features, Perry 1992 ch. 12): its steps are unequal (the right heel
            strikes 0.5 - 0.1 * limp of a cycle after the left instead of half a cycle), its
            knee flexes less (the whole knee curve x (1 - 0.4 * limp)) and its hip moves
            through a smaller range (x (1 - 0.3 * limp)); its stance foot then moves slower
            than the belt (the hip scale is fitted to the symmetric gait). 0 leaves the gait
            exactly as before.
        step_width_sd_m, step_length_sd_m, knee_range_sd_deg: stride-to-stride variability
            (standard deviation over steps) of step width, step length and the knee flexion
            range. Real gait varies from step to step: step width SD ~1.5-2.5 cm in young adults
            (Skiadopoulos et al. 2020, J NeuroEng Rehabil 17:41, a meta-analysis: 2.4 +- 0.6 cm
            overground, treadmill studies ~1-2 cm), step length SD ~1-2 cm (Collins & Kuo 2013,
            PLOS ONE 8:e73597: step width variance 4.3x that of step length after the speed
            effect); the knee range SD is an estimate (~2 deg). Each foot's placement gets an
            independent random offset per stride (lateral: a hip abduction offset; fore-aft: a
            hip flexion offset; both sized so that the STEP's SD is the given one), set during
            the swing (60-100 % of its cycle) and held through the stance; the knee curve is
            scaled by 1 + a random amount per stride (changed in mid-stance, 35-50 %, where the
            knee is nearly straight). 0 (the default) is OFF: no random draw, the gait exactly
            as before (every existing figure and benchmark unchanged).
    """

    _section = "subject"

    height_m: float = param(1.75, _in(1.0, 2.3))
    speed_mps: float = param(1.1, _in(0.3, 2.2))
    cadence_spm: float | None = param(None, AnyOf(OneOf(None), _in(40.0, 160.0)))
    stride_cv: float = param(0.02, _in(0.0, 0.1))
    arm_swing_deg: float = param(16.0, _in(0.0, 45.0))
    pelvis_rotation_deg: float = param(4.0, _in(0.0, 15.0))
    pelvis_obliquity_deg: float = param(4.0, _in(0.0, 15.0))
    lateral_sway_m: float = param(0.02, _in(0.0, 0.1))
    wander_m: float = param(0.03, _in(0.0, 0.2))
    trunk_lean_deg: float = param(4.0, _in(-10.0, 20.0))
    limp: float = param(0.0, _UNIT)
    step_width_sd_m: float = param(0.0, _in(0.0, 0.1))
    step_length_sd_m: float = param(0.0, _in(0.0, 0.1))
    knee_range_sd_deg: float = param(0.0, _in(0.0, 15.0))

    @staticmethod
    def drawn(seed: int, **fixed: Any) -> SubjectConfig:
        """A subject of its own for session ``seed``: height uniform in 1.55-1.95 m, arm swing
        12-20 deg, trunk lean 2-6 deg, pelvis rotation and obliquity 3-5 deg, lateral sway
        1.5-2.5 cm (adult ranges around the defaults; estimates). ``fixed`` overrides any
        field (e.g. ``speed_mps`` for a gait preset). The draw uses its own stream (seeded
        by ``[seed, 7919]``), so a session's sensor biases and noise, drawn from ``seed``
        itself, do not change with it."""
        rng = np.random.default_rng([int(seed), 7919])
        drawn = {
            "height_m": float(rng.uniform(1.55, 1.95)), "arm_swing_deg": float(rng.uniform(12.0, 20.0)),
            "trunk_lean_deg": float(rng.uniform(2.0, 6.0)), "pelvis_rotation_deg": float(rng.uniform(3.0, 5.0)),
            "pelvis_obliquity_deg": float(rng.uniform(3.0, 5.0)), "lateral_sway_m": float(rng.uniform(0.015, 0.025)),
        }
        drawn.update(fixed)
        return SubjectConfig(**drawn)

    @property
    def cadence(self) -> float:
        """Steps per minute actually used."""
        if self.cadence_spm is not None:
            return float(self.cadence_spm)
        step = 0.36 * self.height_m * math.sqrt(self.speed_mps / 1.1)
        # walking cadences stay within ~60-150 steps/min; beyond that people change gait
        return min(150.0, max(60.0, 60.0 * self.speed_mps / step))

    @property
    def step_variability(self) -> bool:
        """True when any stride-to-stride variability (step width, length, knee range) is on."""
        return self.step_width_sd_m > 0 or self.step_length_sd_m > 0 or self.knee_range_sd_deg > 0

    @property
    def stride_time_s(self) -> float:
        """Duration of one gait cycle (two steps), s."""
        return 120.0 / self.cadence


@dataclass(frozen=True)
class SensorPlacement:
    """One sensor's true pose around the treadmill (checked by the :class:`RigConfig` that
    holds it, whose errors name ``rig.sensors[i].<field>``).

    Attributes:
        name: sensor name (``kinect1``..``kinectN``).
        azimuth_deg: angle around the treadmill from the subject's facing direction towards
            their right (0 = in front, 90 = right side, 180 = behind, 270 = left side).
        distance_m: horizontal distance from the treadmill centre, m.
        height_m: height of the camera above the belt, m.
        aim_height_m: the camera looks at this height over the treadmill centre (pitch).
        yaw_error_deg, roll_deg: small aiming errors of the tripod, deg.
    """

    name: str = param(_NO_DEFAULT, Satisfies(lambda v: isinstance(v, str) and v.isidentifier(),
                                             "must be a plain name (letters, digits, _)"))
    azimuth_deg: float = param(_NO_DEFAULT, _FINITE)
    distance_m: float = param(_NO_DEFAULT, _FINITE, Satisfies(
        lambda v: v >= MIN_SENSOR_DISTANCE_M,
        f"puts the sensor inside the subject (must be >= {MIN_SENSOR_DISTANCE_M} m from the treadmill centre)"))
    height_m: float = param(1.0, _in(0.1, 3.0))
    aim_height_m: float = param(0.9, _in(0.0, 2.5))
    yaw_error_deg: float = param(0.0, _in(-30.0, 30.0))
    roll_deg: float = param(0.0, _in(-30.0, 30.0))


# The paper's Fig. 1: five sensors on the subject's sides and behind, 2 to 2.5 m away.
# Order from Table I: Kinect-1 cannot use the LEFT arm (so it sees the subject's right side),
# Kinect-5 cannot use the RIGHT arm (left side), Kinect-3 cannot use the feet (behind).
# Heights, aim and small aiming errors are estimates of a tripod rig.
PAPER_RIG = (
    SensorPlacement("kinect1", 90.0, 2.0, 0.90, 0.90, 2.0, 0.5),
    SensorPlacement("kinect2", 133.0, 2.3, 1.10, 0.95, -1.5, -0.8),
    SensorPlacement("kinect3", 180.0, 2.5, 1.00, 0.90, 0.8, 0.3),
    SensorPlacement("kinect4", 228.0, 2.3, 1.20, 0.95, -2.5, 1.0),
    SensorPlacement("kinect5", 270.0, 2.1, 0.85, 0.90, 1.2, -0.6),
)


# Other rigs (robustness, issue 19); heights, aim and aiming errors are estimates of tripods.
RIG_PRESETS: dict[str, tuple[SensorPlacement, ...]] = {
    "paper": PAPER_RIG,
    # two sensors, one in front of the subject and one behind (the one behind is mirrored)
    "front-back": (
        SensorPlacement("kinect1", 0.0, 2.5, 1.00, 0.90, 1.0, 0.4),
        SensorPlacement("kinect2", 180.0, 2.5, 1.05, 0.90, -0.8, -0.3),
    ),
    # three sensors in an arc behind the subject, 60 deg apart
    "arc3": (
        SensorPlacement("kinect1", 120.0, 2.3, 0.95, 0.90, 1.5, 0.5),
        SensorPlacement("kinect2", 180.0, 2.4, 1.05, 0.90, -1.0, -0.6),
        SensorPlacement("kinect3", 240.0, 2.3, 1.15, 0.95, 0.8, 0.8),
    ),
    # four sensors far away (3.5 m): right side, two diagonals behind, left side
    "far4": (
        SensorPlacement("kinect1", 90.0, 3.5, 1.00, 0.90, 1.2, 0.5),
        SensorPlacement("kinect2", 150.0, 3.5, 1.20, 0.95, -1.5, -0.7),
        SensorPlacement("kinect3", 210.0, 3.5, 1.10, 0.90, 0.7, 0.4),
        SensorPlacement("kinect4", 270.0, 3.5, 0.90, 0.90, -0.9, -0.5),
    ),
}
# the sensor a pipeline should take as its reference on each preset (the one behind, or the
# first of the two diagonals behind): pipelines default to kinect3, so pass it explicitly
RIG_REFERENCE = {"paper": "kinect3", "front-back": "kinect2", "arc3": "kinect2", "far4": "kinect2"}

# Walking conditions (issue 19): overrides of SubjectConfig
GAIT_PRESETS: dict[str, dict[str, float]] = {
    "normal": {},
    "slow": {"speed_mps": 0.6},
    "fast": {"speed_mps": 1.8},
    "limp": {"speed_mps": 0.8, "limp": 1.0},
    # the normal gait with realistic stride-to-stride variability (SubjectConfig docs)
    "variable": {"step_width_sd_m": 0.02, "step_length_sd_m": 0.015, "knee_range_sd_deg": 2.0},
}
# Body sizes: overrides of SubjectConfig ("random" = SubjectConfig.drawn per seed)
BODY_PRESETS: dict[str, dict[str, float]] = {
    "average": {},
    "short": {"height_m": 1.50},
    "tall": {"height_m": 1.95},
}


def subject_preset(gait: str = "normal", body: str = "average", seed: int = 0, **given: Any) -> SubjectConfig:
    """The subject of a gait preset and a body preset (``GAIT_PRESETS``, ``BODY_PRESETS`` or
    ``"random"``: :meth:`SubjectConfig.drawn` for ``seed``); ``given`` fields that are not None
    win over both. Raises InvalidParameter (a ParameterError) naming ``gait`` or ``body`` for an unknown preset."""
    if gait not in GAIT_PRESETS:
        raise InvalidParameter("gait", f": unknown preset {gait!r} (known: {', '.join(GAIT_PRESETS)})")
    if body not in BODY_PRESETS and body != "random":
        raise InvalidParameter("body", f": unknown preset {body!r} (known: {', '.join(BODY_PRESETS)}, random)")
    fields_ = {**GAIT_PRESETS[gait], **({} if body == "random" else BODY_PRESETS[body])}
    fields_.update({k: v for k, v in given.items() if v is not None})
    return SubjectConfig.drawn(seed, **fields_) if body == "random" else SubjectConfig(**fields_)


@dataclass(frozen=True)
class RigConfig(Params):
    """The sensors.

    Attributes:
        sensors: the placements (default: the paper's five-sensor layout).
        reference: the reference sensor name (default: the one most directly behind).
        fov_h_deg, fov_v_deg: Kinect v2 depth field of view (Microsoft: 70.6 x 60 deg; the
            paper quotes the Kinect v1 figures 57 x 43 deg).
        range_m: usable depth range (Microsoft: 0.5-4.5 m).
    """

    _section = "rig"
    _rules = (
        Rule(("reference", "names"), lambda r: r.reference is None or r.reference in r.names,
             "must be None or one of the sensors' names"),
    )

    sensors: tuple[SensorPlacement, ...] = param(
        PAPER_RIG,
        Satisfies(lambda v: isinstance(v, tuple) and all(isinstance(s, SensorPlacement) for s in v),
                  "must be a tuple of SensorPlacement"),
        Satisfies(lambda v: len(v) >= 1, "need at least one sensor"),
        _DistinctNames())
    reference: str | None = param(None, Type((str, type(None))))
    fov_h_deg: float = param(70.6, _in(10.0, 170.0))
    fov_v_deg: float = param(60.0, _in(10.0, 170.0))
    range_m: tuple[float, float] = param(
        (0.5, 4.5), Length(2), Each((Interval(float, 0, None),)),
        Increasing(what="must be (near, far) with 0 <= near < far"))

    def __post_init__(self) -> None:
        super().__post_init__()
        for i, s in enumerate(self.sensors):  # each placement's declared constraints, named by its index
            validate(s, f"rig.sensors[{i}]")

    @staticmethod
    def paper(n_sensors: int = 5) -> RigConfig:
        """The paper's layout for 5 sensors; otherwise ``n`` sensors spread evenly from the
        subject's right side (90 deg) through behind to their left side (270 deg), 2.0-2.5 m
        away (farther behind), heights 0.9-1.1 m. Raises InvalidParameter naming ``sensors`` for ``n < 1``."""
        if not isinstance(n_sensors, int) or n_sensors < 1:
            raise InvalidParameter("sensors", f" = {n_sensors!r}: need at least one sensor")
        if n_sensors == 5:
            return RigConfig()
        az = [180.0] if n_sensors == 1 else [90.0 + 180.0 * i / (n_sensors - 1) for i in range(n_sensors)]
        placements = tuple(
            SensorPlacement(
                f"kinect{i + 1}", a, 2.0 + 0.5 * abs(math.sin(math.radians(a - 90.0))),
                1.0 + 0.1 * math.cos(math.radians(97.0 * i)), 0.9,
            )
            for i, a in enumerate(az)
        )
        return RigConfig(sensors=placements)

    @staticmethod
    def preset(name: str) -> RigConfig:
        """A named rig (``RIG_PRESETS``, docs/simulator.md). Raises InvalidParameter naming ``rig``."""
        if name not in RIG_PRESETS:
            raise InvalidParameter("rig", f": unknown preset {name!r} (known: {', '.join(RIG_PRESETS)})")
        return RigConfig(sensors=RIG_PRESETS[name])

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sensors)

    @property
    def reference_name(self) -> str:
        """The reference sensor: ``reference`` or the sensor nearest to azimuth 180 (behind)."""
        if self.reference is not None:
            return self.reference
        def off(s: SensorPlacement) -> float:
            return abs(((s.azimuth_deg - 180.0 + 180.0) % 360.0) - 180.0)
        return min(self.sensors, key=off).name


def _fault_items(spec: str) -> list[str]:
    return [s.strip() for s in spec.split(",") if s.strip()]


class _FaultList(Constraint):
    """A fault list (:meth:`FaultConfig.from_names`): comma-separated ``all``, ``none``, fault
    names and ``-name`` s, at least one."""

    def problem(self, value: Any) -> str | None:
        if not isinstance(value, str):
            return "must be a comma list of fault names"
        items = _fault_items(value)
        if not items:
            return "empty fault list (use 'all' or 'none')"
        for it in items:
            if it.startswith("-") and it[1:] not in FAULT_NAMES:
                return f"unknown fault {it[1:]!r} (known: {', '.join(FAULT_NAMES)})"
            if not it.startswith("-") and it not in ("all", "none", *FAULT_NAMES):
                return f"unknown fault {it!r} (known: all, none, {', '.join(FAULT_NAMES)})"
        return None


FAULT_LIST = _FaultList()


@dataclass(frozen=True)
class FaultConfig(Params):
    """Which faults are injected and how often. Every switch defaults to on; every number is
    finite and >= 0, probabilities and per-frame rates in [0, 1], spans (low, high) with
    0 <= low <= high.

    Rates are per sensor. "Episode" rates are renewal processes: an episode starts after an
    exponential wait of mean ``1/rate`` seconds of fault-free time, so the expected number of
    episodes in T seconds is ``T / (1/rate + mean duration)``.
    See docs/simulator.md for where each default comes from.
    """

    _section = "faults"

    # Gaussian measurement noise: sigma = noise_sigma_m * joint scale * (d / ref)^exp * (1 + edge_gain * edge_on)
    noise: bool = param(True, _FLAG)
    noise_sigma_m: float = param(0.012, _NONNEG)
    noise_ref_distance_m: float = param(2.0, _POS)
    noise_distance_exponent: float = param(1.0, _NONNEG)
    noise_edge_gain: float = param(1.0, _NONNEG)
    noise_depth_factor: float = param(1.3, _NONNEG)
    noise_tau_s: float = param(0.1, _NONNEG)
    noise_shared_fraction: float = param(0.5, _UNIT)
    # constant per-sensor, per-joint offset (view-dependent systematic error)
    bias: bool = param(True, _FLAG)
    bias_sigma_m: float = param(0.008, _NONNEG)
    # self-occlusion: hidden joints become inferred and drift or snap onto the other limb
    occlusion: bool = param(True, _FLAG)
    occlusion_margin_m: float = param(0.03, _NONNEG)
    occlusion_episode_s: float = param(0.7, _NONNEG)
    snap_probability: float = param(0.35, _UNIT)
    drift_max_m: float = param(0.16, _NONNEG)
    drift_tau_s: float = param(0.25, _POS)
    inferred_reported_tracked: float = param(0.15, _UNIT)
    not_tracked_probability: float = param(0.05, _UNIT)
    # left/right leg label swaps in side views
    leg_swap: bool = param(True, _FLAG)
    leg_swap_rate_per_s: float = param(0.12, _NONNEG)
    leg_swap_duration_s: tuple[float, float] = param((0.2, 1.0), *_SPAN)
    leg_swap_min_edge_on: float = param(0.5, _UNIT)
    # whole-body mirroring of sensors behind the subject
    mirror: bool = param(True, _FLAG)
    mirror_min_azimuth_deg: float = param(100.0, _NONNEG)
    # sporadic gross spikes
    spikes: bool = param(True, _FLAG)
    spike_rate: float = param(0.002, _UNIT)
    spike_size_m: tuple[float, float] = param((0.15, 0.50), *_SPAN)
    spike_reported_tracked: float = param(0.7, _UNIT)
    # lost bodies and dropped frames
    body_lost: bool = param(True, _FLAG)
    body_lost_rate_per_s: float = param(0.02, _NONNEG)
    body_lost_duration_s: tuple[float, float] = param((0.1, 1.0), *_SPAN)
    drops: bool = param(True, _FLAG)
    drop_rate: float = param(0.003, _UNIT)
    # host clocks
    clock: bool = param(True, _FLAG)
    clock_offset_max_ms: float = param(80.0, _NONNEG)
    clock_drift_ppm: float = param(50.0, _NONNEG)
    clock_jitter_ms: float = param(2.0, _NONNEG)
    # a second person walking past
    second_person: bool = param(True, _FLAG)
    second_person_rate_per_min: float = param(1.0, _NONNEG)
    second_person_duration_s: tuple[float, float] = param((2.0, 4.0), *_SPAN)
    # labelling: a joint-frame is a gross outlier when farther than this from the truth
    gross_threshold_m: float = param(0.10, _POS)

    @staticmethod
    def from_names(spec: str) -> FaultConfig:
        """``"all"``, ``"none"``, a comma list of names (``"spikes,occlusion"``), or ``"all"``
        minus names (``"all,-mirror"``). Names: see ``FAULT_NAMES``. Raises InvalidParameter
        naming ``faults`` (:data:`FAULT_LIST` says what is wrong)."""
        why = FAULT_LIST.problem(spec)
        if why is not None:
            raise InvalidParameter("faults", f" = {spec!r}: {why}")
        on: set[str] = set()
        for it in _fault_items(spec):
            if it == "all":
                on |= set(FAULT_NAMES)
            elif it == "none":
                on.clear()
            elif it.startswith("-"):
                on.discard(it[1:])
            else:
                on.add(it)
        flags: dict[str, Any] = {n: (n in on) for n in FAULT_NAMES}
        return FaultConfig(**flags)

    @staticmethod
    def none() -> FaultConfig:
        """No faults at all: raw = truth in each sensor's frame, perfect clocks."""
        return FaultConfig.from_names("none")

    def enabled(self) -> tuple[str, ...]:
        return tuple(n for n in FAULT_NAMES if getattr(self, n))


@dataclass(frozen=True)
class SimConfig(Params):
    """One simulated session.

    Attributes:
        duration_s: length of the session, s (the paper: one minute per subject), in (0, 3600].
        rate_hz: nominal frame rate of every sensor, Hz (Kinect v2 body frames: 30), in (0, 120];
            ``duration_s * rate_hz`` must give at least 2 frames.
        seed: seed of ``numpy.random.SeedSequence``, an integer >= 0 (numpy integers become
            ``int``); equal configs give identical output.
        subject, rig, faults: see their classes.
    """

    _rules = (
        Rule(("duration_s", "rate_hz"), lambda c: c.duration_s * c.rate_hz >= 2,
             "must give at least 2 frames (duration_s * rate_hz >= 2)"),
    )

    duration_s: float = param(60.0, Interval(float, 0, 3600, closed="right", finite=True))
    rate_hz: float = param(30.0, Interval(float, 0, 120, closed="right", finite=True))
    seed: int = param(0, Interval(int, 0, None))
    subject: SubjectConfig = param(factory=SubjectConfig)
    rig: RigConfig = param(factory=RigConfig)
    faults: FaultConfig = param(factory=FaultConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "seed", int(self.seed))  # numpy integers -> int (JSON, SeedSequence)

    @property
    def n_frames(self) -> int:
        """Frames per sensor before drops."""
        return int(math.floor(self.duration_s * self.rate_hz + 1e-9))

    def with_(self, **changes: Any) -> SimConfig:
        return replace(self, **changes)
