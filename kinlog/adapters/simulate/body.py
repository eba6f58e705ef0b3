"""The simulated subject: an anthropometric 25-joint Kinect v2 skeleton walking on a treadmill.

Bone lengths are fixed fractions of body height (Winter, *Biomechanics and Motor Control of
Human Movement*, 4th ed. 2009, Fig. 4.1, which follows Drillis & Contini 1966), adapted where
the Kinect v2 joint definitions differ from anatomical landmarks (Kinect's hip joints sit
closer together than the trochanters, its shoulder joints inside the acromia; estimates).

Gait: sagittal hip, knee and ankle angles over the gait cycle from periodic cubic splines
through normative curves (approximately digitised from Winter 1991 / Perry 1992 for adults
at natural cadence; a few degrees of uncertainty), plus hip ab/adduction, pelvis rotation
and obliquity, mediolateral sway, counter-rotating thorax and arm swing opposite the legs;
optionally stride-to-stride variability of foot placement and knee range (``SubjectConfig``).
The hip-flexion amplitude is scaled so that during foot-flat (10-45 % of the cycle) the
stance foot moves backwards at the belt speed, and the pelvis height is set each instant so
that the lowest point of either foot (heel or toe) touches the belt: vertical excursion of
the pelvis then follows from the leg geometry (about 3-4 cm peak to peak, twice per stride).

Body-local frame: x forward, y up, z to the subject's right (the world frame when the
subject faces +x). All functions are vectorised over time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from kinlog.adapters.simulate.config import SubjectConfig
from kinlog.joints import KINECT_V2

J = {n: i for i, n in enumerate(KINECT_V2.joints)}
N_JOINTS = len(KINECT_V2)

# Segment proportions (fraction of height). Winter 2009 Fig. 4.1: thigh 0.245, shank 0.246,
# ankle height 0.039, foot length 0.152, upper arm 0.186, forearm 0.146, hand 0.108,
# shoulder height 0.818, chin/neck 0.870, eye 0.936, hip (trochanter) 0.530.
PROPORTIONS: dict[str, float] = {
    "thigh": 0.245,
    "shank": 0.246,
    "ankle_height": 0.039,
    "foot_forward": 0.060,  # ankle -> Kinect FootX joint (mid-foot/metatarsals), forward
    "foot_down": 0.024,  # ... and down: the Foot joint sits ~0.015 H above the sole
    "heel_back": 0.025,  # ankle -> heel, backward (contact point only, not a joint)
    "toe_forward": 0.110,  # ankle -> toe tip (contact point only)
    "hip_half_width": 0.0475,  # Kinect HipLeft/Right ~ 0.17 m apart for 1.75 m (estimate)
    "hip_below_base": 0.020,  # Kinect hips sit slightly below SpineBase (estimate)
    "base_to_mid": 0.155,
    "mid_to_shoulder": 0.120,
    "shoulder_to_neck": 0.045,
    "neck_to_head": 0.065,
    "shoulder_half_width": 0.100,  # Kinect shoulder joints ~ 0.35 m apart (estimate)
    "shoulder_drop": 0.010,
    "upper_arm": 0.186,
    "forearm": 0.146,
    "wrist_to_hand": 0.040,
    "hand_to_tip": 0.050,
    "wrist_to_thumb": 0.035,
}

# Normative sagittal angles, degrees, at % of the gait cycle from heel strike (0 = 100).
_HIP = ((0, 30), (10, 27), (20, 18), (30, 9), (40, 1), (50, -7), (55, -10), (60, -7), (65, 0),
        (70, 10), (75, 20), (80, 27), (87, 32), (94, 31), (100, 30))  # + = flexion
_KNEE = ((0, 5), (6, 12), (15, 18), (25, 12), (35, 6), (40, 5), (45, 7), (50, 12), (55, 22),
         (60, 37), (65, 52), (70, 60), (73, 61), (80, 52), (85, 40), (90, 22), (95, 9), (100, 5))
_ANKLE = ((0, 0), (5, -5), (10, -3), (20, 4), (30, 7), (40, 10), (45, 11), (50, 7), (55, -2),
          (60, -13), (64, -17), (70, -12), (75, -5), (80, -1), (87, 1), (94, 1), (100, 0))  # + = dorsi
_HIP_ADD = ((0, 2), (15, 6), (30, 4), (45, 1), (60, -5), (75, -3), (90, 1), (100, 2))  # + = adduction


def _periodic(table: tuple[tuple[float, float], ...]) -> CubicSpline:
    x = np.array([p for p, _ in table], dtype=float) / 100.0
    y = np.radians([v for _, v in table])
    y[-1] = y[0]
    return CubicSpline(x, y, bc_type="periodic")


HIP_FLEXION = _periodic(_HIP)
KNEE_FLEXION = _periodic(_KNEE)
ANKLE_DORSIFLEXION = _periodic(_ANKLE)
HIP_ADDUCTION = _periodic(_HIP_ADD)


def bone_lengths(height_m: float) -> dict[str, float]:
    """Segment lengths in metres for a body of this height (``PROPORTIONS`` times height)."""
    return {k: v * height_m for k, v in PROPORTIONS.items()}


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _mv(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix (n, 3, 3) times vectors (n, 3) -> (n, 3)."""
    return np.einsum("nij,nj->ni", m, v)


def _smooth_noise(rng: np.random.Generator, duration_s: float, knot_s: float) -> CubicSpline:
    """A smooth random function of time with roughly unit standard deviation."""
    n = int(np.ceil(duration_s / knot_s)) + 4
    x = (np.arange(n) - 2) * knot_s
    return CubicSpline(x, rng.standard_normal(n))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def per_stride(values: np.ndarray, u: np.ndarray, start: float, end: float) -> np.ndarray:
    """A per-stride random value as a smooth function of a leg's unwrapped phase ``u`` (cycles;
    stride k is [k, k + 1)): ``values[k + 2]`` until ``start`` of stride k, then a smoothstep to
    ``values[k + 3]`` by ``end``, held until the next stride's ``start``. (n,) from (n,)."""
    k = np.clip(np.floor(u).astype(np.int64) + 2, 0, len(values) - 2)
    return values[k] + (values[k + 1] - values[k]) * _smoothstep((u - np.floor(u) - start) / (end - start))


def _sagittal(h: np.ndarray, k: np.ndarray, a: np.ndarray, L: dict[str, float]) -> dict[str, np.ndarray]:
    """Leg chain from the hip in the sagittal plane (x forward, y up): knee, ankle, foot, heel, toe."""
    shank = h - k  # shank angle from vertical, + = ankle ahead of knee
    psi = shank + a  # foot pitch, + = toes up (neutral ankle: foot perpendicular to shank)
    knee = np.stack([L["thigh"] * np.sin(h), -L["thigh"] * np.cos(h)], -1)
    ankle = knee + np.stack([L["shank"] * np.sin(shank), -L["shank"] * np.cos(shank)], -1)
    c, s = np.cos(psi), np.sin(psi)

    def foot_point(fwd: float, down: float) -> np.ndarray:
        return ankle + np.stack([fwd * c + down * s, fwd * s - down * c], -1)

    return {
        "knee": knee, "ankle": ankle,
        "foot": foot_point(L["foot_forward"], L["foot_down"]),
        "heel": foot_point(-L["heel_back"], L["ankle_height"]),
        "toe": foot_point(L["toe_forward"], L["ankle_height"]),
    }


def _hip_scale(subject: SubjectConfig, L: dict[str, float]) -> float:
    """Scale of the hip-flexion excursion that makes the foot-flat ankle move at belt speed."""
    p = np.linspace(0.10, 0.45, 36)
    mean = float(np.mean(HIP_FLEXION(np.linspace(0, 1, 200, endpoint=False))))
    k, a = KNEE_FLEXION(p), ANKLE_DORSIFLEXION(p)
    target = subject.speed_mps * subject.stride_time_s * (p[-1] - p[0])

    def travel(scale: float) -> float:
        h = mean + scale * (HIP_FLEXION(p) - mean)
        x = _sagittal(h, k, a, L)["ankle"][:, 0]
        return float(x[0] - x[-1])

    s0, s1 = 1.0, 1.3
    f0, f1 = travel(s0) - target, travel(s1) - target
    for _ in range(6):  # secant: travel is close to linear in the scale
        if abs(f1 - f0) < 1e-12:
            break
        s0, s1 = s1, s1 - f1 * (s1 - s0) / (f1 - f0)
        f0, f1 = f1, travel(s1) - target
    return float(np.clip(s1, 0.3, 2.5))


@dataclass(frozen=True, eq=False)
class Walker:
    """A subject walking for a session; ``joints(t)`` gives the true world positions.

    The random parts (stride-time variability, wander on the belt) are fixed smooth functions
    of time drawn once, so every sensor sees the same body at the same instant.
    Build with :func:`make_walker`.
    """

    subject: SubjectConfig
    lengths: dict[str, float]
    hip_scale: float
    hip_mean: float
    _freq_noise: CubicSpline
    _wander_x: CubicSpline
    _wander_z: CubicSpline
    heading_rad: float = 0.0
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    travel_mps: float = 0.0  # > 0: walks over the floor (a passer-by) instead of on the belt
    # stride-to-stride variability: standard normal draws (n_strides, 2 legs, 3: width, length,
    # knee), None when the subject has none (SubjectConfig.step_variability)
    _steps: np.ndarray | None = None

    def phase(self, t: np.ndarray) -> np.ndarray:
        """Left-leg gait phase in cycles (fractional part 0 = left heel strike)."""
        f0 = 1.0 / self.subject.stride_time_s
        anti = self._freq_noise.antiderivative()
        return f0 * t + f0 * self.subject.stride_cv * (anti(t) - anti(0.0))

    def joints(self, t_s: np.ndarray) -> np.ndarray:
        """True joint positions, float64 (n, 25, 3), metres, world frame, at times t_s (n,) seconds."""
        t = np.asarray(t_s, dtype=np.float64)
        n = t.shape[0]
        ph = self.phase(t)
        rel, yaw, base_y = self._lower_body(ph, self._legs(ph))
        rel.update(self._upper_body(ph, yaw))
        out = np.empty((n, N_JOINTS, 3))
        for name, v in rel.items():
            out[:, J[name]] = v
        return self._placed(out, t, ph, base_y)

    def _legs(self, ph: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """side ("Left", "Right") -> leg point (knee, ankle, foot, heel, toe) -> float64 (n, 3) m
        from the hip (x forward, y up, z to the right), at gait phases ``ph`` (n,) cycles: the
        sagittal chain (with the limp and the stride-to-stride variability) turned by hip adduction."""
        L, sub = self.lengths, self.subject
        legs = {}
        limp = sub.limp
        leg = L["thigh"] + L["shank"] + L["ankle_height"]
        for li, (side, off) in enumerate((("Left", 0.0), ("Right", 0.5))):
            # a limp of the right leg: earlier heel strike (unequal steps), stiffer knee and
            # smaller hip range; limp = 0 is exactly the symmetric gait
            lk = limp if side == "Right" else 0.0
            u = ph + off + 0.1 * lk
            p = np.mod(u, 1.0)
            h = self.hip_mean + self.hip_scale * (1.0 - 0.3 * lk) * (HIP_FLEXION(p) - self.hip_mean)
            knee = KNEE_FLEXION(p) * (1.0 - 0.4 * lk)
            abd = 0.0
            if self._steps is not None:
                # per-foot offsets of SD step_sd / sqrt(2): a step is the difference of two feet
                z = self._steps[:, li]
                h = h + sub.step_length_sd_m / np.sqrt(2.0) / leg * per_stride(z[:, 1], u, 0.6, 1.0)
                abd = sub.step_width_sd_m / np.sqrt(2.0) / leg * per_stride(z[:, 0], u, 0.6, 1.0)
                rng_deg = float(np.degrees(np.ptp(KNEE_FLEXION(np.linspace(0, 1, 201)))))
                knee = knee * (1.0 + sub.knee_range_sd_deg / rng_deg * per_stride(z[:, 2], u, 0.35, 0.5))
            sag = _sagittal(h, knee, ANKLE_DORSIFLEXION(p), L)
            # adduction rotates the leg about the forward axis, towards the midline (an
            # abduction offset moves the foot outwards: a wider step)
            add = (HIP_ADDUCTION(p) - abd) * (-1.0 if side == "Left" else 1.0)
            ca, sa = np.cos(add), np.sin(add)
            legs[side] = {k: np.stack([v[:, 0], v[:, 1] * ca, v[:, 1] * sa], -1) for k, v in sag.items()}
        return legs

    def _lower_body(self, ph: np.ndarray, legs: dict[str, dict[str, np.ndarray]]
                    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """(joint name -> float64 (n, 3) m from SpineBase for the hips, knees, ankles and feet;
        pelvis yaw (n,) rad; SpineBase height (n,) m that puts the lowest foot point on the belt).
        The pelvis rotates (yaw; left hip forward at left heel strike) and tilts (obliquity)."""
        L, sub = self.lengths, self.subject
        n = ph.shape[0]
        w = 2 * np.pi * ph
        yaw = -np.radians(sub.pelvis_rotation_deg) * np.cos(w)
        # the swing-side hip drops: left swing is 60-100 % of the left cycle
        roll = np.radians(sub.pelvis_obliquity_deg) * np.sin(w)
        R_pelvis = _rot_y(yaw) @ _rot_x(roll)
        hip_off = {
            "Left": np.array([0.0, -L["hip_below_base"], -L["hip_half_width"]]),
            "Right": np.array([0.0, -L["hip_below_base"], L["hip_half_width"]]),
        }
        rel: dict[str, np.ndarray] = {}
        contact = []
        R_yaw = _rot_y(yaw)
        for side in ("Left", "Right"):
            hip = _mv(R_pelvis, np.broadcast_to(hip_off[side], (n, 3)))
            rel[f"Hip{side}"] = hip
            for k, name in (("knee", "Knee"), ("ankle", "Ankle"), ("foot", "Foot")):
                rel[f"{name}{side}"] = hip + _mv(R_yaw, legs[side][k])
            for k in ("heel", "toe"):
                contact.append((hip + _mv(R_yaw, legs[side][k]))[:, 1])
        # the lowest foot point touches the belt (soft minimum: 4 mm temperature)
        c = np.stack(contact, -1)
        tau = 0.004
        lowest = -tau * np.log(np.exp(-(c - c.min(-1, keepdims=True)) / tau).sum(-1)) + c.min(-1)
        return rel, yaw, -lowest

    def _upper_body(self, ph: np.ndarray, yaw: np.ndarray) -> dict[str, np.ndarray]:
        """joint name -> float64 (n, 3) m from SpineBase for the spine, neck, head and arms:
        forward lean, a thorax counter-rotating to the pelvis ``yaw`` (n,) rad, arms swinging
        against the legs at gait phases ``ph`` (n,) cycles."""
        L, sub = self.lengths, self.subject
        n = ph.shape[0]
        R_trunk = _rot_y(-0.6 * yaw) @ _rot_z(np.full(n, -np.radians(sub.trunk_lean_deg)))
        up = np.array([0.0, 1.0, 0.0])
        mid = _mv(R_trunk, np.broadcast_to(up * L["base_to_mid"], (n, 3)))
        sh = mid + _mv(R_trunk, np.broadcast_to(up * L["mid_to_shoulder"], (n, 3)))
        neck = sh + _mv(R_trunk, np.broadcast_to(up * L["shoulder_to_neck"], (n, 3)))
        head = neck + _mv(R_trunk, np.broadcast_to(up * L["neck_to_head"], (n, 3)))
        rel = {"SpineBase": np.zeros((n, 3)), "SpineMid": mid, "SpineShoulder": sh, "Neck": neck, "Head": head}
        swing = np.radians(sub.arm_swing_deg)
        for side, sgn, off in (("Left", -1.0, 0.0), ("Right", 1.0, 0.5)):
            shoulder = sh + _mv(R_trunk, np.broadcast_to(
                np.array([0.0, -L["shoulder_drop"], sgn * L["shoulder_half_width"]]), (n, 3)))
            # arm forward when the opposite leg is forward (ipsilateral hip extended, ~50 %)
            wa = 2 * np.pi * (ph + off - 0.5)
            flex = np.radians(3.0) + swing * np.cos(wa)
            elbow_flex = np.radians(22.0) + 0.5 * swing * np.cos(wa)
            abd = np.radians(7.0)
            R_up = R_trunk @ _rot_x(np.full(n, -sgn * abd)) @ _rot_z(flex)
            down = np.broadcast_to(np.array([0.0, -1.0, 0.0]), (n, 3))
            elbow = shoulder + L["upper_arm"] * _mv(R_up, down)
            R_fore = R_up @ _rot_z(elbow_flex)
            fore = _mv(R_fore, down)
            wrist = elbow + L["forearm"] * fore
            hand = wrist + L["wrist_to_hand"] * fore
            tip = hand + L["hand_to_tip"] * fore
            thumb_dir = _mv(R_fore, np.broadcast_to(np.array([0.55, -0.75, -sgn * 0.37]), (n, 3)))
            thumb = wrist + L["wrist_to_thumb"] * thumb_dir
            rel.update({f"Shoulder{side}": shoulder, f"Elbow{side}": elbow, f"Wrist{side}": wrist,
                        f"Hand{side}": hand, f"HandTip{side}": tip, f"Thumb{side}": thumb})
        return rel

    def _placed(self, out: np.ndarray, t: np.ndarray, ph: np.ndarray, base_y: np.ndarray) -> np.ndarray:
        """The body ``out`` float64 (n, 25, 3) m (from SpineBase) placed in the world frame at
        times ``t`` (n,) s: SpineBase at height ``base_y`` (n,) m, swaying towards the stance leg,
        wandering on the belt; turned to the heading and travelling for a passer-by."""
        sub = self.subject
        n = t.shape[0]
        # place the pelvis: sway towards the stance leg (left stance peaks ~30 % of its cycle)
        lateral = -sub.lateral_sway_m * np.cos(2 * np.pi * (ph - 0.3))
        pos = np.stack([
            sub.wander_m * self._wander_x(t),
            base_y,
            lateral + sub.wander_m * 0.5 * self._wander_z(t),
        ], -1)
        if self.travel_mps or self.heading_rad:
            R_h = _rot_y(np.full(n, self.heading_rad))
            out = np.einsum("nij,nkj->nki", R_h, out)
            pos = _mv(R_h, pos + np.stack([self.travel_mps * t, np.zeros(n), np.zeros(n)], -1))
        out += (pos + np.asarray(self.origin))[:, None, :]
        return out


def make_walker(subject: SubjectConfig, rng: np.random.Generator, duration_s: float, *,
                heading_rad: float = 0.0, origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
                travel_mps: float = 0.0) -> Walker:
    """A walker for ``duration_s`` seconds (times outside are extrapolated smoothly)."""
    L = bone_lengths(subject.height_m)
    span = duration_s + 10.0
    hip_mean = float(np.mean(HIP_FLEXION(np.linspace(0, 1, 200, endpoint=False))))
    freq = _smooth_noise(rng, span, subject.stride_time_s)
    wx, wz = _smooth_noise(rng, span, 5.0), _smooth_noise(rng, span, 5.0)
    # drawn last and only when asked for: a subject without variability draws exactly as before
    steps = None
    if subject.step_variability:
        steps = rng.standard_normal((int(np.ceil(span / subject.stride_time_s * 1.5)) + 8, 2, 3))
    return Walker(
        subject=subject, lengths=L, hip_scale=_hip_scale(subject, L), hip_mean=hip_mean,
        _freq_noise=freq, _wander_x=wx, _wander_z=wz,
        heading_rad=heading_rad, origin=origin, travel_mps=travel_mps, _steps=steps,
    )


def knee_angle_deg(pos: np.ndarray, side: str = "Left") -> np.ndarray:
    """Paper eq. 20-22: angle hip-knee-ankle in degrees (180 = straight), (n,) from (n, 25, 3)."""
    h, k, a = pos[:, J[f"Hip{side}"]], pos[:, J[f"Knee{side}"]], pos[:, J[f"Ankle{side}"]]
    u, v = h - k, a - k
    c = np.einsum("ni,ni->n", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
