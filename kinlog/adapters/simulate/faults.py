"""Fault models: noise, self-occlusion geometry, episodes. Pure numpy, vectorised over frames."""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from kinlog.adapters.simulate.body import N_JOINTS, J

# Noise scale per joint relative to ``FaultConfig.noise_sigma_m``. Chosen so that the raw
# bone-length standard deviations of a simulated session land in the range of the paper's
# Table I "initial data" (0.5-1.4 cm for the spine, 1.3-3.0 cm for arms, 2.3-4.0 cm for legs,
# 1.4-2.3 cm for the feet): the trunk is steady, limbs are noisier. Estimates.
JOINT_NOISE_SCALE: dict[str, float] = {
    "SpineBase": 0.35, "SpineMid": 0.35, "SpineShoulder": 0.5, "Neck": 0.6, "Head": 0.6,
    "Shoulder": 0.9, "Elbow": 1.2, "Wrist": 1.4, "Hand": 1.6, "HandTip": 2.0, "Thumb": 2.0,
    "Hip": 1.3, "Knee": 1.6, "Ankle": 1.4, "Foot": 0.8,
}

# Kinect's errors are correlated within a limb (the model fits the limb as a whole): part of
# each joint's noise is shared by its group, which moves the limb without changing its bones.
NOISE_GROUPS: dict[str, int] = {"trunk": 0, "Left_arm": 1, "Right_arm": 2, "Left_leg": 3, "Right_leg": 4}


def noise_group() -> np.ndarray:
    """int (25,): noise group of each joint (0 trunk, 1/2 left/right arm, 3/4 left/right leg)."""
    out = np.zeros(N_JOINTS, dtype=np.intp)
    arm = ("Shoulder", "Elbow", "Wrist", "Hand", "Thumb")
    leg = ("Hip", "Knee", "Ankle", "Foot")
    for name, i in J.items():
        side = "Left" if "Left" in name else "Right" if "Right" in name else ""
        if side and any(k in name for k in arm):
            out[i] = NOISE_GROUPS[f"{side}_arm"]
        elif side and any(k in name for k in leg):
            out[i] = NOISE_GROUPS[f"{side}_leg"]
    return out


def joint_noise_scale() -> np.ndarray:
    """float64 (25,): per-joint noise scale in joint order."""
    out = np.ones(N_JOINTS)
    for name, i in J.items():
        key = name if name in JOINT_NOISE_SCALE else _joint_class(name)
        out[i] = JOINT_NOISE_SCALE[key]
    return out


# Occlusion behaviour per joint class: maximum drift as a fraction of ``drift_max_m`` and
# whether a hidden joint may snap onto its contralateral twin. Trunk joints (spine, neck,
# head) are never treated as hidden: they are inside the body from every view and Kinect's
# model places them well. Hips are hidden from side views but held by the pelvis, so their
# drift is small and they never snap. Estimates guided by Table I (far shoulder/elbow of the
# side views and the feet seen from behind lose more than a third of their samples).
OCCLUSION_DRIFT_SCALE: dict[str, float] = {
    "Hip": 0.3, "Shoulder": 1.0, "Elbow": 1.0, "Wrist": 0.8, "Hand": 0.7, "HandTip": 0.4,
    "Thumb": 0.4, "Knee": 1.0, "Ankle": 0.9, "Foot": 1.0,
}
NO_SNAP = ("Hip",)


def _joint_class(name: str) -> str:
    return name.replace("Left", "").replace("Right", "")


def occlusion_tables() -> tuple[np.ndarray, np.ndarray]:
    """(drift scale float (25,), 0 for joints never hidden; may snap bool (25,))."""
    scale = np.zeros(N_JOINTS)
    snap = np.zeros(N_JOINTS, dtype=bool)
    for name, i in J.items():
        c = _joint_class(name)
        if c in OCCLUSION_DRIFT_SCALE:
            scale[i] = OCCLUSION_DRIFT_SCALE[c]
            snap[i] = c not in NO_SNAP
    return scale, snap


# Capsules that can hide joints: (joint a, joint b, radius in m for a 1.75 m body). Trunk as
# a central capsule plus one along each flank; limbs as tapered-by-segment capsules.
CAPSULES: tuple[tuple[str, str, float], ...] = (
    ("SpineBase", "SpineShoulder", 0.10),
    ("HipLeft", "ShoulderLeft", 0.06), ("HipRight", "ShoulderRight", 0.06),
    ("Neck", "Head", 0.09),
    ("HipLeft", "KneeLeft", 0.075), ("HipRight", "KneeRight", 0.075),
    ("KneeLeft", "AnkleLeft", 0.05), ("KneeRight", "AnkleRight", 0.05),
    ("AnkleLeft", "FootLeft", 0.035), ("AnkleRight", "FootRight", 0.035),
    ("ShoulderLeft", "ElbowLeft", 0.045), ("ShoulderRight", "ElbowRight", 0.045),
    ("ElbowLeft", "WristLeft", 0.035), ("ElbowRight", "WristRight", 0.035),
)
_CA = np.array([J[a] for a, _, _ in CAPSULES])
_CB = np.array([J[b] for _, b, _ in CAPSULES])
_CR = np.array([r for _, _, r in CAPSULES])


def _blocked(cam_world: np.ndarray, targets: np.ndarray, A_: np.ndarray, B_: np.ndarray, radius: np.ndarray,
             margin_m: float, skip_own: bool) -> np.ndarray:
    """bool (n, m): the sight line from the sensor to each target passes through one of the
    capsules ``A_[:, k] -> B_[:, k]`` (radius[k]) at least ``margin_m`` before the target;
    with ``skip_own`` a capsule the target is inside of does not count.

    targets: (n, m, 3); A_, B_: (n, K, 3); radius: (K,). Vectorised closest points between
    segments (Ericson, Real-Time Collision Detection, 5.1.9).
    """
    # coordinates split into separate (n, m, K) arrays: cheaper than einsum over a length-3 axis
    A = [A_[:, :, i][:, None, :] for i in range(3)]
    D2 = [B_[:, :, i][:, None, :] - A[i] for i in range(3)]
    D1 = [targets[:, :, i][:, :, None] - cam_world[i] for i in range(3)]
    R = [cam_world[i] - A[i] for i in range(3)]

    def dot(u: list[np.ndarray], v: list[np.ndarray]) -> np.ndarray:
        return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]

    a = dot(D1, D1)
    e = dot(D2, D2)
    f = dot(D2, R)
    c = dot(D1, R)
    b = dot(D1, D2)
    denom = a * e - b * b
    e_safe = np.maximum(e, 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-12, np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = (b * s + f) / e_safe
        s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    dist2 = sum((R[i] + D1[i] * s - D2[i] * t) ** 2 for i in range(3))
    before = s < 1.0 - margin_m / np.sqrt(a)
    r2 = (radius * radius)[None, None]
    hit = (dist2 < r2) & before
    if skip_own:
        PA = [D1[i] + R[i] for i in range(3)]  # target - capsule start
        tp = np.clip(dot(PA, D2) / e_safe, 0, 1)
        own2 = sum((PA[i] - D2[i] * tp) ** 2 for i in range(3))
        hit &= own2 >= r2
    return hit.any(axis=-1)


def hidden_mask(cam_world: np.ndarray, joints: np.ndarray, height_m: float, margin_m: float,
                which: np.ndarray | None = None) -> np.ndarray:
    """Joints hidden from a sensor by the subject's own body, bool (n, 25).

    A joint is hidden when the sight line from the sensor to it passes through a body capsule
    (radius scaled with height) at least ``margin_m`` before reaching the joint, and the joint
    is not inside or at the end of that capsule itself. Only the joints ``which`` (default
    all) are tested; the others are reported not hidden.

    cam_world: (3,) sensor position, world; joints: (n, 25, 3) world positions.
    """
    n = joints.shape[0]
    which = np.arange(N_JOINTS) if which is None else np.asarray(which)
    out = np.zeros((n, N_JOINTS), dtype=bool)
    if which.size == 0:
        return out
    out[:, which] = _blocked(cam_world, joints[:, which], joints[:, _CA], joints[:, _CB],
                             _CR * (height_m / 1.75), margin_m, skip_own=True)
    return out


# A passer-by as an occluder: trunk, head and legs as wide capsules (radii for 1.75 m).
PASSER_CAPSULES: tuple[tuple[str, str, float], ...] = (
    ("SpineBase", "Neck", 0.17), ("Neck", "Head", 0.10),
    ("HipLeft", "AnkleLeft", 0.08), ("HipRight", "AnkleRight", 0.08),
)


def hidden_by_other(cam_world: np.ndarray, joints: np.ndarray, other: np.ndarray, other_height_m: float,
                    margin_m: float) -> np.ndarray:
    """Joints (n, 25, 3) hidden from a sensor by another body ``other`` (n, 25, 3): bool (n, 25)."""
    ia = np.array([J[a] for a, _, _ in PASSER_CAPSULES])
    ib = np.array([J[b] for _, b, _ in PASSER_CAPSULES])
    r = np.array([x for _, _, x in PASSER_CAPSULES]) * (other_height_m / 1.75)
    return _blocked(cam_world, joints, other[:, ia], other[:, ib], r, margin_m, skip_own=False)


def body_forward(joints: np.ndarray) -> np.ndarray:
    """Horizontal facing direction of the body, unit (n, 3): up x (hip right - hip left)."""
    right = joints[:, J["HipRight"]] - joints[:, J["HipLeft"]]
    f = np.stack([right[:, 2], np.zeros(len(right)), -right[:, 0]], -1)  # (0,1,0) x right
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def edge_on(cam_world: np.ndarray, joints: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
    """How edge-on joints are seen, float (n, m) in [0, 1]: 0 = front/back view, 1 = profile.

    ``1 - |cos|`` of the horizontal angle between the sight line and the body's facing
    direction. joints: (n, 25, 3) world; which: joint indices (default all 25).
    """
    pts = joints if which is None else joints[:, which]
    ray = pts - cam_world
    ray[..., 1] = 0.0
    ray /= np.maximum(np.linalg.norm(ray, axis=-1, keepdims=True), 1e-9)
    f = body_forward(joints)[:, None]
    return 1.0 - np.abs(np.einsum("nji,nji->nj", ray, np.broadcast_to(f, ray.shape)))


def ar1_noise(rng: np.random.Generator, shape: tuple[int, ...], rho: float) -> np.ndarray:
    """Unit-variance AR(1) noise along axis 0 (temporal correlation ``rho`` per frame)."""
    w = rng.standard_normal(shape)
    if rho <= 0 or shape[0] < 2:
        return w
    # y[k] = rho * y[k-1] + sqrt(1 - rho^2) * w[k], started in the stationary distribution
    zi = rho * w[:1]
    rest = lfilter([np.sqrt(1 - rho * rho)], [1.0, -rho], w[1:], axis=0, zi=zi)[0]
    return np.concatenate([w[:1], rest], axis=0)


def episodes(rng: np.random.Generator, n_frames: int, rate_hz: float, rate_per_s: float,
             duration_s: tuple[float, float]) -> list[tuple[int, int]]:
    """Renewal-process episodes: [(start, stop)) frame ranges, non-overlapping.

    Waits between episodes are exponential with mean ``1/rate_per_s`` s; durations uniform in
    ``duration_s`` (at least one frame).
    """
    out: list[tuple[int, int]] = []
    if rate_per_s <= 0:
        return out
    t = 0.0
    end = n_frames / rate_hz
    while True:
        t += rng.exponential(1.0 / rate_per_s)
        if t >= end:
            return out
        d = rng.uniform(*duration_s)
        a = int(t * rate_hz)
        b = min(n_frames, max(a + 1, int(round((t + d) * rate_hz))))
        out.append((a, b))
        t = b / rate_hz


def mask_from(eps: list[tuple[int, int]], n: int) -> np.ndarray:
    m = np.zeros(n, dtype=bool)
    for a, b in eps:
        m[a:b] = True
    return m


def split_runs(rng: np.random.Generator, col: np.ndarray, start: np.ndarray, stop: np.ndarray,
               mean_frames: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut runs into consecutive pieces of exponential length (mean ``mean_frames``, >= 1 frame)."""
    oc: list[int] = []
    os_: list[int] = []
    oe: list[int] = []
    for c, a, b in zip(col.tolist(), start.tolist(), stop.tolist(), strict=True):
        k0 = a
        while k0 < b:
            k1 = min(b, k0 + max(1, int(np.ceil(rng.exponential(mean_frames)))))
            oc.append(c)
            os_.append(k0)
            oe.append(k1)
            k0 = k1
    return np.array(oc, dtype=np.intp), np.array(os_, dtype=np.intp), np.array(oe, dtype=np.intp)


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True-runs of a bool (n, m) mask along axis 0: (column, start, stop) int arrays."""
    n, m = mask.shape
    pad = np.zeros((1, m), dtype=bool)
    d = np.diff(np.concatenate([pad, mask, pad]).astype(np.int8), axis=0)
    sc, sr = np.nonzero(d.T == 1)
    ec, er = np.nonzero(d.T == -1)
    # nonzero on the transpose walks column by column, so starts and stops pair up in order
    return sc, sr, er
