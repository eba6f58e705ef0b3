"""Synthetic sessions of one rig for the pooled-calibration tests: a walking-like 25-joint body
seen by a reference and two sensors, each session with its own body, per-joint view biases
and noise (seeded), optionally a sensor moved."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from kinlog.types import RigidTransform, Skeletons

REF = "kinect3"
# true sensor -> reference transforms: a side view and a diagonal one, ~2.5 m away
TRUE = {
    "kinect1": RigidTransform(Rotation.from_euler("y", 88.0, degrees=True).as_matrix(), np.array([-2.4, 0.1, 2.3])),
    "kinect2": RigidTransform(Rotation.from_euler("yx", [47.0, 2.0], degrees=True).as_matrix(),
                              np.array([-1.7, 0.05, 0.8])),
}
BUMP = RigidTransform(Rotation.from_euler("y", 2.0, degrees=True).as_matrix(), np.array([0.05, 0.0, 0.0]))


def body_motion(rng: np.random.Generator, n: int, rate: float = 30.0) -> np.ndarray:
    """(n, 25, 3) joints in the reference frame (subject ~2.5 m in front of it), metres."""
    base = np.column_stack([rng.uniform(-0.2, 0.2, 25), rng.uniform(-0.8, 0.8, 25), rng.uniform(-0.1, 0.1, 25)])
    base += np.array([0.0, 0.0, 2.5])
    t = np.arange(n) / rate
    amp = rng.uniform(0.03, 0.15, (25, 3)) * np.array([0.3, 0.3, 1.0])
    phase = rng.uniform(0, 2 * np.pi, (25, 3))
    f = rng.uniform(0.8, 1.0)
    return base[None] + amp[None] * np.sin(2 * np.pi * f * t[:, None, None] + phase[None])


def toy_session(seed: int, n: int = 1200, moved: dict[str, RigidTransform] | None = None,
                bias_m: float = 0.008, noise_m: float = 0.01) -> tuple[dict[str, Skeletons], dict[str, RigidTransform]]:
    """(aligned skeletons in the reference frame, the transforms used to align them).

    Each sensor sees truth + its own per-joint bias + noise in its own frame; ``moved`` maps a
    sensor to a displacement applied to its true pose (sensor frame -> reference, composed
    after the true transform). The "aligned" series is the sensor's data mapped with a
    session fit stand-in (the true pose of THIS session plus a small error), which
    ``session_pairs`` undoes again.
    """
    rng = np.random.default_rng(seed)
    truth = body_motion(rng, n)
    t_ns = np.arange(n, dtype=np.int64) * 33_333_333
    ref_obs = truth + rng.normal(0, bias_m, (25, 3)) + rng.normal(0, noise_m, truth.shape)
    aligned = {REF: Skeletons.from_positions(REF, t_ns, ref_obs, REF)}
    used = {REF: RigidTransform.identity()}
    for s, tf in TRUE.items():
        pose = (moved or {}).get(s)
        true = pose.compose(tf) if pose is not None else tf
        cam = true.inverse().apply(truth) + rng.normal(0, bias_m, (25, 3)) + rng.normal(0, noise_m, truth.shape)
        fit = RigidTransform(Rotation.from_rotvec(rng.normal(0, 0.003, 3)).as_matrix() @ true.rotation,
                             true.translation + rng.normal(0, 0.01, 3))
        aligned[s] = Skeletons.from_positions(s, t_ns, fit.apply(cam), REF)
        used[s] = fit
    return aligned, used
