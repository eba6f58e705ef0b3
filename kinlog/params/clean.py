"""Parameters of the clean stage: frozen dataclasses, every default and constraint in this file.

A pipeline TOML table ``[clean]`` maps 1:1 onto :class:`CleanParams` (nested dataclasses are
nested tables: ``[clean.kmeans]``, ``[clean.region]``, ...), read by
:func:`kinlog.params.loader.from_table`.

Presets (:meth:`CleanParams.presets`, the one table the CLI's ``--preset`` and a pipeline's
``preset = ...`` both use):
- ``default``: kinlog's default (the paper's Algorithm 1 plus every extra check on).
- ``paper``: Algorithm 1 of the paper only (region + K-means rules + Table I).
- ``passthrough``: subject selection only (the paper's "AWF without RO").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from kinlog.params.constraints import Each, Entries, Increasing, Interval, Length, OneOf, Params, Satisfies, param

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

_POS = Interval(float, 0, None, closed="neither")
_NONNEG = Interval(float, 0, None)
_UNIT = Interval(float, 0, 1, closed="right")  # (0, 1]


def _is_joint_name(name: Any) -> bool:
    """``"*"`` or a joint of any joint set, in any set's spelling (imported here: kinlog.joints
    needs numpy, which loading a pipeline file should not)."""
    from kinlog.joints import JOINT_SETS, has_joint

    return name == "*" or any(has_joint(js, name) for js in JOINT_SETS.values())


# group -> [low, high] (metres above the median pelvis), low < high
_BAND_ENTRIES = Entries(
    keys=(Satisfies(lambda k: k in DEFAULT_BANDS, "unknown joint group (known: " + ", ".join(DEFAULT_BANDS) + ")"),),
    values=(Length(2), Increasing(what="need [low, high] with low < high")))
# joint name or "*" -> [xmin, xmax, ymin, ymax, zmin, zmax] (metres, sensor frame)
_BOX_ENTRIES = Entries(
    keys=(Satisfies(_is_joint_name, "is not a joint of any joint set (name it as knee_left, KneeLeft or KNEE_LEFT; "
                                    "see kinlog/joints.py)"),),
    values=(Length(6), Increasing(pairs=((0, 1), (2, 3), (4, 5)),
                                  what="need [xmin, xmax, ymin, ymax, zmin, zmax], each min < max")))


@dataclass(frozen=True)
class SubjectParams(Params):
    """Subject selection (several bodies per frame).

    The walking region for selection is a box in the sensor frame (metres): depth ``z`` in
    ``depth_m`` (the Kinect v2 working range, with margin) and ``|x| <= half_width_m``. The
    subject is the body id whose pelvis is inside that box in the most frames (ties: the id
    whose pelvis moves least, i.e. the one standing on the treadmill). Kinect gives a body a
    new id after it loses it, so in frames without the subject's id the body whose pelvis is
    within ``follow_radius_m`` of the subject's median pelvis is taken instead (counted in the
    summary).
    """

    _section = "clean.subject"

    depth_m: tuple[float, float] = param((0.4, 5.0), Length(2), Each((_NONNEG,)),
                                         Increasing(what="need 0 <= near < far"))
    half_width_m: float = param(2.5, _POS)
    follow_radius_m: float = param(0.5, _NONNEG)


@dataclass(frozen=True)
class RegionParams(Params):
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

    _section = "clean.region"

    enabled: bool = True
    horizontal_radius_m: float = param(1.0, _POS)
    bands: dict[str, tuple[float, float]] = param(_BAND_ENTRIES, factory=dict)
    boxes: dict[str, tuple[float, float, float, float, float, float]] = param(_BOX_ENTRIES, factory=dict)
    structure: bool = True
    structure_margin_m: float = param(0.15, _NONNEG)
    superposition_m: float = param(0.10, _NONNEG)
    lateral_tol_m: float = param(0.10, _NONNEG)


@dataclass(frozen=True)
class KMeansParams(Params):
    """K-means per (sensor, joint) series and the paper's two rules.

    The paper does not say how K is chosen. ``k_mode = "fixed"`` uses ``k`` for every series;
    ``"silhouette"`` runs K in ``k_range`` (inclusive) and keeps, per series, the K with the
    largest simplified silhouette (Hruschka et al. 2004: a = distance to own centre, b = to the
    nearest other centre, s = (b - a) / max(a, b), averaged), O(N K) instead of O(N^2).
    Rules: a cluster with ``n_i <= N / (small_cluster_div * K)`` is outliers (the paper: 3);
    in larger clusters a point with ``d >= mu + sigma_k * sigma`` is an outlier (paper: 3,
    Pauta). ``N`` is the number of points clustered (after the region step). Lloyd stops
    when no label changes or the centres move less than ``tol_m`` (metres; 1 mm is far below
    the sensor's noise). ``float32`` compares distances in float32 during the iterations
    (centres, the final E step and the rules stay float64); ``false`` gives exactly
    scikit-learn's fixed point from the same initial centres. ``seed``: the initial centres'
    random generator.
    """

    _section = "clean.kmeans"

    enabled: bool = True
    k_mode: str = param("fixed", OneOf("fixed", "silhouette"))
    k: int = param(4, Interval(int, 1, None))
    k_range: tuple[int, int] = param((2, 6), Length(2), Each((Interval(int, 2, 20),)),
                                     Increasing(strict=False, what="need 2 <= low <= high <= 20"))
    small_cluster_div: float = param(3.0, _POS)
    sigma_k: float = param(3.0, _POS)
    max_iter: int = param(100, Interval(int, 1, None))
    tol_m: float = param(1e-3, _NONNEG)
    float32: bool = True
    seed: int = 0


@dataclass(frozen=True)
class TrackingParams(Params):
    """Kinect tracking state as evidence (beyond the paper).

    ``not_tracked``: a position the SDK marked NOT_TRACKED is rejected. ``inferred``:
    ``"ignore"`` (the default; the state is still evidence for the structure checks, which
    judge only non-TRACKED samples against the lateral band and blame the INFERRED one of two
    superposed twins); ``"reject"`` (every INFERRED sample); ``"evidence"`` (an INFERRED
    sample is rejected when it is also farther than ``inferred_residual_m``, metres, from the
    median of its neighbours). Why ``"ignore"`` is the default: docs/clean.md.
    """

    _section = "clean.tracking"

    enabled: bool = True
    not_tracked: bool = True
    inferred: str = param("ignore", OneOf("ignore", "reject", "evidence"))
    inferred_residual_m: float = param(0.06, _POS)


@dataclass(frozen=True)
class VelocityParams(Params):
    """Single-frame spikes (beyond the paper).

    A sample is a spike when it is farther from the median of its valid neighbours within
    ``window`` frames on each side than ``max_speed_mps * gap`` (gap = time to its nearest
    valid neighbour, s) plus ``noise_m`` (metres). Walking joints stay below ~4.5 m/s (the
    swinging foot peaks near 4 m/s at a brisk walk), so 4.5 m/s over one 33 ms frame is 15 cm.
    """

    _section = "clean.velocity"

    enabled: bool = True
    max_speed_mps: float = param(4.5, _POS)
    noise_m: float = param(0.03, _NONNEG)
    window: int = param(2, Interval(int, 1, None))


@dataclass(frozen=True)
class BoneParams(Params):
    """Bone-length consistency within a frame (beyond the paper).

    Each bone's length in a frame is compared with the sensor's robust (median) length of that
    bone; a deviation above ``max(rel_tol * median, abs_tol_m)`` marks the bone bad. A joint is
    rejected when at least ``min_bad_fraction`` (in (0, 1]) of its (valid-neighbour) bones are
    bad and at least one is; a leaf joint with one bad bone is blamed only when its parent's
    other bones are fine.
    """

    _section = "clean.bone"

    enabled: bool = True
    rel_tol: float = param(0.5, _POS)
    abs_tol_m: float = param(0.15, _NONNEG)
    min_bad_fraction: float = param(0.99, _UNIT)


@dataclass(frozen=True)
class LegSwapParams(Params):
    """Per-frame leg-swap correction (beyond the paper).

    Kinect swaps the leg labels for stretches of frames in side views. Per frame, the signed
    separation ``s = sum over leg pairs of (left - right) . lateral`` (metres) is computed, the
    lateral axis being the session's robust shoulder/hip axis (``region.lateral_axis``). A frame
    with ``s < -min_score_m`` is swapped; one with ``|s| <= min_score_m`` (ambiguous) takes the
    labelling that is more continuous with the previous frame. The legs are then relabelled
    (``joints.leg_mirror``) and ``Correction.LEG_SWAP`` is set.
    A whole-body mirrored skeleton (sensor behind the subject) has its shoulders mirrored too,
    so its score stays positive and it is left alone (align detects it).
    """

    _section = "clean.leg_swap"

    enabled: bool = True
    min_score_m: float = param(0.03, _NONNEG)


@dataclass(frozen=True)
class PhaseParams(Params):
    """Gait-phase template detector and confirmation (beyond the paper; ``phase.py``).

    Each joint relative to the pelvis is compared with its median path over the gait cycles
    (``bins`` phase bins, 4..200, interpolated). Rejection (reason PHASE): a sample the Kinect
    reported INFERRED whose distance from the path exceeds
    ``max(inferred_floor_m, median + inferred_k_mad * 1.4826 MAD)`` of that joint's distances;
    with ``tracked = true`` also a TRACKED one beyond ``max(floor_m, median + k_mad * ...)``
    (off by default, docs/clean.md). Distances in metres.
    Confirmation: a sample rejected by the paper's two K-means rules (SMALL_CLUSTER, SIGMA3),
    the velocity, bone-length or structure checks is reinstated when its phase residual is
    below ``confirm_m`` (0 = off): it lies on its joint's usual path at that phase. Region,
    tracking-state and unusable decisions are never reversed. (The paper configuration has
    the whole phase step off, so its Algorithm 1 stays as published.)
    ``iterations``: template passes (each rebuilt without the previous pass's rejects).
    ``min_cycles``: fewer complete gait cycles than this and nothing is judged or confirmed.

    Mirrored-twin templates (``mirror``, ``phase.mirror_template``): the template is built from
    TRACKED samples only (self-occlusion recurs at the same phases every stride, so a template
    of every sample learns the drift); a phase bin where fewer than ``coverage`` (in (0, 1]) of
    the frames have a TRACKED sample of the joint takes the joint's twin half a stride later,
    mirrored by the body's sagittal reflection fitted in the sensor frame. The mirror of a joint
    is used when it agrees with the joint's own template within ``mirror_max_gap_m`` (median)
    over at least ``mirror_min_pairs`` frames where both are known; a joint with fewer such
    frames (hidden wherever its twin is seen) only where the twin is seen in
    ``mirror_solo_coverage`` of the strides (> 1: never). An INFERRED sample judged against a
    mirrored twin is rejected beyond ``mirror_floor_m`` (a TRACKED one there is never judged,
    even with ``tracked``). ``toward_cos`` (in [-1, 1]): an INFERRED sample is rejected only if
    its residual points towards the sensor (horizontal cosine >= this; -1 = any direction, the
    default; docs/clean.md). ``mirror = false`` is the detector of the first version.
    """

    _section = "clean.phase"

    enabled: bool = True
    bins: int = param(40, Interval(int, 4, 200))
    tracked: bool = False
    floor_m: float = param(0.12, _POS)
    k_mad: float = param(4.0, _POS)
    inferred_floor_m: float = param(0.10, _POS)
    inferred_k_mad: float = param(2.0, _POS)
    confirm_m: float = param(0.10, _NONNEG)
    iterations: int = param(1, Interval(int, 1, None))
    min_cycles: int = param(4, Interval(int, 1, None))
    mirror: bool = True
    coverage: float = param(0.5, _UNIT)
    mirror_floor_m: float = param(0.12, _POS)
    mirror_min_pairs: int = param(30, Interval(int, 0, None))
    mirror_max_gap_m: float = param(0.08, _POS)
    mirror_solo_coverage: float = param(0.9, _POS)
    toward_cos: float = param(-1.0, Interval(float, -1, 1))


@dataclass(frozen=True)
class CrossViewParams(Params):
    """The cross-view pass (``crossview.py``, beyond the paper): after a first clean -> align,
    a joint-frame farther from the other sensors' consensus than ``max_dev_m`` (TRACKED) or
    ``max_dev_inferred_m`` (INFERRED: the Kinect's own guess, a priori likelier to be a hidden
    joint's drift) -> CROSS_VIEW. Distances in metres; how the defaults were chosen:
    docs/clean.md, "Cross-view pass".

    ``enabled``: whether the pipeline runs the second pass (clean -> align -> clean
    --cross-view -> align -> fuse); off in the paper configuration. ``k_scale``: > 0 raises a
    threshold to ``k_scale`` x the sensor-joint's median deviation (0: off). ``min_others``
    (>= 2): other sensors that must have the joint and agree for a consensus (a consensus of
    one is no consensus; with 3, the default, the median of two others is their midpoint and
    cannot out-vote an error in one of them). ``min_frames``: frames compared before a
    sensor-joint is judged at all. ``max_gap_s`` (in (0, 2] s): the others are interpolated
    over gaps up to this long (align's rule). ``rounds``: repeat, leaving the previous round's
    calls out of the consensus. ``subtract_offset``: remove each sensor-joint's median offset
    from the consensus first (off: the offset is part of the sensor's error). ``leg_swaps``:
    compare frames with the legs relabelled where that fits the consensus clearly better
    (align's rule and thresholds, ``FacingParams``).
    ``consensus``: ``"median"`` of the others, or ``"weighted"``: the inverse-variance mean
    (each other's variance = its median deviation from the median, squared) of the others
    within ``max(gate_m, gate_k * its scale)`` of their median. ``se_k``: > 0 raises each
    sample's threshold by ``se_k`` x the standard error of its consensus (per axis, from the
    weights of the others that formed it, combined with ``se_cal_m`` for the calibration;
    weighted consensus only); 0: off.

    Where exactly two others have the joint (``two_others = "evidence"``; ``"small_rigs"``,
    the default: only in sessions with no more than ``min_others`` sensors, i.e. 3-sensor rigs;
    ``"off"``: not judged there unless ``min_others`` is 2, then their midpoint), the decision
    uses evidence beyond their midpoint (``crossview.py``, "Two others"): the two agree within
    ``agree_m`` (their mean is the consensus); else the judged sample agrees with one of them
    (a 2-of-3 majority: kept); else the agreed track of the surrounding ``window_frames``
    frames (temporal continuity), the tracking states, the subject's session bone lengths (a
    difference of ``bone_margin_m`` decides) and each sensor's share of agreeing frames over
    +- ``window_frames`` (a difference of ``window_margin``, in [0, 1], decides), in that order.
    """

    _section = "clean.cross_view"

    enabled: bool = True
    max_dev_m: float = param(0.15, _POS)
    max_dev_inferred_m: float = param(0.115, _POS)
    k_scale: float = param(0.0, _NONNEG)
    min_others: int = param(3, Interval(int, 2, None))
    min_frames: int = param(30, Interval(int, 1, None))
    max_gap_s: float = param(0.1, Interval(float, 0, 2.0, closed="right"))
    rounds: int = param(2, Interval(int, 1, None))
    subtract_offset: bool = False
    leg_swaps: bool = True
    consensus: str = param("weighted", OneOf("median", "weighted"))
    gate_m: float = param(0.10, _NONNEG)
    gate_k: float = param(3.0, _POS)
    se_k: float = param(0.0, _NONNEG)
    se_cal_m: float = param(0.0075, _NONNEG)
    two_others: str = param("small_rigs", OneOf("evidence", "small_rigs", "off"))
    agree_m: float = param(0.10, _POS)
    window_frames: int = param(15, Interval(int, 1, None))
    bone_margin_m: float = param(0.02, _NONNEG)
    window_margin: float = param(0.25, Interval(float, 0, 1))


@dataclass(frozen=True)
class CleanParams(Params):
    """All clean-stage parameters.

    ``unusable_fraction`` (in (0, 1]): the paper's Table I rule: a joint of a sensor with more
    than this fraction of its reported samples rejected is unusable (all frames invalid, reason
    UNUSABLE_JOINT). ``min_points``: a joint with fewer reported samples than this (or fewer
    than K) is unusable too. ``chunk_s``: seconds of log time per chunk (0 = the whole session
    at once); a longer session is cleaned chunk by chunk with bounded memory
    (``kinlog.stages.clean.chunked``: what is fitted per chunk, what over the session).
    """

    _section = "clean"

    subject: SubjectParams = param(factory=SubjectParams)
    region: RegionParams = param(factory=RegionParams)
    kmeans: KMeansParams = param(factory=KMeansParams)
    tracking: TrackingParams = param(factory=TrackingParams)
    velocity: VelocityParams = param(factory=VelocityParams)
    bone: BoneParams = param(factory=BoneParams)
    leg_swap: LegSwapParams = param(factory=LegSwapParams)
    phase: PhaseParams = param(factory=PhaseParams)
    cross_view: CrossViewParams = param(factory=CrossViewParams)
    unusable_fraction: float = param(1.0 / 3.0, _UNIT)
    unusable: bool = True
    min_points: int = param(10, Interval(int, 1, None))
    chunk_s: float = param(120.0, Interval(float, 0, None))

    @classmethod
    def presets(cls) -> dict[str, Callable[[], CleanParams]]:
        """The clean presets: default, paper, passthrough (the one table; see the module doc)."""
        return {"default": cls, "paper": cls.paper, "passthrough": cls.passthrough}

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
        """Subject selection only: nothing is rejected except what the sensor did not give (the
        paper preset with its region, K-means and Table I steps off too)."""
        return dataclasses.replace(CleanParams.paper(), region=RegionParams(enabled=False, structure=False),
                                   kmeans=KMeansParams(enabled=False), unusable=False)
