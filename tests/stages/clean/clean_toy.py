"""A tiny seeded synthetic treadmill walker for the clean-stage tests (not the simulator)."""

from __future__ import annotations

import numpy as np

from kinlog.joints import KINECT_V2
from kinlog.types import RawBodies, TrackingState

# a standing template in the body frame (x to the body's left, y up, z forward), metres
_TEMPLATE = {
    "SpineBase": (0, 0.95, 0), "SpineMid": (0, 1.20, 0), "Neck": (0, 1.50, 0), "Head": (0, 1.65, 0),
    "ShoulderLeft": (0.18, 1.42, 0), "ElbowLeft": (0.22, 1.15, 0), "WristLeft": (0.24, 0.90, 0),
    "HandLeft": (0.24, 0.82, 0), "ShoulderRight": (-0.18, 1.42, 0), "ElbowRight": (-0.22, 1.15, 0),
    "WristRight": (-0.24, 0.90, 0), "HandRight": (-0.24, 0.82, 0), "HipLeft": (0.09, 0.92, 0),
    "KneeLeft": (0.10, 0.50, 0), "AnkleLeft": (0.10, 0.08, 0), "FootLeft": (0.10, 0.03, 0.12),
    "HipRight": (-0.09, 0.92, 0), "KneeRight": (-0.10, 0.50, 0), "AnkleRight": (-0.10, 0.08, 0),
    "FootRight": (-0.10, 0.03, 0.12), "SpineShoulder": (0, 1.42, 0), "HandTipLeft": (0.24, 0.74, 0),
    "ThumbLeft": (0.24, 0.80, 0.03), "HandTipRight": (-0.24, 0.74, 0), "ThumbRight": (-0.24, 0.80, 0.03),
}


def walker(n: int = 300, *, yaw_deg: float = 0.0, dist: float = 2.5, noise: float = 0.005,
           seed: int = 0, rate: float = 30.0) -> np.ndarray:
    """True joint positions in the sensor frame, float64 (n, 25, 3).

    The subject faces the sensor when yaw is 0 (its left is the sensor's +x... i.e. the body's
    x axis maps to sensor -x, as a person facing a camera), legs and arms swing along z.
    """
    rng = np.random.default_rng(seed)
    js = KINECT_V2
    base = np.array([_TEMPLATE[n_] for n_ in js.joints], dtype=np.float64)
    t = np.arange(n) / rate
    ph = 2 * np.pi * 1.0 * t  # one stride per second
    body = np.repeat(base[None], n, axis=0)
    swing = {"Knee": 0.15, "Ankle": 0.30, "Foot": 0.30, "Elbow": 0.08, "Wrist": 0.15, "Hand": 0.17, "Thumb": 0.17}
    for j, name in enumerate(js.joints):
        for key, amp in swing.items():
            if key in name:
                sign = 1.0 if "Left" in name else -1.0
                if key in ("Elbow", "Wrist", "Hand", "Thumb"):
                    sign = -sign  # arms opposite to legs
                body[:, j, 2] += sign * amp * np.sin(ph)
                if key in ("Ankle", "Foot"):
                    body[:, j, 1] += 0.05 * np.maximum(0, np.sin(ph * sign + np.pi / 2))
    # body -> sensor: facing the sensor means body forward (+z) = sensor -z; body left = sensor +x
    yaw = np.deg2rad(yaw_deg)
    rot_face = np.array([[1, 0, 0], [0, 1, 0], [0, 0, -1.0]])
    rot_yaw = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    pos = body @ (rot_yaw @ rot_face).T + np.array([0.0, -0.9, dist])
    return pos + rng.normal(0, noise, size=pos.shape)


def as_raw(sensor: str, pos: np.ndarray, *, state: np.ndarray | None = None, extra: np.ndarray | None = None,
           rate: float = 30.0, body_id: int = 7) -> RawBodies:
    """Wrap (n, 25, 3) subject positions (and optionally a second body's) as RawBodies."""
    n = pos.shape[0]
    b = 1 if extra is None else 2
    p = np.full((n, b, 25, 3), np.nan)
    p[:, 0] = pos
    ids = np.zeros((n, b), dtype=np.uint64)
    ids[:, 0] = body_id
    count = np.ones(n, dtype=np.int16)
    if extra is not None:
        has = np.isfinite(extra).all(axis=(1, 2))
        p[has, 1] = extra[has]
        ids[has, 1] = body_id + 100
        count[has] = 2
    st = np.full((n, b, 25), TrackingState.TRACKED, dtype=np.uint8)
    if state is not None:
        st[:, 0] = state
    st[~np.isfinite(p).all(axis=3)] = TrackingState.NOT_TRACKED
    t = (1_000_000_000 + np.round(np.arange(n) * 1e9 / rate)).astype(np.int64)
    return RawBodies(sensor, t, t.copy(), count, ids, p, st)
