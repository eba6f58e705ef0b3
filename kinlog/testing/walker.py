"""An analytic treadmill walker for testing metrics: every measure has a closed-form answer.

The walker stands at ``pelvis`` and walks along ``forward`` (the treadmill moves under it).
Legs swing in sagittal planes: hip flexion ``phi(t) = hip_amp * sin(2 pi t / stride)``, knee
flexion ``kappa(t) = knee_mean + knee_amp * sin(2 pi t / stride + knee_phase)`` (the eq. 22
knee angle is ``180 - kappa``), the right leg half a stride behind the left. Feet point
forward. The left foot sits ``hip_half_width + foot_sway_l(t)`` to the left of the midline,
so step width = ``2 * hip_half_width + sway``. Bone lengths are constant.

Positions are built in body axes (forward, left, up) and then mapped into a camera frame by
``rotation`` and ``translation``, so metrics cannot lean on the camera's x axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.joints import KINECT_V2

THIGH_M = 0.45
SHANK_M = 0.42
FOOT_M = 0.12


@dataclass(frozen=True)
class Walker:
    stride_s: float = 1.1
    rate_hz: float = 30.0
    duration_s: float = 20.0
    hip_amp_deg: float = 25.0
    knee_mean_deg: float = 30.0
    knee_amp_deg: float = 28.0
    knee_phase: float = -1.2
    hip_half_width_m: float = 0.1
    sway_amp_m: float = 0.0  # lateral foot sway amplitude (left foot only), m
    phase_wobble_rad: float = 0.0  # slow phase modulation: strides vary (real gait is not exactly periodic)

    def times_s(self) -> np.ndarray:
        return np.arange(int(round(self.duration_s * self.rate_hz))) / self.rate_hz

    def t_ns(self, t0_ns: int = 1_000_000_000) -> np.ndarray:
        return t0_ns + np.rint(self.times_s() * 1e9).astype(np.int64)

    def phase(self) -> np.ndarray:
        """Gait phase (rad) of the left leg: 2 pi t / stride, plus the optional slow wobble."""
        t = self.times_s()
        return 2 * np.pi * t / self.stride_s + self.phase_wobble_rad * np.sin(2 * np.pi * t / 7.3)

    def knee_flexion_deg(self, side: str = "left") -> np.ndarray:
        ph = 0.0 if side == "left" else np.pi
        return self.knee_mean_deg + self.knee_amp_deg * np.sin(self.phase() + ph + self.knee_phase)

    def sway_m(self) -> np.ndarray:
        return self.sway_amp_m * np.sin(2 * np.pi * self.times_s() / (2.7 * self.stride_s))

    def body_positions(self) -> np.ndarray:
        """float64 (n_frames, 25, 3) in body axes (x forward, y left, z up), Kinect v2 order."""
        t = self.times_s()
        n = len(t)
        js = KINECT_V2
        f, lft, up = np.eye(3)
        pos = np.zeros((n, len(js), 3))
        pelvis = np.array([0.0, 0.0, 1.0])

        def put(name: str, value: np.ndarray) -> None:
            pos[:, js.index(name)] = value

        put("SpineBase", pelvis)
        put("SpineMid", pelvis + 0.25 * up)
        put("SpineShoulder", pelvis + 0.5 * up)
        put("Neck", pelvis + 0.6 * up)
        put("Head", pelvis + 0.75 * up)
        for side, sgn in (("Left", 1.0), ("Right", -1.0)):
            sh = pelvis + 0.5 * up + sgn * 0.18 * lft
            put(f"Shoulder{side}", sh)
            put(f"Elbow{side}", sh - 0.28 * up)
            put(f"Wrist{side}", sh - 0.53 * up)
            put(f"Hand{side}", sh - 0.60 * up)
            put(f"HandTip{side}", sh - 0.68 * up)
            put(f"Thumb{side}", sh - 0.60 * up + 0.04 * f)
            w = self.phase() + (0.0 if side == "Left" else np.pi)
            phi = np.radians(self.hip_amp_deg) * np.sin(w)
            kappa = np.radians(self.knee_flexion_deg(side.lower()))
            # the sway moves the whole left leg sideways (then SpineBase-HipLeft varies)
            sway = self.sway_m() if side == "Left" else np.zeros(n)
            hip_t = pelvis + sgn * self.hip_half_width_m * lft + sway[:, None] * lft
            knee = hip_t + THIGH_M * (np.sin(phi)[:, None] * f - np.cos(phi)[:, None] * up)
            shank = phi - kappa
            ankle = knee + SHANK_M * (np.sin(shank)[:, None] * f - np.cos(shank)[:, None] * up)
            put(f"Hip{side}", hip_t)
            put(f"Knee{side}", knee)
            put(f"Ankle{side}", ankle)
            put(f"Foot{side}", ankle + FOOT_M * f)
        return pos

    def camera_positions(self, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
        """Body positions mapped by x_cam = rotation @ x_body + translation."""
        return self.body_positions() @ np.asarray(rotation).T + np.asarray(translation)
