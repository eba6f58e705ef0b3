"""The reference comparison on analytic cases: a known clock offset and transform are
recovered exactly, errors and pairings have hand-computed answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.errors import InputError
from kinlog.joints import KINECT_V2
from kinlog.metrics.gait_events import StrideTable
from kinlog.metrics.reference import (
    ReferenceSeries,
    align_reference,
    gait_agreement,
    joint_errors,
    pair_strides,
    reference_gait,
    reference_skeletons,
)
from kinlog.stages.align.params import TimeSyncParams
from kinlog.testing.walker import Walker
from kinlog.types import RigidTransform, Skeletons

JS = KINECT_V2
R_CAM = Rotation.from_euler("xyz", [-90, 0, 90], degrees=True).as_matrix()
LAB = RigidTransform(Rotation.from_euler("zyx", [20.0, 5.0, -8.0], degrees=True).as_matrix(),
                     np.array([0.5, 1.0, -2.0]))
OFFSET_NS = 213_000_000


def _pair(duration_s: float = 20.0, noise_m: float = 0.0):
    kw = dict(duration_s=duration_s, stride_s=1.1, phase_wobble_rad=0.6)
    w30, w100 = Walker(rate_hz=30.0, **kw), Walker(rate_hz=100.0, **kw)
    target = Skeletons.from_positions("fused", w30.t_ns(), w30.camera_positions(R_CAM, [0.3, 0.1, 2.5]), "kinect3", JS)
    cam100 = w100.camera_positions(R_CAM, [0.3, 0.1, 2.5])
    cam100 = cam100 + np.random.default_rng(0).normal(0.0, noise_m, cam100.shape)
    ref = ReferenceSeries(w100.t_ns(1_000_000_000 + OFFSET_NS), LAB.apply(cam100), np.ones(cam100.shape[:2], bool),
                          tuple(JS.joints), "analytic")
    return target, ref


def test_known_clock_and_transform_are_recovered():
    # 1 mm of marker noise (noise-free pairs leave the robust fit no residual scale)
    target, ref = _pair(noise_m=0.001)
    rsk = reference_skeletons(ref, JS)
    al = align_reference(rsk, target, timesync=TimeSyncParams(tracked_only=False, search_center_s=0.1))
    assert al.clock.offset_ns == pytest.approx(OFFSET_NS, abs=1e6)  # 1 ms
    inv = LAB.inverse()
    ang = np.degrees(Rotation.from_matrix(al.transform.rotation.T @ inv.rotation).magnitude())
    assert ang < 0.05 and np.linalg.norm(al.transform.translation - inv.translation) < 3e-3
    e = joint_errors(target, al.on_timeline)
    assert e["rmse_m"] < 2.5e-3 and max(e["per_joint_bias_m"].values()) < 1e-3


def test_given_clock_and_transform_give_zero_error():
    target, ref = _pair()
    al = align_reference(reference_skeletons(ref, JS), target, clock_offset_ns=OFFSET_NS, transform=LAB.inverse())
    assert al.clock_method == "given" and al.transform_method == "given"
    assert joint_errors(target, al.on_timeline)["rmse_m"] < 2e-4  # linear interpolation of 100 Hz only
    g = gait_agreement(target, reference_gait(reference_skeletons(ref, JS), al))
    assert g["stride_time_s"]["n"] >= 25
    assert abs(g["stride_time_s"]["mean_diff"]) < 0.002 and abs(g["step_length_m"]["mean_diff"]) < 0.002
    assert g["knee_flexion_curve_rmse_deg"]["rmse_mean"] < 0.5


def test_joint_errors_bias_and_rmse_by_hand():
    t = np.array([0, 1, 2, 3], dtype=np.int64)
    truth = np.zeros((4, len(JS), 3))
    sk = Skeletons.from_positions("x", t, truth + np.array([0.03, 0.0, 0.04]), "f", JS)  # 5 cm constant error
    ref = Skeletons.from_positions("r", t, truth, "f", JS)
    e = joint_errors(sk, ref)
    assert e["rmse_m"] == pytest.approx(0.05) and e["per_joint_bias_m"]["KneeLeft"] == pytest.approx(0.05)
    with pytest.raises(InputError, match="timeline"):
        joint_errors(sk, ref.with_(t_ns=t + 1))


def test_reference_joints_by_name():
    names = ("KneeLeft", "MarkerX", "AnkleLeft")
    pos = np.arange(2 * 3 * 3, dtype=float).reshape(2, 3, 3)
    valid = np.array([[True, True, False], [True, True, True]])
    sk = reference_skeletons(ReferenceSeries(np.array([0, 10]), pos, valid, names), JS)
    np.testing.assert_array_equal(sk.positions[1, JS.index("KneeLeft")], pos[1, 0])
    np.testing.assert_array_equal(sk.positions[1, JS.index("AnkleLeft")], pos[1, 2])
    assert not sk.valid[0, JS.index("AnkleLeft")] and not sk.valid[:, JS.index("Head")].any()
    with pytest.raises(InputError, match="no joint of the reference"):
        reference_skeletons(ReferenceSeries(np.array([0, 10]), pos, valid, ("a", "b", "c")), JS)
    with pytest.raises(InputError, match="shapes"):
        ReferenceSeries(np.array([0, 10, 20]), pos, valid, names)


def test_pair_strides_same_side_nearest_once():
    def table(sides, starts):
        n = len(sides)
        return StrideTable(np.array(sides), np.array(starts, dtype=np.int64) * 1_000_000,
                           np.zeros(n, np.int64), {})

    a = table(["left", "right", "left", "left"], [0, 550, 1100, 1150])
    b = table(["left", "right", "right", "left"], [30, 560, 2000, 1120])
    ia, ib = pair_strides(a, b, max_s=0.2)
    assert list(zip(ia.tolist(), ib.tolist(), strict=True)) == [(0, 0), (1, 1), (2, 3)]
