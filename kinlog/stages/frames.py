"""The lab frame, found from the data: floor at y = 0, y up, x along the walking direction.

``lab_frame`` takes a skeleton series in any frame (the reference sensor's, usually) and
returns the rigid transform into a lab frame in the convention of OpenSim and gait tools:
right-handed, **y up** (the normal of the floor plane), **x forward** (the walking
direction), **z to the subject's right**, origin on the floor below the pelvis's mean place.

How (pure numpy, no files):

1. A first "up" is the mean direction from the feet to the pelvis (the body is upright).
2. Stance samples of each ankle: its (smoothed) height along "up" within ``stance_band_m`` of
   its own low (10th percentile) and its height changing by less than ``stance_vspeed_m`` per
   frame. The floor's orientation is the total-least-squares plane through the stance samples
   of both ankles (they span the walking direction and the step width; the ankle's stance path
   is flatter than the foot joint's, which rolls with the foot); repeated ``iterations`` times
   with heights from the last plane. Feet standing still give two spots, no plane: "up" is then
   the feet-to-pelvis direction made orthogonal to the line between them. A plane more than
   ``max_body_tilt_deg`` from the feet-to-pelvis direction is refused.
3. The floor's level (y = 0) is the median height of the stance Foot joints (Kinect's foot
   joint sits over the metatarsals, a few cm above the real floor: 3.5-5 cm in kinlog's
   simulator; no foot height is guessed).
4. Walking direction: the stance foot moves backwards relative to the pelvis's mean travel both
   overground (the foot stands, the pelvis moves on) and on a treadmill (the belt carries the
   foot back, the pelvis stays): x is minus the length-weighted mean slope of line fits through
   each stance run of the ankles, projected on the floor. With no consistent motion (standing
   still) x is the facing direction from the hips (``method = "facing"``).
5. Origin: the pelvis's mean position, projected onto the floor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from kinlog.errors import StageError
from kinlog.joints import ROLES, JointSet, role
from kinlog.params import Interval, Params, param

_POS = Interval(float, 0, None, closed="neither", finite=True)


@dataclass(frozen=True)
class LabFrameParams(Params):
    """Stance selection for :func:`lab_frame`.

    Attributes:
        stance_band_m: a foot sample is stance when it is at most this far above the foot's
            own 10th-percentile height (m).
        stance_vspeed_m: ... and its height changes by less than this per frame (m/frame;
            0.01 m/frame = 0.3 m/s at 30 Hz).
        iterations: plane refits (stance re-selected against the last plane).
        min_stance: fewer stance samples than this (both feet) raise StageError.
        smooth_frames: heights are smoothed over this many frames before the stance tests.
        min_run: stance runs shorter than this (frames) give no velocity.
        min_spread_m: stance samples spread less than this (RMS, m) in a second direction do
            not define a plane (standing still); up is then the feet-to-pelvis direction made
            orthogonal to the line between the feet.
        max_body_tilt_deg: a floor normal farther than this from the feet-to-pelvis direction
            raises StageError (the data is not a person standing or walking on a floor).

    Declared constraints (InvalidParameter naming ``lab_frame.<field>``): the thresholds > 0,
    ``min_spread_m`` >= 0, ``iterations`` and ``smooth_frames`` >= 1, ``min_run`` >= 2 (a line
    through a run needs two frames), ``min_stance`` >= 3 (a plane needs three points),
    ``max_body_tilt_deg`` in (0, 90] (the normal is oriented along the body, so the tilt is at most 90).
    """

    _section = "lab_frame"

    stance_band_m: float = param(0.03, _POS)
    stance_vspeed_m: float = param(0.01, _POS)
    iterations: int = param(3, Interval(int, 1, None))
    min_stance: int = param(20, Interval(int, 3, None))  # a plane needs three points
    smooth_frames: int = param(5, Interval(int, 1, None))
    min_run: int = param(4, Interval(int, 2, None))  # a line through a run needs two frames
    min_spread_m: float = param(0.02, Interval(float, 0, None, finite=True))
    max_body_tilt_deg: float = param(30.0, Interval(float, 0, 90, closed="right"))


# the ankles give the floor's orientation (their stance path is flatter than the foot joint's,
# which rolls with the foot), the foot joints its level
_PLANE_ROLES = ("ankle_l", "ankle_r")
_FLOOR_ROLES = ("foot_l", "foot_r")


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _smooth(h: np.ndarray, ok: np.ndarray, k: int) -> np.ndarray:
    """Centred moving mean of ``h`` over ``k`` frames, using valid samples only (NaN where none)."""
    w = np.ones(k)
    num = np.convolve(np.where(ok, h, 0.0), w, mode="same")
    den = np.convolve(ok.astype(float), w, mode="same")
    return np.where(den > 0, num / np.maximum(den, 1.0), np.nan)


def _stance(p: np.ndarray, ok: np.ndarray, up: np.ndarray, d0: float, prm: LabFrameParams) -> np.ndarray:
    """bool (n,): stance samples of one foot (positions p (n, 3), valid ok (n,))."""
    if ok.sum() < 3:
        return np.zeros_like(ok)
    h = _smooth(np.where(ok, p @ up - d0, 0.0), ok, prm.smooth_frames)
    low = np.nanpercentile(np.where(ok, h, np.nan), 10)
    dh = np.full(h.shape, np.inf)
    both = ok[1:] & ok[:-1]
    step = np.abs(np.diff(h))
    # a sample is still if the step into it or out of it is small
    dh[1:] = np.where(both, step, np.inf)
    dh[:-1] = np.minimum(dh[:-1], np.where(both, step, np.inf))
    return ok & (h <= low + prm.stance_band_m) & (dh < prm.stance_vspeed_m)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the runs of True in a bool (n,) array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _stance_velocity(p: np.ndarray, stance: np.ndarray, min_run: int) -> tuple[np.ndarray, np.ndarray]:
    """(slopes (k, 3) m/frame, run lengths (k,)) of least-squares lines through each stance run."""
    slopes, lens = [], []
    for a, b in _runs(stance):
        if b - a < min_run:
            continue
        t = np.arange(b - a, dtype=float)
        t -= t.mean()
        slopes.append((t[:, None] * (p[a:b] - p[a:b].mean(axis=0))).sum(axis=0) / (t @ t))
        lens.append(b - a)
    return np.array(slopes).reshape(-1, 3), np.array(lens, dtype=float)


def _plane(pts: np.ndarray, up: np.ndarray, min_spread_m: float) -> tuple[np.ndarray, float, float, bool]:
    """(unit normal oriented along ``up``, offset d with n.x = d, RMS residual m, degenerate) of
    points (k, 3). When the points do not spread ``min_spread_m`` (RMS) in two directions (feet
    standing still: two spots), the normal is ``up`` made orthogonal to their one direction."""
    c = pts.mean(axis=0)
    _, s, vt = np.linalg.svd(pts - c, full_matrices=False)
    degenerate = s[1] / np.sqrt(len(pts)) < min_spread_m
    n = _unit(up - (up @ vt[0]) * vt[0]) if degenerate else vt[-1]
    if n @ up < 0:
        n = -n
    return n, float(n @ c), float(np.sqrt(np.mean(((pts - c) @ n) ** 2))), bool(degenerate)


def _flat(v: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``v`` (3,) or (k, 3) with its component along the unit ``up`` removed (onto the floor)."""
    return v - np.outer(v @ up, up) if v.ndim == 2 else v - (v @ up) * up


def _first_up(pos: np.ndarray, ok: np.ndarray, feet: list[int], pel: int) -> np.ndarray:
    """Step 1: unit (3,) mean direction from the ankles to the pelvis (input frame).

    Raises StageError when no frame has both the pelvis and a foot.
    """
    d = [pos[:, pel] - pos[:, f] for f in feet]
    m = [ok[:, pel] & ok[:, f] for f in feet]
    rel = np.concatenate([d[k][m[k]] for k in range(2)])
    if rel.shape[0] == 0:
        raise StageError("lab frame: no frame has both the pelvis and a foot")
    return _unit(rel.mean(axis=0))


def _floor_plane(pos: np.ndarray, ok: np.ndarray, feet: list[int], up0: np.ndarray, prm: LabFrameParams
                 ) -> tuple[np.ndarray, float, float, bool, list[np.ndarray]]:
    """Step 2: the ankles' stance plane, refitted ``prm.iterations`` times.

    Returns (unit normal (3,) oriented along ``up0``, offset d (m, ``n . x = d``), RMS residual
    (m), degenerate (feet standing still), stance bool (n,) per ankle).
    Raises StageError with fewer than ``prm.min_stance`` stance samples, or when the plane's
    normal is more than ``prm.max_body_tilt_deg`` from ``up0``.
    """
    up = up0
    d0 = 0.0
    for _ in range(max(1, prm.iterations)):
        stance = [_stance(pos[:, f], ok[:, f], up, d0, prm) for f in feet]
        pts = np.concatenate([pos[stance[k], feet[k]] for k in range(2)])
        if pts.shape[0] < prm.min_stance:
            msg = (f"lab frame: only {pts.shape[0]} stance samples of the feet (need {prm.min_stance}); "
                   "is the subject walking or standing in view?")
            raise StageError(msg)
        up, d0, rms, degenerate = _plane(pts, up, prm.min_spread_m)
    tilt = float(np.degrees(np.arccos(np.clip(up @ up0, -1.0, 1.0))))
    if tilt > prm.max_body_tilt_deg:
        msg = (f"lab frame: the feet's stance samples do not lie on a floor under the body (plane normal "
               f"{tilt:.0f} deg from the feet-to-pelvis direction, at most {prm.max_body_tilt_deg:g}); not a walk?")
        raise StageError(msg)
    return up, d0, rms, degenerate, stance


@dataclass(frozen=True, eq=False)
class _FootMotion:
    """Step 4's evidence: the stance feet's velocity relative to the pelvis's mean travel.

    Attributes:
        mean: float64 (3,) m/frame, the run-length-weighted mean stance-run slope (input frame).
        speed: |mean| (m/frame); consistency: |mean| / mean |slope| (1 = all one way).
        runs: the number of stance runs that gave a slope.
    """

    mean: np.ndarray
    speed: float
    consistency: float
    runs: int


def _foot_motion(pos: np.ndarray, ok: np.ndarray, feet: list[int], stance: list[np.ndarray], pel: int,
                 min_run: int) -> _FootMotion:
    """The stance ankles' mean motion relative to the pelvis's mean travel (see ``_FootMotion``)."""
    pidx = np.flatnonzero(ok[:, pel])
    travel = ((pos[pidx[-1], pel] - pos[pidx[0], pel]) / max(1, pidx[-1] - pidx[0])) if pidx.size > 1 else np.zeros(3)
    slopes, lens = [], []
    for k, f in enumerate(feet):
        sl, ln = _stance_velocity(pos[:, f], stance[k], min_run)
        slopes.append(sl - travel)
        lens.append(ln)
    v, w = np.concatenate(slopes), np.concatenate(lens)
    vm = (v * w[:, None]).sum(axis=0) / w.sum() if w.size else np.zeros(3)
    speed = float(np.linalg.norm(vm))
    consistency = speed / float((np.linalg.norm(v, axis=1) * w).sum() / w.sum()) if w.size else 0.0
    return _FootMotion(vm, speed, consistency, int(w.size))


def _forward(pos: np.ndarray, ok: np.ndarray, hips: tuple[int, int], up: np.ndarray, motion: _FootMotion
             ) -> tuple[np.ndarray, str]:
    """Step 4: (unit x (3,) on the floor, input frame; "walking" or "facing"): minus the stance
    feet's motion when consistent, else the facing direction from the hips.

    Raises StageError when neither gives a direction.
    """
    hm = ok[:, hips[0]] & ok[:, hips[1]]
    right = _flat((pos[hm, hips[1]] - pos[hm, hips[0]]).mean(axis=0), up) if hm.any() else np.zeros(3)
    if motion.runs >= 2 and motion.consistency > 0.3 and motion.speed > 1e-3:
        return _unit(_flat(-motion.mean, up)), "walking"
    if np.linalg.norm(right) > 0:
        return _unit(np.cross(up, _unit(right))), "facing"  # x = y cross z, z = the subject's right
    raise StageError("lab frame: neither walking motion nor both hips to find the forward direction")


def lab_frame(positions: np.ndarray, valid: np.ndarray, joint_set: JointSet,
              params: LabFrameParams | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """The transform from the series' frame to the lab frame, and how it was found.

    Args:
        positions: float64 (n_frames, n_joints, 3), metres, in any frame (NaN where invalid);
            frames should be evenly spaced in time (velocities are per frame).
        valid: bool (n_frames, n_joints).
        joint_set: names the feet, hips and pelvis (``kinlog.joints.ROLES``).

    Returns:
        (T, diagnostics): T float64 (4, 4) with ``x_lab = T[:3, :3] @ x + T[:3, 3]`` (a proper
        rotation: det +1); diagnostics: ``method`` ("walking" or "facing"), ``stance_samples``
        (per ankle and foot joint), ``floor_rms_m`` (RMS distance of the ankles' stance samples
        from their plane), ``floor_from`` ("stance plane" or "feet line and body axis"),
        ``ankle_height_m`` (the ankles' stance plane above the floor level),
        ``up_tilt_deg`` (angle between the lab's y and the input frame's +y),
        ``walk_speed_m_per_frame`` (mean stance-foot speed relative to the pelvis),
        ``direction_consistency`` (|mean| / mean |.| of those velocities, 1 = all one way),
        ``treadmill`` (the pelvis travels less than a fifth of that speed), ``pelvis_height_m``.

    Raises StageError when the joint set has no feet/pelvis roles, no frame has the pelvis and a
    foot, there are too few stance samples to fit a floor (fewer than ``params.min_stance``),
    the floor is not under the body, or neither walking nor the hips give a forward direction.
    """
    prm = params or LabFrameParams()
    if joint_set.name not in ROLES:
        raise StageError(f"lab frame: joint set {joint_set.name!r} has no named feet and pelvis")
    pos = np.asarray(positions, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool) & np.isfinite(pos).all(axis=2)
    feet = [role(joint_set, r) for r in _PLANE_ROLES]
    toes = [role(joint_set, r) for r in _FLOOR_ROLES]
    pel = role(joint_set, "pelvis")
    hips = (role(joint_set, "hip_l"), role(joint_set, "hip_r"))

    # 1.-2. first up: feet -> pelvis; the floor plane from the stance samples, iterated
    up, d0, rms, degenerate, stance = _floor_plane(pos, ok, feet, _first_up(pos, ok, feet, pel), prm)
    # 3. the floor's level: the foot joints' stance heights along the plane's normal
    toe_st = [_stance(pos[:, f], ok[:, f], up, 0.0, prm) for f in toes]
    toe_h = np.concatenate([pos[toe_st[k], f] @ up for k, f in enumerate(toes)])
    d_floor = float(np.median(toe_h)) if toe_h.size >= prm.min_stance else d0
    ankle_height = d0 - d_floor
    d0 = d_floor
    # 4. walking direction: the stance foot moves backwards relative to the pelvis's mean travel
    motion = _foot_motion(pos, ok, feet, stance, pel, prm.min_run)
    x, method = _forward(pos, ok, hips, up, motion)
    # 5. origin: the pelvis's mean position, on the floor
    z = np.cross(x, up)
    R = np.stack([x, up, z])  # rows: the lab axes in the input frame
    pm = ok[:, pel]
    pelvis = pos[pm, pel].mean(axis=0)
    origin = pelvis - (pelvis @ up - d0) * up
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ origin
    pel_path = pos[pm, pel]
    pel_speed = float(np.linalg.norm(_flat(np.diff(pel_path, axis=0), up).mean(axis=0))) if len(pel_path) > 1 else 0.0
    diag: dict[str, Any] = {
        "method": method,
        "stance_samples": {joint_set.joints[f]: int(stance[k].sum()) for k, f in enumerate(feet)}
        | {joint_set.joints[f]: int(toe_st[k].sum()) for k, f in enumerate(toes)},
        "ankle_height_m": float(ankle_height),
        "floor_rms_m": rms,
        "floor_from": "feet line and body axis" if degenerate else "stance plane",
        "up_tilt_deg": float(np.degrees(np.arccos(np.clip(up[1], -1.0, 1.0)))),
        "walk_speed_m_per_frame": motion.speed,
        "direction_consistency": float(motion.consistency),
        "treadmill": bool(pel_speed < 0.2 * motion.speed) if method == "walking" else False,
        "pelvis_height_m": float(pelvis @ up - d0),
    }
    return T, diag


def apply(T: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Points (..., 3) through the 4x4 rigid transform ``T``; NaN stays NaN."""
    return positions @ T[:3, :3].T + T[:3, 3]
