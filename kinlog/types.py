"""Shared immutable array types: the one array convention of kinlog.

Conventions (written once, used everywhere):
- positions: ``float64`` of shape ``(n_frames, n_joints, 3)``, metres, in the frame named by
  ``frame`` (a sensor name such as ``"kinect3"``, or ``"world"`` for simulator truth);
  Kinect camera convention: camera at the origin, x left (from the camera's view, the
  SDK's +x), y up, z forward.
- timestamps: ``int64`` nanoseconds from the recording (host clock of the capturing PC, or
  the reference sensor's clock after align), never the wall clock of processing.
- missing: NaN in positions plus ``valid == False``. (0, 0, 0) is a real place.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum, IntFlag
from typing import Any

import numpy as np

from kinlog.joints import KINECT_V2, JointSet


class TrackingState(IntEnum):
    """Kinect per-joint tracking state (same codes as the SDK)."""

    NOT_TRACKED = 0
    INFERRED = 1
    TRACKED = 2


class Reason(IntEnum):
    """Why a joint-frame has no value (0 = it has one). Stored as uint8."""

    OK = 0
    MISSING = 1  # the sensor gave nothing: no body, dropped frame, not tracked
    REGION = 2  # outside the joint's constrained space (paper, Alg. 1 step 2)
    SMALL_CLUSTER = 3  # K-means cluster with n_i <= N/(3K) (paper, Alg. 1 step 4)
    SIGMA3 = 4  # farther than mu + 3 sigma from its cluster centre (Pauta criterion)
    TRACKING_STATE = 5  # Kinect said inferred / not tracked (beyond the paper)
    VELOCITY = 6  # single-frame spike beyond a speed limit (beyond the paper)
    BONE_LENGTH = 7  # bone length inconsistent within the frame (beyond the paper)
    UNUSABLE_JOINT = 8  # > 1/3 of this sensor's samples of this joint were outliers (Table I '\')
    CROSS_VIEW = 9  # disagrees with the other sensors' consensus (clean's cross-view pass; fuse; beyond the paper)
    GAP = 10  # align: a gap longer than the interpolation bound on the reference timeline
    STRUCTURE = 11  # body-structure constraint (left-leg joint on the right of the spine, ...)
    PHASE = 12  # off the joint's gait-phase template relative to the pelvis (clean, beyond the paper)


class Correction(IntFlag):
    """Per-frame corrections applied to a body (uint8 bit flags)."""

    NONE = 0
    MIRRORED = 1  # whole-body left/right relabelled (sensor sees the subject from behind)
    LEG_SWAP = 2  # legs relabelled in this frame
    ARM_SWAP = 4  # arms relabelled in this frame
    INTERPOLATED = 8  # this frame was resampled between two measured frames


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class RawBodies:
    """Everything one sensor reported: several bodies per frame, padded.

    Attributes:
        sensor: sensor name (``"kinect1"``); topics are ``/kinect/<sensor>/...``.
        t_ns: int64 (n_frames,), host timestamps (capturing PC clock), ns.
        device_t_ns: int64 (n_frames,), the sensor's own device timestamps, ns.
        body_count: int16 (n_frames,), bodies present in each frame (0 = lost body).
        body_id: uint64 (n_frames, max_bodies), tracking id per body slot (0 in empty slots).
        positions: float64 (n_frames, max_bodies, n_joints, 3), metres, sensor frame; NaN in
            empty slots and for joints the sensor did not give.
        state: uint8 (n_frames, max_bodies, n_joints), TrackingState codes.
        joint_set: the recording's joint set.
    """

    sensor: str
    t_ns: np.ndarray
    device_t_ns: np.ndarray
    body_count: np.ndarray
    body_id: np.ndarray
    positions: np.ndarray
    state: np.ndarray
    joint_set: JointSet = KINECT_V2

    @property
    def n_frames(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def max_bodies(self) -> int:
        return int(self.body_id.shape[1]) if self.body_id.ndim == 2 else 0


FRAME_FIELDS = ("t_ns", "positions", "valid", "reason", "state", "correction", "body_id")  # Skeletons' per-frame arrays


@dataclass(frozen=True, eq=False)
class Skeletons:
    """One body per frame from one source (a sensor's subject, or the fused result).

    Attributes:
        sensor: source name (a sensor name, or ``"fused"``).
        t_ns: int64 (n_frames,), timestamps, ns (see module doc for which clock).
        positions: float64 (n_frames, n_joints, 3), metres, in ``frame``; NaN where invalid.
        valid: bool (n_frames, n_joints).
        reason: uint8 (n_frames, n_joints), Reason codes (OK where valid).
        state: uint8 (n_frames, n_joints), TrackingState as the sensor reported it.
        correction: uint8 (n_frames,), Correction flags.
        body_id: uint64 (n_frames,), the tracking id the body had in the raw data (0 if none).
        frame: coordinate frame name.
        joint_set: joint set of ``positions``.
    """

    sensor: str
    t_ns: np.ndarray
    positions: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    state: np.ndarray
    correction: np.ndarray
    body_id: np.ndarray
    frame: str
    joint_set: JointSet = KINECT_V2

    @property
    def n_frames(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self.positions.shape[1])

    def with_(self, **changes: Any) -> Skeletons:
        """A copy with some fields replaced (``dataclasses.replace``)."""
        return replace(self, **changes)

    def take(self, rows: Any) -> Skeletons:
        """The frames ``rows`` (a slice: views, no copy; an index array; a bool mask (n_frames,))."""
        cut: dict[str, Any] = {k: getattr(self, k)[rows] for k in FRAME_FIELDS}
        return replace(self, **cut)

    @staticmethod
    def concat(parts: Sequence[Skeletons], like: Skeletons | None = None) -> Skeletons:
        """The frames of ``parts`` (one source, in time order) as one series. Parts without
        frames are skipped (an empty series may lack the joint axes); when none is left, ``like``
        (default: the first part) with no frames."""
        full = [p for p in parts if p.n_frames]
        if not full:
            return (like if like is not None else parts[0]).take(slice(0, 0))
        joined: dict[str, Any] = {k: np.concatenate([getattr(p, k) for p in full]) for k in FRAME_FIELDS}
        return replace(full[0], **joined)

    @staticmethod
    def from_positions(
        sensor: str,
        t_ns: np.ndarray,
        positions: np.ndarray,
        frame: str,
        joint_set: JointSet = KINECT_V2,
        state: np.ndarray | None = None,
    ) -> Skeletons:
        """Build a series from positions alone: valid where finite, reason MISSING elsewhere."""
        positions = np.asarray(positions, dtype=np.float64)
        n, j, _ = positions.shape
        valid = np.isfinite(positions).all(axis=2)
        pos = positions.copy()
        pos[~valid] = np.nan
        reason = np.where(valid, Reason.OK, Reason.MISSING).astype(np.uint8)
        if state is None:
            state = np.where(valid, TrackingState.TRACKED, TrackingState.NOT_TRACKED).astype(np.uint8)
        return Skeletons(
            sensor=sensor,
            t_ns=np.asarray(t_ns, dtype=np.int64),
            positions=pos,
            valid=valid,
            reason=reason,
            state=np.asarray(state, dtype=np.uint8),
            correction=np.zeros(n, dtype=np.uint8),
            body_id=np.zeros(n, dtype=np.uint64),
            frame=frame,
            joint_set=joint_set,
        )


@dataclass(frozen=True, eq=False)
class RigidTransform:
    """x_ref = R @ x_sensor + t. ``rotation`` float64 (3, 3), ``translation`` float64 (3,) in metres."""

    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points of shape (..., 3); NaN stays NaN."""
        return points @ self.rotation.T + self.translation

    def inverse(self) -> RigidTransform:
        rt = self.rotation.T
        return RigidTransform(rt, -rt @ self.translation)

    def compose(self, other: RigidTransform) -> RigidTransform:
        """self after other: x -> self(other(x))."""
        return RigidTransform(self.rotation @ other.rotation, self.rotation @ other.translation + self.translation)

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    @staticmethod
    def identity() -> RigidTransform:
        return RigidTransform(np.eye(3), np.zeros(3))


@dataclass(frozen=True, eq=False)
class Calibration:
    """One sensor's estimated place and clock relative to the reference sensor.

    Attributes:
        sensor, reference: sensor names.
        transform: sensor frame -> reference frame.
        rms_residual_m: float64 (n_joints,), RMS distance after alignment per joint (NaN if unused).
        method: how it was estimated (``"tls-irls"``, ``"file:<path>"``, ``"identity"``).
        clock_offset_ns: reference time = sensor host time - offset - drift * (t - t0); int.
        clock_drift: dimensionless (s/s), e.g. 5e-5 for 50 ppm.
        clock_offset_std_ns: standard error of the offset estimate.
        mirrored: whether the sensor's bodies were relabelled left/right for the whole recording.
        n_pairs: number of joint pairs used for the transform.
    """

    sensor: str
    reference: str
    transform: RigidTransform
    rms_residual_m: np.ndarray
    method: str
    clock_offset_ns: int = 0
    clock_drift: float = 0.0
    clock_offset_std_ns: float = float("nan")
    mirrored: bool = False
    n_pairs: int = 0
    extra: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class FusionWeights:
    """Per-frame weights and variance estimates of each sensor, per joint.

    Attributes:
        sensors: sensor names, the order of the second axis.
        t_ns: int64 (n_frames,).
        weights: float64 (n_frames, n_sensors, n_joints); 0 where a sensor was not used.
        variances: float64 (n_frames, n_sensors, n_joints), m^2; NaN where not estimated.
    """

    sensors: tuple[str, ...]
    t_ns: np.ndarray
    weights: np.ndarray
    variances: np.ndarray


@dataclass(frozen=True, eq=False)
class Truth:
    """Simulator ground truth.

    Attributes:
        t_ns: int64 (n_frames,), true time of each truth frame (the world clock), ns.
        world: float64 (n_frames, n_joints, 3), true joints in the world frame, metres.
        poses: sensor -> RigidTransform (sensor frame -> world frame).
        clock_offset_ns: sensor -> true host-clock offset at t=0 (host = true + offset + drift*t).
        clock_drift: sensor -> true drift (s/s).
        faults: sensor -> uint16 (n_sensor_frames, n_joints) Fault bit flags, aligned with that
            sensor's raw messages (same index as RawBodies frames).
        frame_faults: sensor -> uint16 (n_sensor_frames,) FrameFault bit flags.
        true_t_ns: sensor -> int64 (n_sensor_frames,), true world time of each raw frame.
        host_t_ns: sensor -> int64 (n_sensor_frames,), host timestamp of each raw frame (as in
            the raw channel), so labels join raw frames by timestamp.
    """

    t_ns: np.ndarray
    world: np.ndarray
    poses: dict[str, RigidTransform]
    clock_offset_ns: dict[str, int]
    clock_drift: dict[str, float]
    faults: dict[str, np.ndarray]
    frame_faults: dict[str, np.ndarray]
    true_t_ns: dict[str, np.ndarray]
    host_t_ns: dict[str, np.ndarray]
    joint_set: JointSet = KINECT_V2


class Fault(IntFlag):
    """Per-joint faults injected by the simulator (uint16 bit flags in /truth)."""

    NONE = 0
    OCCLUDED_DRIFT = 1  # hidden joint inferred, drifted towards the visible side
    OCCLUDED_SNAP = 2  # hidden joint snapped onto the other limb
    SPIKE = 4  # sporadic gross error
    LEG_SWAP = 8  # legs labelled the other way round in this frame
    MIRRORED = 16  # whole body mirrored (sensor behind the subject)
    NOT_TRACKED = 32  # joint not given at all
    SECOND_PERSON = 64  # this body slot is a second person (frame-level use)
    # reported > gross threshold (10 cm) from the true place of the joint it is labelled as,
    # after undoing LEG_SWAP / MIRRORED relabelling; the simulator sets it on every SPIKE and
    # OCCLUDED_SNAP joint-frame and on drifts/noise that exceed the threshold
    GROSS = 128

    @classmethod
    def gross(cls) -> Fault:
        """Faults a cleaner is expected to reject (the gross outliers).

        With simulator labels ``faults & gross()`` is non-zero exactly where GROSS is set
        (SPIKE and OCCLUDED_SNAP always come with GROSS).
        """
        return cls.OCCLUDED_SNAP | cls.SPIKE | cls.GROSS


class FrameFault(IntFlag):
    """Per-frame faults injected by the simulator."""

    NONE = 0
    BODY_LOST = 1  # frame present, subject body missing
    SECOND_PERSON = 2  # another body present
    DROPPED_BEFORE = 4  # one or more frames were dropped just before this one


def readonly(*arrays: np.ndarray) -> None:
    """Mark arrays read-only (stages must not mutate their inputs)."""
    for a in arrays:
        _ro(a)


@dataclass(frozen=True, eq=False)
class SensorInfo:
    """What an adapter knows about a sensor (``/kinect/<sensor>/info``).

    ``known_pose`` is sensor frame -> world frame when known (simulator, prior calibration).
    """

    sensor: str
    model: str = "kinect_v2"
    serial: str = ""
    nominal_rate_hz: float = 30.0
    joint_set: JointSet = KINECT_V2
    known_pose: RigidTransform | None = None
    source: str = ""


@dataclass(frozen=True, eq=False)
class Reference:
    """External ground truth (marker-based motion capture) mapped onto a kinlog joint set.

    ``/reference/body`` and ``/reference/info`` (``kinlog import trc|c3d``). The reference
    keeps its own clock and frame; the report finds the offset and transform to the fused
    skeleton.

    Attributes:
        t_ns: int64 (n_frames,), the file's own time of each frame, ns (not any sensor's clock).
        positions: float64 (n_frames, n_joints, 3), metres, in ``frame``; NaN where invalid.
        valid: bool (n_frames, n_joints); False for joints the file has no marker for.
        joint_set: the kinlog joint set the markers were mapped onto (joint-set order).
        frame: the file's coordinate frame (``"mocap"``, or ``"lab"``/a sensor for kinlog's exports).
        rate_hz: the file's sampling rate, Hz.
        units: the file's length unit (``"mm"``, ``"m"``); ``positions`` are always metres.
        source: the imported file's name; ``format``: ``"trc"`` or ``"c3d"``.
        mapped_from: per joint, the file marker(s) it came from (``"A+B"`` = their mean, ``""`` none).
        file_markers: every marker label of the file, in file order.
        file_metadata: further header values of the file (kinlog's own exports: frame, transform).
    """

    t_ns: np.ndarray
    positions: np.ndarray
    valid: np.ndarray
    joint_set: JointSet = KINECT_V2
    frame: str = "mocap"
    rate_hz: float = float("nan")
    units: str = "m"
    source: str = ""
    format: str = ""
    mapped_from: tuple[str, ...] = ()
    file_markers: tuple[str, ...] = ()
    file_metadata: dict[str, str] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.joint_set.joints

    def as_skeletons(self) -> Skeletons:
        """The reference as a Skeletons series (sensor ``"reference"``, frame ``self.frame``)."""
        sk = Skeletons.from_positions("reference", self.t_ns, np.where(self.valid[..., None], self.positions, np.nan),
                                      self.frame, self.joint_set)
        return sk
