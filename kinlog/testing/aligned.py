"""Synthetic aligned sessions with known noise, for the fuse tests and benchmarks.

Not a simulator of Kinect (that is ``kinlog.adapters.simulate``): a direct generator of what the
fuse stage receives (every sensor already in the reference frame, on one timeline) with every
error source under control, so estimators can be checked against known variances.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kinlog.joints import KINECT_V2
from kinlog.types import Skeletons, TrackingState

# a standing pose (metres, reference frame: x left, y up, z away from the camera)
_POSE = {
    "SpineBase": (0.0, 0.0, 0.0), "SpineMid": (0.0, 0.28, 0.0), "Neck": (0.0, 0.55, 0.0),
    "Head": (0.0, 0.68, 0.0), "ShoulderLeft": (0.18, 0.48, 0.0), "ElbowLeft": (0.22, 0.22, 0.0),
    "WristLeft": (0.24, -0.02, 0.0), "HandLeft": (0.24, -0.1, 0.0), "ShoulderRight": (-0.18, 0.48, 0.0),
    "ElbowRight": (-0.22, 0.22, 0.0), "WristRight": (-0.24, -0.02, 0.0), "HandRight": (-0.24, -0.1, 0.0),
    "HipLeft": (0.08, -0.05, 0.0), "KneeLeft": (0.09, -0.45, 0.0), "AnkleLeft": (0.09, -0.85, 0.0),
    "FootLeft": (0.09, -0.9, 0.1), "HipRight": (-0.08, -0.05, 0.0), "KneeRight": (-0.09, -0.45, 0.0),
    "AnkleRight": (-0.09, -0.85, 0.0), "FootRight": (-0.09, -0.9, 0.1), "SpineShoulder": (0.0, 0.48, 0.0),
    "HandTipLeft": (0.24, -0.18, 0.0), "ThumbLeft": (0.22, -0.12, 0.03), "HandTipRight": (-0.24, -0.18, 0.0),
    "ThumbRight": (-0.22, -0.12, 0.03),
}
LEFT_ARM = ("ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft", "HandTipLeft", "ThumbLeft")
RIGHT_LEG = ("KneeRight", "AnkleRight", "FootRight")


def walking_truth(n_frames: int, rate_hz: float = 30.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """True joints (n_frames, 25, 3) of a subject walking on the spot 2.5 m in front of the
    reference, swinging arms and legs at ~1 Hz and swaying; metres, reference frame."""
    rng = rng or np.random.default_rng(0)
    base = np.array([_POSE[n] for n in KINECT_V2.joints])
    t = np.arange(n_frames) / rate_hz
    ph = 2 * np.pi * (1.0 + 0.05 * rng.standard_normal()) * t
    out = np.repeat(base[None], n_frames, axis=0)
    js = KINECT_V2.joints
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        for name, amp in (("Elbow", 0.1), ("Wrist", 0.2), ("Hand", 0.22), ("HandTip", 0.25), ("Thumb", 0.22)):
            out[:, js.index(name + side), 2] += sign * amp * np.sin(ph)
        for name, amp in (("Knee", 0.15), ("Ankle", 0.3), ("Foot", 0.32)):
            out[:, js.index(name + side), 2] -= sign * amp * np.sin(ph)
            out[:, js.index(name + side), 1] += 0.05 * np.maximum(0, -sign * np.sin(ph))
    sway = np.stack([0.05 * np.sin(0.5 * ph), 0.02 * np.sin(2 * ph), 0.3 * np.sin(0.1 * ph)], axis=1)
    return out + sway[:, None, :] + np.array([0.1, 0.2, 2.5])


@dataclass(frozen=True)
class SynthSensor:
    """One synthetic sensor: isotropic per-axis noise ``std_m`` (3-D variance ``3 std^2``), a
    constant calibration bias, optional faults."""

    std_m: float = 0.01
    bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    missing_frac: float = 0.0  # joint-frames dropped at random (NaN, valid False)
    spike_frac: float = 0.0  # joint-frames with a gross error of 0.3-0.6 m
    mistrack_arm_m: float = 0.0  # left arm placed this far off in every frame, state INFERRED
    occlude_leg: bool = False  # right leg hidden half of the gait cycle: INFERRED, 4x noise


@dataclass(frozen=True)
class SynthSession:
    aligned: dict[str, Skeletons]
    truth: np.ndarray  # (n_frames, n_joints, 3)
    true_var: dict[str, np.ndarray] = field(default_factory=dict)  # sensor -> (n_frames, n_joints) 3-D m^2


def synth_session(sensors: dict[str, SynthSensor], n_frames: int = 600, seed: int = 0,
                  reference: str = "kinect3") -> SynthSession:
    """Aligned series for the given sensors (names -> settings), all in ``reference``'s frame."""
    rng = np.random.default_rng(seed)
    truth = walking_truth(n_frames, rng=rng)
    t_ns = (np.arange(n_frames) * 1e9 / 30.0).astype(np.int64)
    js = KINECT_V2.joints
    arm = [js.index(n) for n in LEFT_ARM]
    leg = [js.index(n) for n in RIGHT_LEG]
    ph = np.sin(2 * np.pi * np.arange(n_frames) / 30.0)
    out: dict[str, Skeletons] = {}
    tv: dict[str, np.ndarray] = {}
    for name, cfg in sensors.items():
        std = np.full((n_frames, len(js)), cfg.std_m)
        state = np.full((n_frames, len(js)), TrackingState.TRACKED, dtype=np.uint8)
        if cfg.occlude_leg:
            hidden = ph > 0
            std[np.ix_(hidden, leg)] *= 4.0
            state[np.ix_(hidden, leg)] = TrackingState.INFERRED
        x = truth + np.asarray(cfg.bias_m) + std[..., None] * rng.standard_normal(truth.shape)
        if cfg.mistrack_arm_m > 0:
            d = rng.standard_normal(3)
            d /= np.linalg.norm(d)
            x[:, arm] += cfg.mistrack_arm_m * d
            state[:, arm] = TrackingState.INFERRED
        if cfg.spike_frac > 0:
            sp = rng.random((n_frames, len(js))) < cfg.spike_frac
            v = rng.standard_normal((int(sp.sum()), 3))
            v *= (rng.uniform(0.3, 0.6, len(v)) / np.linalg.norm(v, axis=1))[:, None]
            x[sp] += v
        if cfg.missing_frac > 0:
            x[rng.random((n_frames, len(js))) < cfg.missing_frac] = np.nan
        sk = Skeletons.from_positions(name, t_ns, x, frame=reference, state=state)
        out[name] = sk.with_(state=np.where(sk.valid, state, TrackingState.NOT_TRACKED).astype(np.uint8))
        tv[name] = 3 * std**2
    return SynthSession(aligned=out, truth=truth, true_var=tv)


def rmse(fused: Skeletons, truth: np.ndarray) -> float:
    """Joint RMSE (m) over the fused joint-frames that are valid: sqrt(mean |fused - truth|^2)."""
    d2 = np.sum((fused.positions - truth) ** 2, axis=-1)[fused.valid]
    return float(np.sqrt(d2.mean())) if d2.size else float("nan")


def default_mix(n_sensors: int = 5) -> dict[str, SynthSensor]:
    """A five-sensor mix like the paper's setting: unequal noise, small calibration biases, one
    sensor mis-tracking an arm, one occluding a leg half the time, spikes and dropouts."""
    base = [
        SynthSensor(std_m=0.012, bias_m=(0.01, 0.0, -0.01), missing_frac=0.02, spike_frac=0.005),
        SynthSensor(std_m=0.02, bias_m=(-0.01, 0.005, 0.015), missing_frac=0.02, mistrack_arm_m=0.45),
        SynthSensor(std_m=0.008, missing_frac=0.01),
        SynthSensor(std_m=0.015, bias_m=(0.0, -0.01, 0.01), occlude_leg=True, missing_frac=0.02),
        SynthSensor(std_m=0.03, bias_m=(0.015, 0.0, 0.0), missing_frac=0.05, spike_frac=0.01),
    ]
    return {f"kinect{i + 1}": base[i % len(base)] for i in range(n_sensors)}
