"""Simulator parameters: frozen dataclasses, every default in this one file.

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
import numbers
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from kinlog.errors import ParameterError

MIN_SENSOR_DISTANCE_M = 0.5  # closer than this to the treadmill centre = inside the subject
FAULT_NAMES = (
    "noise", "bias", "occlusion", "leg_swap", "mirror", "spikes", "body_lost", "drops",
    "clock", "second_person",
)


def _require(ok: bool, name: str, msg: str) -> None:
    if not ok:
        raise ParameterError(f"{name}: {msg}")


def _finite(name: str, value: float) -> None:
    _require(isinstance(value, (int, float)) and math.isfinite(value), name, f"must be a finite number, got {value!r}")


def _in_range(name: str, value: float, lo: float, hi: float) -> None:
    _finite(name, value)
    _require(lo <= value <= hi, name, f"must be in [{lo}, {hi}], got {value}")


@dataclass(frozen=True)
class SubjectConfig:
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

    height_m: float = 1.75
    speed_mps: float = 1.1
    cadence_spm: float | None = None
    stride_cv: float = 0.02
    arm_swing_deg: float = 16.0
    pelvis_rotation_deg: float = 4.0
    pelvis_obliquity_deg: float = 4.0
    lateral_sway_m: float = 0.02
    wander_m: float = 0.03
    trunk_lean_deg: float = 4.0
    limp: float = 0.0
    step_width_sd_m: float = 0.0
    step_length_sd_m: float = 0.0
    knee_range_sd_deg: float = 0.0

    def __post_init__(self) -> None:
        _in_range("subject.step_width_sd_m", self.step_width_sd_m, 0.0, 0.1)
        _in_range("subject.step_length_sd_m", self.step_length_sd_m, 0.0, 0.1)
        _in_range("subject.knee_range_sd_deg", self.knee_range_sd_deg, 0.0, 15.0)
        _in_range("subject.height_m", self.height_m, 1.0, 2.3)
        _in_range("subject.limp", self.limp, 0.0, 1.0)
        _in_range("subject.speed_mps", self.speed_mps, 0.3, 2.2)
        if self.cadence_spm is not None:
            _in_range("subject.cadence_spm", self.cadence_spm, 40.0, 160.0)
        _in_range("subject.stride_cv", self.stride_cv, 0.0, 0.1)
        _in_range("subject.arm_swing_deg", self.arm_swing_deg, 0.0, 45.0)
        _in_range("subject.pelvis_rotation_deg", self.pelvis_rotation_deg, 0.0, 15.0)
        _in_range("subject.pelvis_obliquity_deg", self.pelvis_obliquity_deg, 0.0, 15.0)
        _in_range("subject.lateral_sway_m", self.lateral_sway_m, 0.0, 0.1)
        _in_range("subject.wander_m", self.wander_m, 0.0, 0.2)
        _in_range("subject.trunk_lean_deg", self.trunk_lean_deg, -10.0, 20.0)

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
    """One sensor's true pose around the treadmill.

    Attributes:
        name: sensor name (``kinect1``..``kinectN``).
        azimuth_deg: angle around the treadmill from the subject's facing direction towards
            their right (0 = in front, 90 = right side, 180 = behind, 270 = left side).
        distance_m: horizontal distance from the treadmill centre, m.
        height_m: height of the camera above the belt, m.
        aim_height_m: the camera looks at this height over the treadmill centre (pitch).
        yaw_error_deg, roll_deg: small aiming errors of the tripod, deg.
    """

    name: str
    azimuth_deg: float
    distance_m: float
    height_m: float = 1.0
    aim_height_m: float = 0.9
    yaw_error_deg: float = 0.0
    roll_deg: float = 0.0

    def validate(self, where: str) -> None:
        _require(bool(self.name) and self.name.isidentifier(), f"{where}.name",
                 f"must be a plain name, got {self.name!r}")
        _finite(f"{where}.azimuth_deg", self.azimuth_deg)
        _finite(f"{where}.distance_m", self.distance_m)
        _require(self.distance_m >= MIN_SENSOR_DISTANCE_M, f"{where}.distance_m",
                 f"{self.distance_m} m puts {self.name} inside the subject "
                 f"(must be >= {MIN_SENSOR_DISTANCE_M} m from the treadmill centre)")
        _in_range(f"{where}.height_m", self.height_m, 0.1, 3.0)
        _in_range(f"{where}.aim_height_m", self.aim_height_m, 0.0, 2.5)
        _in_range(f"{where}.yaw_error_deg", self.yaw_error_deg, -30.0, 30.0)
        _in_range(f"{where}.roll_deg", self.roll_deg, -30.0, 30.0)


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
    win over both. Raises ParameterError naming ``gait`` or ``body`` for an unknown preset."""
    if gait not in GAIT_PRESETS:
        raise ParameterError(f"gait: unknown preset {gait!r} (known: {', '.join(GAIT_PRESETS)})")
    if body not in BODY_PRESETS and body != "random":
        raise ParameterError(f"body: unknown preset {body!r} (known: {', '.join(BODY_PRESETS)}, random)")
    fields_ = {**GAIT_PRESETS[gait], **({} if body == "random" else BODY_PRESETS[body])}
    fields_.update({k: v for k, v in given.items() if v is not None})
    return SubjectConfig.drawn(seed, **fields_) if body == "random" else SubjectConfig(**fields_)


@dataclass(frozen=True)
class RigConfig:
    """The sensors.

    Attributes:
        sensors: the placements (default: the paper's five-sensor layout).
        reference: the reference sensor name (default: the one most directly behind).
        fov_h_deg, fov_v_deg: Kinect v2 depth field of view (Microsoft: 70.6 x 60 deg; the
            paper quotes the Kinect v1 figures 57 x 43 deg).
        range_m: usable depth range (Microsoft: 0.5-4.5 m).
    """

    sensors: tuple[SensorPlacement, ...] = PAPER_RIG
    reference: str | None = None
    fov_h_deg: float = 70.6
    fov_v_deg: float = 60.0
    range_m: tuple[float, float] = (0.5, 4.5)

    def __post_init__(self) -> None:
        _require(isinstance(self.sensors, tuple), "rig.sensors", "must be a tuple of SensorPlacement")
        _require(len(self.sensors) >= 1, "rig.sensors", "need at least one sensor (got 0)")
        names = [s.name for s in self.sensors]
        _require(len(set(names)) == len(names), "rig.sensors", f"sensor names repeat: {names}")
        for i, s in enumerate(self.sensors):
            s.validate(f"rig.sensors[{i}]")
        if self.reference is not None:
            _require(self.reference in names, "rig.reference", f"{self.reference!r} is not one of {names}")
        _in_range("rig.fov_h_deg", self.fov_h_deg, 10.0, 170.0)
        _in_range("rig.fov_v_deg", self.fov_v_deg, 10.0, 170.0)
        _require(len(self.range_m) == 2 and 0 <= self.range_m[0] < self.range_m[1], "rig.range_m",
                 f"must be (near, far) with 0 <= near < far, got {self.range_m}")

    @staticmethod
    def paper(n_sensors: int = 5) -> RigConfig:
        """The paper's layout for 5 sensors; otherwise ``n`` sensors spread evenly from the
        subject's right side (90 deg) through behind to their left side (270 deg), 2.0-2.5 m
        away (farther behind), heights 0.9-1.1 m. Raises ParameterError for ``n < 1``."""
        if not isinstance(n_sensors, int) or n_sensors < 1:
            raise ParameterError(f"sensors: need at least one sensor (got {n_sensors})")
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
        """A named rig (``RIG_PRESETS``, docs/simulator.md). Raises ParameterError naming ``rig``."""
        if name not in RIG_PRESETS:
            raise ParameterError(f"rig: unknown preset {name!r} (known: {', '.join(RIG_PRESETS)})")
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


@dataclass(frozen=True)
class FaultConfig:
    """Which faults are injected and how often. Every switch defaults to on.

    Rates are per sensor. "Episode" rates are renewal processes: an episode starts after an
    exponential wait of mean ``1/rate`` seconds of fault-free time, so the expected number of
    episodes in T seconds is ``T / (1/rate + mean duration)``.
    See docs/simulator.md for where each default comes from.
    """

    # Gaussian measurement noise: sigma = noise_sigma_m * joint scale * (d / ref)^exp * (1 + edge_gain * edge_on)
    noise: bool = True
    noise_sigma_m: float = 0.012
    noise_ref_distance_m: float = 2.0
    noise_distance_exponent: float = 1.0
    noise_edge_gain: float = 1.0
    noise_depth_factor: float = 1.3
    noise_tau_s: float = 0.1
    noise_shared_fraction: float = 0.5
    # constant per-sensor, per-joint offset (view-dependent systematic error)
    bias: bool = True
    bias_sigma_m: float = 0.008
    # self-occlusion: hidden joints become inferred and drift or snap onto the other limb
    occlusion: bool = True
    occlusion_margin_m: float = 0.03
    occlusion_episode_s: float = 0.7
    snap_probability: float = 0.35
    drift_max_m: float = 0.16
    drift_tau_s: float = 0.25
    inferred_reported_tracked: float = 0.15
    not_tracked_probability: float = 0.05
    # left/right leg label swaps in side views
    leg_swap: bool = True
    leg_swap_rate_per_s: float = 0.12
    leg_swap_duration_s: tuple[float, float] = (0.2, 1.0)
    leg_swap_min_edge_on: float = 0.5
    # whole-body mirroring of sensors behind the subject
    mirror: bool = True
    mirror_min_azimuth_deg: float = 100.0
    # sporadic gross spikes
    spikes: bool = True
    spike_rate: float = 0.002
    spike_size_m: tuple[float, float] = (0.15, 0.50)
    spike_reported_tracked: float = 0.7
    # lost bodies and dropped frames
    body_lost: bool = True
    body_lost_rate_per_s: float = 0.02
    body_lost_duration_s: tuple[float, float] = (0.1, 1.0)
    drops: bool = True
    drop_rate: float = 0.003
    # host clocks
    clock: bool = True
    clock_offset_max_ms: float = 80.0
    clock_drift_ppm: float = 50.0
    clock_jitter_ms: float = 2.0
    # a second person walking past
    second_person: bool = True
    second_person_rate_per_min: float = 1.0
    second_person_duration_s: tuple[float, float] = (2.0, 4.0)
    # labelling: a joint-frame is a gross outlier when farther than this from the truth
    gross_threshold_m: float = 0.10

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            name = f"faults.{f.name}"
            if isinstance(v, bool):
                continue
            if isinstance(v, tuple):
                _require(len(v) == 2, name, f"must be (low, high), got {v}")
                for x in v:
                    _finite(name, x)
                _require(0 <= v[0] <= v[1], name, f"must be (low, high) with 0 <= low <= high, got {v}")
                continue
            _finite(name, v)
            _require(v >= 0, name, f"must be >= 0, got {v}")
        for p in ("snap_probability", "inferred_reported_tracked", "not_tracked_probability", "spike_rate",
                  "drop_rate", "spike_reported_tracked", "leg_swap_min_edge_on", "noise_shared_fraction"):
            _in_range(f"faults.{p}", getattr(self, p), 0.0, 1.0)
        _require(self.noise_ref_distance_m > 0, "faults.noise_ref_distance_m", "must be > 0")
        _require(self.gross_threshold_m > 0, "faults.gross_threshold_m", "must be > 0")
        _require(self.drift_tau_s > 0, "faults.drift_tau_s", "must be > 0")

    @staticmethod
    def from_names(spec: str) -> FaultConfig:
        """``"all"``, ``"none"``, a comma list of names (``"spikes,occlusion"``), or ``"all"``
        minus names (``"all,-mirror"``). Names: see ``FAULT_NAMES``. Raises ParameterError."""
        items = [s.strip() for s in spec.split(",") if s.strip()]
        _require(bool(items), "faults", "empty fault list (use 'all' or 'none')")
        on: set[str] = set()
        for it in items:
            if it == "all":
                on |= set(FAULT_NAMES)
            elif it == "none":
                on.clear()
            elif it.startswith("-"):
                _require(it[1:] in FAULT_NAMES, "faults", f"unknown fault {it[1:]!r} (known: {', '.join(FAULT_NAMES)})")
                on.discard(it[1:])
            else:
                _require(it in FAULT_NAMES, "faults",
                         f"unknown fault {it!r} (known: all, none, {', '.join(FAULT_NAMES)})")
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
class SimConfig:
    """One simulated session.

    Attributes:
        duration_s: length of the session, s (the paper: one minute per subject).
        rate_hz: nominal frame rate of every sensor (Kinect v2 body frames: 30 Hz).
        seed: seed of ``numpy.random.SeedSequence``; equal configs give identical output.
        subject, rig, faults: see their classes.
    """

    duration_s: float = 60.0
    rate_hz: float = 30.0
    seed: int = 0
    subject: SubjectConfig = field(default_factory=SubjectConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        _finite("duration_s", self.duration_s)
        _require(self.duration_s > 0, "duration_s", f"must be > 0 s, got {self.duration_s}")
        _require(self.duration_s <= 3600, "duration_s", f"must be <= 3600 s, got {self.duration_s}")
        _finite("rate_hz", self.rate_hz)
        _require(self.rate_hz > 0, "rate_hz", f"must be > 0 Hz, got {self.rate_hz}")
        _require(self.rate_hz <= 120, "rate_hz", f"must be <= 120 Hz, got {self.rate_hz}")
        _require(self.duration_s * self.rate_hz >= 2, "duration_s",
                 f"{self.duration_s} s at {self.rate_hz} Hz gives fewer than 2 frames")
        _require(isinstance(self.seed, numbers.Integral) and not isinstance(self.seed, bool) and self.seed >= 0,
                 "seed", f"must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))  # numpy integers -> int (JSON, SeedSequence)
        for name, cls in (("subject", SubjectConfig), ("rig", RigConfig), ("faults", FaultConfig)):
            _require(isinstance(getattr(self, name), cls), name, f"must be a {cls.__name__}")

    @property
    def n_frames(self) -> int:
        """Frames per sensor before drops."""
        return int(math.floor(self.duration_s * self.rate_hz + 1e-9))

    def with_(self, **changes: Any) -> SimConfig:
        return replace(self, **changes)
