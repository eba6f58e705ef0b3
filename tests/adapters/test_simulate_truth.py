"""The simulator's truth itself: constant bones, plausible angles, periodic gait at the set cadence,
a treadmill stance foot, the rig geometry and conventions."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.adapters.simulate import (
    FaultConfig,
    RigConfig,
    SimConfig,
    SubjectConfig,
    simulate,
)
from kinlog.adapters.simulate.body import PROPORTIONS, J, knee_angle_deg
from kinlog.adapters.simulate.rig import in_view, sensor_pose
from kinlog.joints import KINECT_V2

JS = KINECT_V2


def _bones(w: np.ndarray) -> np.ndarray:
    return np.linalg.norm(w[:, JS.bone_index[:, 0]] - w[:, JS.bone_index[:, 1]], axis=-1)


@pytest.mark.parametrize("seed,height", [(0, 1.75), (1, 1.55), (2, 1.95)])
def test_bone_lengths_constant_and_scale_with_height(seed, height):
    r = simulate(SimConfig(duration_s=10, seed=seed, subject=SubjectConfig(height_m=height)))
    bl = _bones(r.truth.world)
    assert bl.std(axis=0).max() < 1e-9
    thigh = bl[0, list(JS.bone_names).index("HipLeft-KneeLeft")]
    shank = bl[0, list(JS.bone_names).index("KneeLeft-AnkleLeft")]
    assert thigh == pytest.approx(PROPORTIONS["thigh"] * height, rel=1e-9)
    assert shank == pytest.approx(PROPORTIONS["shank"] * height, rel=1e-9)
    # every sensor's exact truth has the same bones
    for s, cam in r.sensor_truth.items():
        assert np.abs(_bones(cam) - bl[0]).max() < 1e-9, s


@pytest.mark.parametrize("seed", [0, 7])
def test_joint_angles_plausible(seed):
    r = simulate(SimConfig(duration_s=20, seed=seed, faults=FaultConfig.none()))
    w = r.truth.world
    for side in ("Left", "Right"):
        flex = 180.0 - knee_angle_deg(w, side)
        assert 0.0 <= flex.min() < 10.0  # near-straight at heel strike / mid-stance
        assert 50.0 < flex.max() < 72.0  # swing peak ~60 deg (Winter 1991)
    # head and shoulders where a 1.75 m body has them, feet on the belt
    assert np.mean(w[:, J["Head"], 1]) == pytest.approx(0.93 * 1.75, abs=0.06)
    assert np.mean(w[:, J["ShoulderLeft"], 1]) == pytest.approx(0.818 * 1.75, abs=0.06)
    low = np.minimum(w[:, J["FootLeft"], 1], w[:, J["FootRight"], 1])
    assert low.min() > 0.0 and low.max() < 0.10  # heel strike and toe-off lift the mid-foot a little
    ankle = np.minimum(w[:, J["AnkleLeft"], 1], w[:, J["AnkleRight"], 1])
    assert ankle.min() == pytest.approx(PROPORTIONS["ankle_height"] * 1.75, abs=0.01)
    # left joints on the subject's left (-z), right joints on +z, facing +x
    assert np.all(w[:, J["ShoulderLeft"], 2] < w[:, J["ShoulderRight"], 2])
    assert np.mean(w[:, J["FootLeft"], 0] - w[:, J["AnkleLeft"], 0]) > 0.05  # feet point forward


@pytest.mark.parametrize("speed,cadence", [(1.1, None), (0.8, 96.0), (1.4, 120.0)])
def test_gait_periodic_at_cadence_and_belt_speed(speed, cadence):
    sub = SubjectConfig(speed_mps=speed, cadence_spm=cadence, stride_cv=0.0)
    r = simulate(SimConfig(duration_s=30, rate_hz=30, seed=3, subject=sub, faults=FaultConfig.none()))
    w, t = r.truth.world, r.truth.t_ns * 1e-9
    f_stride = sub.cadence / 120.0
    x = w[:, J["AnkleLeft"], 0] - w[:, J["AnkleLeft"], 0].mean()
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    freqs = np.fft.rfftfreq(x.size, 1 / 30)
    assert freqs[spec.argmax()] == pytest.approx(f_stride, abs=0.05)
    # one stride later the pose repeats (no stride variability here)
    lag = int(round(30 / f_stride))
    flex = 180 - knee_angle_deg(w)
    assert np.corrcoef(flex[:-lag], flex[lag:])[0, 1] > 0.97
    # the stance foot moves backwards at belt speed (foot flat: the ankle at its lowest)
    ank = w[:, J["AnkleLeft"]]
    v = np.gradient(ank[:, 0], t)
    flat = ank[:, 1] < ank[:, 1].min() + 0.015  # about the foot-flat third of the cycle
    assert 0.25 < flat.mean() < 0.42
    assert np.mean(v[flat]) == pytest.approx(-speed, rel=0.10)
    # the pelvis stays on the treadmill
    pelvis = w[:, J["SpineBase"]]
    assert np.abs(pelvis[:, [0, 2]]).max() < 0.25


def test_stride_variability_keeps_mean_cadence():
    sub = SubjectConfig(stride_cv=0.03)
    r = simulate(SimConfig(duration_s=60, seed=4, subject=sub, faults=FaultConfig.none()))
    w = r.truth.world
    flex = 180 - knee_angle_deg(w)
    peaks = np.nonzero((flex[1:-1] > flex[:-2]) & (flex[1:-1] >= flex[2:]) & (flex[1:-1] > 45))[0]
    strides = np.diff(peaks) / 30.0
    assert strides.mean() == pytest.approx(sub.stride_time_s, rel=0.03)
    assert 0.005 < strides.std() / strides.mean() < 0.08


def test_paper_rig_geometry():
    rig = RigConfig()
    assert rig.names == ("kinect1", "kinect2", "kinect3", "kinect4", "kinect5")
    assert rig.reference_name == "kinect3"
    for p in rig.sensors:
        assert 2.0 <= p.distance_m <= 2.5 and 0.8 <= p.height_m <= 1.2
        pose = sensor_pose(p)
        R = pose.rotation
        assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
        # the camera looks at the treadmill: the centre is ahead (+z) and near the image centre
        c = pose.inverse().apply(np.array([0.0, 0.9, 0.0]))
        assert c[2] > 1.9 and abs(c[0]) < 0.15 and abs(c[1]) < 0.15
        # camera y is (nearly) world up; tilt is small
        assert R[1, 1] > 0.98
    # kinect3 directly behind looks along +x: its left (camera +x) is the subject's left (-z)
    p3 = sensor_pose(rig.sensors[2])
    left_of_subject = p3.inverse().apply(np.array([0.0, 0.9, -0.3]))
    assert left_of_subject[0] > 0.2  # seen from behind, the subject's left is the camera's left
    # kinect1 on the subject's right
    assert sensor_pose(rig.sensors[0]).translation[2] > 1.9
    assert sensor_pose(rig.sensors[4]).translation[2] < -1.9


def test_whole_body_in_view_of_every_default_sensor():
    r = simulate(SimConfig(duration_s=5, faults=FaultConfig.none()))
    for s, cam in r.sensor_truth.items():
        assert in_view(cam, r.config.rig).all(), s


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 8])
def test_other_rig_sizes(n):
    rig = RigConfig.paper(n)
    assert len(rig.sensors) == n
    r = simulate(SimConfig(duration_s=2, rig=rig, faults=FaultConfig.none()))
    assert set(r.raws) == {f"kinect{i + 1}" for i in range(n)}
    assert r.reference in r.raws
    for s, cam in r.sensor_truth.items():
        assert in_view(cam, rig).all(), s
