"""Parameters of the clean stage: frozen dataclasses, every default in this one file.

A pipeline TOML table ``[clean]`` maps 1:1 onto :class:`CleanParams` (nested dataclasses are
nested tables: ``[clean.kmeans]``, ``[clean.region]``, ...); :func:`params_from_dict` does
that mapping and rejects unknown keys.

Three presets:
- ``CleanParams()``: kinlog's default (the paper's Algorithm 1 plus every extra check on).
- ``CleanParams.paper()``: Algorithm 1 of the paper only (region + K-means rules + Table I).
- ``CleanParams.passthrough()``: subject selection only (the paper's "AWF without RO").
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field, fields, replace
from typing import Any

from kinlog.errors import ParameterError
from kinlog.joints import JOINT_SETS, has_joint

# Vertical band of each joint group relative to the subject's median pelvis height, metres
# (Kinect y is up). Generous: an adult of 1.5-2.0 m walking on a treadmill, arm swing, a camera
# pitched by up to ~20 degrees. A joint's group is the first key contained in its name.
DEFAULT_BANDS: dict[str, tuple[float, float]] = {
    "head": (0.25, 1.10),
    "neck": (0.20, 0.95),
    "spineshoulder": (0.15, 0.85),
    "spine_chest": (0.10, 0.80),
    "shoulder": (0.10, 0.85),
    "clavicle": (0.10, 0.85),
    "elbow": (-0.30, 0.85),
    "wrist": (-0.65, 1.00),
    "hand": (-0.75, 1.10),
    "thumb": (-0.75, 1.10),
    "spinemid": (-0.10, 0.50),
    "spine_navel": (-0.10, 0.50),
    "spinebase": (-0.25, 0.25),
    "pelvis": (-0.25, 0.25),
    "hip": (-0.30, 0.25),
    "knee": (-0.85, -0.05),
    "ankle": (-1.30, -0.30),
    "foot": (-1.35, -0.30),
    "nose": (0.25, 1.10),
    "eye": (0.25, 1.10),
    "ear": (0.25, 1.10),
}


def _bad(name: str, value: object, why: str) -> ParameterError:
    return ParameterError(f"clean.{name} = {value!r}: {why}")


@dataclass(frozen=True)
class SubjectParams:
    """Subject selection (several bodies per frame).

    The walking region for selection is a box in the sensor frame (metres): depth ``z`` in
    ``depth_m`` (the Kinect v2 working range, with margin) and ``|x| <= half_width_m``. The
    subject is the body id whose pelvis is inside that box in the most frames (ties: the id
    whose pelvis moves least, i.e. the one standing on the treadmill). Kinect gives a body a
    new id after it loses it, so in frames without the subject's id the body whose pelvis is
    within ``follow_radius_m`` of the subject's median pelvis is taken instead (counted in the
    summary).
    """

    depth_m: tuple[float, float] = (0.4, 5.0)
    half_width_m: float = 2.5
    follow_radius_m: float = 0.5

    def __post_init__(self) -> None:
        lo, hi = self.depth_m
        if not (0 <= lo < hi):
            raise _bad("subject.depth_m", self.depth_m, "need 0 <= near < far")
        if not self.half_width_m > 0:
            raise _bad("subject.half_width_m", self.half_width_m, "must be > 0")
        if not self.follow_radius_m >= 0:
            raise _bad("subject.follow_radius_m", self.follow_radius_m, "must be >= 0")


@dataclass(frozen=True)
class RegionParams:
    """Spatial region constraints (paper Alg. 1 steps 1-2) and body-structure constraints.

    The treadmill volume is derived from the data: its centre is the subject's median pelvis
    position in this sensor's frame. A joint sample is inside when its horizontal (x, z)
    distance from the centre is <= ``horizontal_radius_m`` and its height above the centre is
    inside its group's band (``DEFAULT_BANDS`` updated with ``bands``: group -> [low, high],
    metres). ``boxes`` overrides
    that with explicit axis-aligned boxes in the sensor frame: joint name (or ``"*"`` for
    all) -> ``[xmin, xmax, ymin, ymax, zmin, zmax]``; a joint is named in any joint set's terms
    (``knee_left``, ``KneeLeft``, ``KNEE_LEFT``: ``kinlog.joints.find_joint``), so one pipeline
    serves Kinect v2 and Azure Kinect sessions.

    ``structure``: a left-side leg joint (knee, ankle, foot) must not lie farther than
    ``structure_margin_m`` on the right of the spine line along the body's lateral axis (from
    the shoulders and hips), and vice versa; a joint may not lie within ``superposition_m``
    of its left/right twin (a hidden limb snapped onto the visible one; the INFERRED one is
    blamed); and a sided joint not reported TRACKED must keep its usual lateral offset from
    the pelvis (learnt from its visible twin, mirrored) within ``lateral_tol_m``. 0 switches
    the last two off. All give reason STRUCTURE. A whole-body mirrored skeleton passes
    (its shoulders are mirrored too).
    """

    enabled: bool = True
    horizontal_radius_m: float = 1.0
    bands: dict[str, tuple[float, float]] = field(default_factory=dict)
    boxes: dict[str, tuple[float, float, float, float, float, float]] = field(default_factory=dict)
    structure: bool = True
    structure_margin_m: float = 0.15
    superposition_m: float = 0.10
    lateral_tol_m: float = 0.10

    def __post_init__(self) -> None:
        if not self.horizontal_radius_m > 0:
            raise _bad("region.horizontal_radius_m", self.horizontal_radius_m, "must be > 0")
        for k, v in self.bands.items():
            if k not in DEFAULT_BANDS:
                raise _bad(f"region.bands.{k}", v, f"unknown joint group (known: {', '.join(DEFAULT_BANDS)})")
            if len(v) != 2 or not v[0] < v[1]:
                raise _bad(f"region.bands.{k}", v, "need [low, high] with low < high")
        for k, box in self.boxes.items():
            if k != "*" and not any(has_joint(js, k) for js in JOINT_SETS.values()):
                raise _bad(f"region.boxes.{k}", box, "not a joint of any joint set (name it as knee_left, "
                                                     "KneeLeft or KNEE_LEFT; see kinlog/joints.py)")
            if len(box) != 6 or not (box[0] < box[1] and box[2] < box[3] and box[4] < box[5]):
                raise _bad(f"region.boxes.{k}", box, "need [xmin, xmax, ymin, ymax, zmin, zmax], each min < max")
        if not self.lateral_tol_m >= 0:
            raise _bad("region.lateral_tol_m", self.lateral_tol_m, "must be >= 0")
        if not self.superposition_m >= 0:
            raise _bad("region.superposition_m", self.superposition_m, "must be >= 0")
        if not self.structure_margin_m >= 0:
            raise _bad("region.structure_margin_m", self.structure_margin_m, "must be >= 0")


@dataclass(frozen=True)
class KMeansParams:
    """K-means per (sensor, joint) series and the paper's two rules.

    The paper does not say how K is chosen. ``k_mode = "fixed"`` uses ``k`` for every series;
    ``"silhouette"`` runs K in ``k_range`` (inclusive) and keeps, per series, the K with the
    largest simplified silhouette (Hruschka et al. 2004: a = distance to own centre, b = to the
    nearest other centre, s = (b - a) / max(a, b), averaged), O(N K) instead of O(N^2).
    Rules: a cluster with ``n_i <= N / (small_cluster_div * K)`` is outliers (the paper: 3);
    in larger clusters a point with ``d >= mu + sigma_k * sigma`` is an outlier (paper: 3,
    Pauta). ``N`` is the number of points clustered (after the region step). Lloyd stops
    when no label changes or the centres move less than ``tol_m`` (1 mm: far below the
    sensor's noise; the K-means of a gait loop otherwise creeps for dozens of iterations).
    ``float32`` compares distances in float32 during the iterations (centres, the final E step
    and the rules stay float64); ``false`` gives exactly scikit-learn's fixed point from the
    same initial centres (tests/stages/test_clean_kmeans.py).
    """

    enabled: bool = True
    k_mode: str = "fixed"
    k: int = 4
    k_range: tuple[int, int] = (2, 6)
    small_cluster_div: float = 3.0
    sigma_k: float = 3.0
    max_iter: int = 100
    tol_m: float = 1e-3
    float32: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.k_mode not in ("fixed", "silhouette"):
            raise _bad("kmeans.k_mode", self.k_mode, "must be 'fixed' or 'silhouette'")
        if not (isinstance(self.k, int) and self.k >= 1):
            raise _bad("kmeans.k", self.k, "must be an integer >= 1")
        lo, hi = self.k_range
        if not (2 <= lo <= hi <= 20):
            raise _bad("kmeans.k_range", self.k_range, "need 2 <= low <= high <= 20")
        if not self.small_cluster_div > 0:
            raise _bad("kmeans.small_cluster_div", self.small_cluster_div, "must be > 0")
        if not self.sigma_k > 0:
            raise _bad("kmeans.sigma_k", self.sigma_k, "must be > 0")
        if not self.tol_m >= 0:
            raise _bad("kmeans.tol_m", self.tol_m, "must be >= 0")
        if not self.max_iter >= 1:
            raise _bad("kmeans.max_iter", self.max_iter, "must be >= 1")


@dataclass(frozen=True)
class TrackingParams:
    """Kinect tracking state as evidence (beyond the paper).

    ``not_tracked``: a position the SDK marked NOT_TRACKED is rejected. ``inferred``:
    ``"ignore"`` (the default; the state is still evidence for the structure checks, which
    judge only non-TRACKED samples against the lateral band and blame the INFERRED one of two
    superposed twins); ``"reject"`` (every INFERRED sample); ``"evidence"`` (an INFERRED
    sample is rejected when it is also farther than ``inferred_residual_m`` from the median of
    its neighbours). On simulated sessions both rejecting modes cost more precision than they
    gain recall (docs/clean.md).
    """

    enabled: bool = True
    not_tracked: bool = True
    inferred: str = "ignore"
    inferred_residual_m: float = 0.06

    def __post_init__(self) -> None:
        if self.inferred not in ("ignore", "reject", "evidence"):
            raise _bad("tracking.inferred", self.inferred, "must be 'ignore', 'reject' or 'evidence'")
        if not self.inferred_residual_m > 0:
            raise _bad("tracking.inferred_residual_m", self.inferred_residual_m, "must be > 0")


@dataclass(frozen=True)
class VelocityParams:
    """Single-frame spikes (beyond the paper).

    A sample is a spike when it is farther from the median of its valid neighbours within
    ``window`` frames on each side than ``max_speed_mps * gap`` (gap = time to its nearest
    valid neighbour, s) plus ``noise_m``. Walking joints stay below ~4.5 m/s (the swinging
    foot peaks near 4 m/s at a brisk walk), so 4.5 m/s over one 33 ms frame is 15 cm.
    """

    enabled: bool = True
    max_speed_mps: float = 4.5
    noise_m: float = 0.03
    window: int = 2

    def __post_init__(self) -> None:
        if not self.max_speed_mps > 0:
            raise _bad("velocity.max_speed_mps", self.max_speed_mps, "must be > 0")
        if not self.noise_m >= 0:
            raise _bad("velocity.noise_m", self.noise_m, "must be >= 0")
        if not (isinstance(self.window, int) and self.window >= 1):
            raise _bad("velocity.window", self.window, "must be an integer >= 1")


@dataclass(frozen=True)
class BoneParams:
    """Bone-length consistency within a frame (beyond the paper).

    Each bone's length in a frame is compared with the sensor's robust (median) length of that
    bone; a deviation above ``max(rel_tol * median, abs_tol_m)`` marks the bone bad. A joint is
    rejected when at least ``min_bad_fraction`` of its (valid-neighbour) bones are bad and at
    least one is; a leaf joint with one bad bone is blamed only when its parent's other bones
    are fine.
    """

    enabled: bool = True
    rel_tol: float = 0.5
    abs_tol_m: float = 0.15
    min_bad_fraction: float = 0.99

    def __post_init__(self) -> None:
        if not self.rel_tol > 0:
            raise _bad("bone.rel_tol", self.rel_tol, "must be > 0")
        if not self.abs_tol_m >= 0:
            raise _bad("bone.abs_tol_m", self.abs_tol_m, "must be >= 0")
        if not 0 < self.min_bad_fraction <= 1:
            raise _bad("bone.min_bad_fraction", self.min_bad_fraction, "must be in (0, 1]")


@dataclass(frozen=True)
class LegSwapParams:
    """Per-frame leg-swap correction (beyond the paper).

    Kinect swaps the leg labels for stretches of frames in side views. Per frame, the signed
    separation ``s = sum over leg pairs of (left - right) . lateral`` is computed, the lateral
    axis being the session's robust shoulder/hip axis (``region.lateral_axis``). A frame with
    ``s < -min_score_m`` is swapped; one with ``|s| <= min_score_m`` (ambiguous) takes the
    labelling that is more continuous with the previous frame. The legs are then relabelled
    (``joints.leg_mirror``) and ``Correction.LEG_SWAP`` is set.
    A whole-body mirrored skeleton (sensor behind the subject) has its shoulders mirrored too,
    so its score stays positive and it is left alone (align detects it).
    """

    enabled: bool = True
    min_score_m: float = 0.03

    def __post_init__(self) -> None:
        if not self.min_score_m >= 0:
            raise _bad("leg_swap.min_score_m", self.min_score_m, "must be >= 0")


@dataclass(frozen=True)
class PhaseParams:
    """Gait-phase template detector and confirmation (beyond the paper; ``phase.py``).

    Each joint relative to the pelvis is compared with its median path over the gait cycles
    (``bins`` phase bins, interpolated). Rejection (reason PHASE): a sample the Kinect reported
    INFERRED whose distance from the path exceeds
    ``max(inferred_floor_m, median + inferred_k_mad * 1.4826 MAD)`` of that joint's distances;
    with ``tracked = true`` also a TRACKED one beyond ``max(floor_m, median + k_mad * ...)``
    (off by default: on simulated sessions its calls were right less than half the time, the
    large tracked errors left being noise tails the template cannot tell from noise).
    Confirmation: a sample rejected by the paper's two K-means rules (SMALL_CLUSTER, SIGMA3),
    the velocity, bone-length or structure checks is reinstated when its phase residual is
    below ``confirm_m`` (0 = off): it lies on its joint's usual path at that phase. Region,
    tracking-state and unusable decisions are never reversed. (The paper configuration has
    the whole phase step off, so its Algorithm 1 stays as published.)
    ``iterations``: template passes (each rebuilt without the previous pass's rejects).
    ``min_cycles``: fewer complete gait cycles than this and nothing is judged or confirmed.

    Mirrored-twin templates (``mirror``, ``phase.mirror_template``): the template is built from
    TRACKED samples only (self-occlusion recurs at the same phases every stride, so a template
    of every sample learns the drift); a phase bin where fewer than ``coverage`` of the frames
    have a TRACKED sample of the joint takes the joint's twin half a stride later, mirrored by
    the body's sagittal reflection fitted in the sensor frame. The mirror of a joint is used
    when it agrees with the joint's own template within ``mirror_max_gap_m`` (median) over at
    least ``mirror_min_pairs`` frames where both are known; a joint with fewer such frames (hidden
    wherever its twin is seen) only where the twin is seen in ``mirror_solo_coverage`` of the
    strides. An INFERRED sample judged against a mirrored twin is rejected beyond
    ``mirror_floor_m`` (a TRACKED one there is never judged, even with ``tracked``). ``toward_cos``:
    an INFERRED sample is rejected only if its residual points towards the sensor (horizontal
    cosine >= this; -1 = any direction, the default):
    occlusion drift pulls a hidden joint towards the visible surface, but on simulated
    sessions the rule trades recall for precision at the same rate as ``mirror_floor_m`` does
    (docs/clean.md), so it is off. ``mirror = false`` is the detector of the first version.
    """

    enabled: bool = True
    bins: int = 40
    tracked: bool = False
    floor_m: float = 0.12
    k_mad: float = 4.0
    inferred_floor_m: float = 0.10
    inferred_k_mad: float = 2.0
    confirm_m: float = 0.10
    iterations: int = 1
    min_cycles: int = 4
    mirror: bool = True
    coverage: float = 0.5
    mirror_floor_m: float = 0.12
    mirror_min_pairs: int = 30
    mirror_max_gap_m: float = 0.08
    mirror_solo_coverage: float = 0.9
    toward_cos: float = -1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.bins, int) and 4 <= self.bins <= 200):
            raise _bad("phase.bins", self.bins, "must be an integer in 4..200")
        for name in ("floor_m", "k_mad", "inferred_floor_m", "inferred_k_mad"):
            if not getattr(self, name) > 0:
                raise _bad(f"phase.{name}", getattr(self, name), "must be > 0")
        if not self.confirm_m >= 0:
            raise _bad("phase.confirm_m", self.confirm_m, "must be >= 0")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise _bad("phase.iterations", self.iterations, "must be an integer >= 1")
        if not (isinstance(self.min_cycles, int) and self.min_cycles >= 1):
            raise _bad("phase.min_cycles", self.min_cycles, "must be an integer >= 1")
        if not 0 < self.coverage <= 1:
            raise _bad("phase.coverage", self.coverage, "must be in (0, 1]")
        for name in ("mirror_floor_m", "mirror_max_gap_m"):
            if not getattr(self, name) > 0:
                raise _bad(f"phase.{name}", getattr(self, name), "must be > 0")
        if not (isinstance(self.mirror_min_pairs, int) and self.mirror_min_pairs >= 0):
            raise _bad("phase.mirror_min_pairs", self.mirror_min_pairs, "must be an integer >= 0")
        if not self.mirror_solo_coverage > 0:
            raise _bad("phase.mirror_solo_coverage", self.mirror_solo_coverage, "must be > 0 (> 1 = never)")
        if not -1 <= self.toward_cos <= 1:
            raise _bad("phase.toward_cos", self.toward_cos, "must be in [-1, 1] (-1 = any direction)")


@dataclass(frozen=True)
class CrossViewParams:
    """The cross-view pass (``crossview.py``, beyond the paper): after a first clean -> align,
    a joint-frame farther from the other sensors' consensus than ``max_dev_m`` (TRACKED) or
    ``max_dev_inferred_m`` (INFERRED: the Kinect's own guess, a priori likelier to be a hidden
    joint's drift) -> CROSS_VIEW. Measured choices (docs/clean.md, "Cross-view pass").

    ``enabled``: whether the pipeline runs the second pass (clean -> align -> clean
    --cross-view -> align -> fuse); off in the paper configuration. ``k_scale``: > 0 raises a
    threshold to ``k_scale`` x the sensor-joint's median deviation (off: the target, a gross
    error, is absolute, and the scaled floor cost recall). ``min_others``: other sensors that
    must have the joint and agree for a consensus (>= 2: a consensus of one is no consensus;
    default 3: the median of two others is their midpoint and cannot out-vote an error in
    one of them, so with three or four sensors the pass flags nothing or little). ``min_frames``: frames
    compared before a sensor-joint is judged at all. ``max_gap_s``: the others are
    interpolated over gaps up to this long (align's rule). ``rounds``: repeat, leaving the
    previous round's calls out of the consensus. ``subtract_offset``: remove each sensor-
    joint's median offset from the consensus first (off: the offset is part of the sensor's
    error). ``leg_swaps``: compare frames with the legs relabelled where that fits the
    consensus clearly better (align's rule and thresholds, ``FacingParams``).
    ``consensus``: ``"median"`` of the others, or ``"weighted"``: the inverse-variance mean
    (each other's variance = its median deviation from the median, squared) of the others
    within ``max(gate_m, gate_k * its scale)`` of their median. ``se_k``: > 0 raises each
    sample's threshold by ``se_k`` x the standard error of its consensus (per axis, from the
    weights of the others that formed it, combined with ``se_cal_m`` for the calibration;
    weighted consensus only); off: measured, it moves along the same precision/recall
    trade-off as the thresholds (docs/clean.md).

    Where exactly two others have the joint (``two_others = "evidence"``; ``"small_rigs"``,
    the default: only in sessions with no more than ``min_others`` sensors, i.e. 3-sensor rigs;
    ``"off"``: not judged there unless ``min_others`` is 2, then their midpoint; measured on 4-
    and 5-sensor rigs, "evidence" trades 0.2-0.5 points of precision for as much recall,
    docs/clean.md), the decision uses evidence
    beyond their midpoint (``crossview.py``, "Two others"): the two agree within ``agree_m``
    (their mean is the consensus); else the judged sample agrees with one of them (a 2-of-3
    majority: kept); else the agreed track of the surrounding ``window_frames`` frames
    (temporal continuity), the tracking states, the subject's session bone lengths (a
    difference of ``bone_margin_m`` decides) and each sensor's share of agreeing frames over
    +- ``window_frames`` (a difference of ``window_margin`` decides), in that order.
    """

    enabled: bool = True
    max_dev_m: float = 0.15
    max_dev_inferred_m: float = 0.115
    k_scale: float = 0.0
    min_others: int = 3
    min_frames: int = 30
    max_gap_s: float = 0.1
    rounds: int = 2
    subtract_offset: bool = False
    leg_swaps: bool = True
    consensus: str = "weighted"
    gate_m: float = 0.10
    gate_k: float = 3.0
    se_k: float = 0.0
    se_cal_m: float = 0.0075
    two_others: str = "small_rigs"
    agree_m: float = 0.10
    window_frames: int = 15
    bone_margin_m: float = 0.02
    window_margin: float = 0.25

    def __post_init__(self) -> None:
        if self.two_others not in ("evidence", "small_rigs", "off"):
            raise _bad("cross_view.two_others", self.two_others, "must be 'evidence', 'small_rigs' or 'off'")
        if not (self.agree_m > 0 and self.bone_margin_m >= 0 and 0 <= self.window_margin <= 1):
            raise _bad("cross_view.agree_m/bone_margin_m/window_margin",
                       (self.agree_m, self.bone_margin_m, self.window_margin),
                       "need agree_m > 0 m, bone_margin_m >= 0 m, window_margin in [0, 1]")
        if not (isinstance(self.window_frames, int) and self.window_frames >= 1):
            raise _bad("cross_view.window_frames", self.window_frames, "must be an integer >= 1")
        if not (self.se_k >= 0 and self.se_cal_m >= 0):
            raise _bad("cross_view.se_k/se_cal_m", (self.se_k, self.se_cal_m), "must be >= 0")
        if not (self.max_dev_m > 0 and self.max_dev_inferred_m > 0):
            raise _bad("cross_view.max_dev_m/max_dev_inferred_m", (self.max_dev_m, self.max_dev_inferred_m),
                       "must be > 0 m")
        if not self.k_scale >= 0:
            raise _bad("cross_view.k_scale", self.k_scale, "must be >= 0 (0: no scaled floor)")
        if not (isinstance(self.min_others, int) and self.min_others >= 2):
            raise _bad("cross_view.min_others", self.min_others,
                       "must be an integer >= 2 (one other is no consensus)")
        if not (isinstance(self.min_frames, int) and self.min_frames >= 1):
            raise _bad("cross_view.min_frames", self.min_frames, "must be an integer >= 1")
        if not 0 < self.max_gap_s <= 2.0:
            raise _bad("cross_view.max_gap_s", self.max_gap_s, "must be in (0, 2] s")
        if self.consensus not in ("median", "weighted"):
            raise _bad("cross_view.consensus", self.consensus, "must be 'median' or 'weighted'")
        if not (self.gate_m >= 0 and self.gate_k > 0):
            raise _bad("cross_view.gate_m/gate_k", (self.gate_m, self.gate_k), "need gate_m >= 0 and gate_k > 0")
        if not (isinstance(self.rounds, int) and self.rounds >= 1):
            raise _bad("cross_view.rounds", self.rounds, "must be an integer >= 1")


@dataclass(frozen=True)
class CleanParams:
    """All clean-stage parameters.

    ``unusable_fraction``: the paper's Table I rule: a joint of a sensor with more than this
    fraction of its reported samples rejected is unusable (all frames invalid, reason
    UNUSABLE_JOINT). ``min_points``: a joint with fewer reported samples than this (or fewer
    than K) is unusable too.
    """

    subject: SubjectParams = field(default_factory=SubjectParams)
    region: RegionParams = field(default_factory=RegionParams)
    kmeans: KMeansParams = field(default_factory=KMeansParams)
    tracking: TrackingParams = field(default_factory=TrackingParams)
    velocity: VelocityParams = field(default_factory=VelocityParams)
    bone: BoneParams = field(default_factory=BoneParams)
    leg_swap: LegSwapParams = field(default_factory=LegSwapParams)
    phase: PhaseParams = field(default_factory=PhaseParams)
    cross_view: CrossViewParams = field(default_factory=CrossViewParams)
    unusable_fraction: float = 1.0 / 3.0
    unusable: bool = True
    min_points: int = 10

    def __post_init__(self) -> None:
        if not 0 < self.unusable_fraction <= 1 or math.isnan(self.unusable_fraction):
            raise _bad("unusable_fraction", self.unusable_fraction, "must be in (0, 1]")
        if not (isinstance(self.min_points, int) and self.min_points >= 1):
            raise _bad("min_points", self.min_points, "must be an integer >= 1")

    @staticmethod
    def paper() -> CleanParams:
        """Algorithm 1 only: region + K-means rules + the Table I unusable rule; no extras."""
        return CleanParams(
            region=RegionParams(structure=False),
            tracking=TrackingParams(enabled=False),
            velocity=VelocityParams(enabled=False),
            bone=BoneParams(enabled=False),
            leg_swap=LegSwapParams(enabled=False),
            phase=PhaseParams(enabled=False),
            cross_view=CrossViewParams(enabled=False),
        )

    @staticmethod
    def passthrough() -> CleanParams:
        """Subject selection only: nothing is rejected except what the sensor did not give."""
        return CleanParams(
            region=RegionParams(enabled=False, structure=False),
            kmeans=KMeansParams(enabled=False),
            tracking=TrackingParams(enabled=False),
            velocity=VelocityParams(enabled=False),
            bone=BoneParams(enabled=False),
            leg_swap=LegSwapParams(enabled=False),
            phase=PhaseParams(enabled=False),
            cross_view=CrossViewParams(enabled=False),
            unusable=False,
        )


def _coerce(name: str, tp: Any, value: Any) -> Any:
    """Convert a TOML value to a field type (lists -> tuples), checking basic types."""
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ParameterError(f"clean.{name}: expected a table, got {value!r}")
        return _build(tp, value, f"{name}.")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f"clean.{name}: expected a list, got {value!r}")
        return tuple(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v for v in value)
    if origin is dict:
        if not isinstance(value, dict):
            raise ParameterError(f"clean.{name}: expected a table, got {value!r}")
        return {str(k): tuple(v) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"clean.{name}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"clean.{name}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"clean.{name}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ParameterError(f"clean.{name}: expected a string, got {value!r}")
        return value
    return value


def _build(cls: type, d: dict[str, Any], prefix: str = "", base: Any = None) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    for key in d:
        if key not in known:
            msg = f"clean.{prefix}{key}: unknown parameter (known: {', '.join(sorted(known))})"
            raise ParameterError(msg)
    base = base if base is not None else cls()
    changes = {}
    for key, value in d.items():
        tp = hints[key]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp) and isinstance(value, dict):
            changes[key] = _build(tp, value, f"{prefix}{key}.", getattr(base, key))
        else:
            changes[key] = _coerce(f"{prefix}{key}", tp, value)
    return replace(base, **changes)


def params_from_dict(d: dict[str, Any] | None, base: CleanParams | None = None) -> CleanParams:
    """Map a pipeline's ``[clean]`` table onto CleanParams.

    ``d`` may hold ``preset = "default" | "paper" | "passthrough"`` to start from that preset;
    every other key overrides a field (nested tables for nested dataclasses). Raises
    ParameterError naming the first unknown key or ill-typed value.
    """
    d = dict(d or {})
    preset = d.pop("preset", None)
    if preset is not None:
        presets = {"default": CleanParams, "paper": CleanParams.paper, "passthrough": CleanParams.passthrough}
        if preset not in presets:
            raise ParameterError(f"clean.preset = {preset!r}: must be one of {', '.join(presets)}")
        base = presets[preset]()
    return _build(CleanParams, d, "", base)

