import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.joints import KINECT_V2
from kinlog.metrics.truth import (
    clock_offset_error_s,
    coverage,
    host_to_true,
    joint_errors,
    outlier_score,
    rms,
    transform_error,
    true_relative_transform,
    truth_in_frame,
)
from kinlog.testing.walker import Walker
from kinlog.types import Calibration, Fault, Reason, RigidTransform, Skeletons, Truth


def _truth(seed=0, offset_ref=2_000_000_000, drift_ref=5e-5):
    rng = np.random.default_rng(seed)
    w = Walker(duration_s=4)
    true_t = np.rint(w.times_s() * 1e9).astype(np.int64)
    world = w.body_positions()
    poses = {
        s: RigidTransform(Rotation.random(random_state=seed + i).as_matrix(), rng.normal(size=3))
        for i, s in enumerate(("kinect1", "kinect3"))
    }
    offs = {"kinect1": 7_000_000_000, "kinect3": offset_ref}
    drifts = {"kinect1": -3e-5, "kinect3": drift_ref}
    # sensor frames at 30 Hz with their own phase
    tt = {s: true_t[5:-5] + 12_345_678 * (i + 1) for i, s in enumerate(poses)}
    host = {s: tt[s] + offs[s] + np.rint(drifts[s] * tt[s]).astype(np.int64) for s in poses}
    n_j = len(KINECT_V2)
    truth = Truth(
        t_ns=true_t, world=world, poses=poses, clock_offset_ns=offs, clock_drift=drifts,
        faults={s: np.zeros((len(tt[s]), n_j), np.uint16) for s in poses},
        frame_faults={s: np.zeros(len(tt[s]), np.uint16) for s in poses},
        true_t_ns=tt, host_t_ns=host,
    )
    return w, truth


def test_host_to_true_inverts_the_clock_model():
    _, truth = _truth()
    for s in truth.poses:
        got = host_to_true(truth, s, truth.host_t_ns[s])
        assert np.abs(got - truth.true_t_ns[s]).max() <= 1


def test_host_to_true_closed_form_fallback():
    _, truth = _truth()
    t = Truth(**{**truth.__dict__, "host_t_ns": {}, "true_t_ns": {}})
    got = host_to_true(t, "kinect3", truth.host_t_ns["kinect3"])
    assert np.abs(got - truth.true_t_ns["kinect3"]).max() <= 2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_truth_in_reference_frame_and_rmse(seed):
    w, truth = _truth(seed)
    ref = "kinect3"
    host = truth.host_t_ns[ref]
    tr = truth_in_frame(truth, ref, host)
    # direct: the walker at the sensor frames' true times, mapped world -> ref frame
    idx = np.rint(truth.true_t_ns[ref] / 1e9 * w.rate_hz).astype(int)
    frac = truth.true_t_ns[ref] / 1e9 * w.rate_hz - idx
    assert np.abs(frac).max() < 0.5
    world_interp = truth_at_lin(truth, truth.true_t_ns[ref])
    np.testing.assert_allclose(tr, truth.poses[ref].inverse().apply(world_interp), atol=1e-9)
    # an estimate 1 cm off along the frame's x axis: RMSE 1 cm; coverage counts valid joint-frames
    est = tr + np.array([0.01, 0, 0])
    sk = Skeletons.from_positions("fused", host, est, ref)
    sk.valid[:, 0] = False
    assert rms(joint_errors(sk, tr)) == pytest.approx(0.01, abs=1e-9)
    assert coverage(sk) == pytest.approx(24 / 25)


def truth_at_lin(truth, t):
    x = truth.t_ns
    flat = truth.world.reshape(len(x), -1)
    return np.stack([np.interp(t, x, flat[:, c]) for c in range(flat.shape[1])], 1).reshape(len(t), -1, 3)


def test_outlier_precision_recall_hand_counted():
    reason = np.array([[Reason.OK, Reason.SIGMA3, Reason.MISSING],
                       [Reason.REGION, Reason.OK, Reason.SMALL_CLUSTER],
                       [Reason.OK, Reason.OK, Reason.OK]], dtype=np.uint8)
    faults = np.array([[Fault.SPIKE, Fault.OCCLUDED_SNAP, Fault.SPIKE],
                       [Fault.NONE, Fault.NONE, Fault.OCCLUDED_DRIFT],
                       [Fault.LEG_SWAP, Fault.NONE, Fault.SPIKE]], dtype=np.uint16)
    sc = outlier_score(reason, faults)
    # called: (0,1) (1,0) (1,2); true gross among present: (0,0) (0,1) (2,2); (0,2) is missing
    assert (sc.tp, sc.fp, sc.fn) == (1, 2, 2)
    assert sc.precision == pytest.approx(1 / 3) and sc.recall == pytest.approx(1 / 3)


def test_transform_error_known():
    true = RigidTransform(Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.array([1.0, 2.0, 0.5]))
    est = RigidTransform(Rotation.from_euler("zx", [30, 10], degrees=True).as_matrix(), np.array([1.03, 2.0, 0.54]))
    ang, tr = transform_error(est, true)
    assert ang == pytest.approx(10.0, abs=1e-9)
    assert tr == pytest.approx(0.05, abs=1e-12)


def test_true_relative_transform_maps_sensor_to_reference():
    _, truth = _truth(4)
    rel = true_relative_transform(truth, "kinect1", "kinect3")
    x = np.random.default_rng(0).normal(size=(10, 3))
    world = truth.poses["kinect1"].apply(x)
    np.testing.assert_allclose(rel.apply(x), truth.poses["kinect3"].inverse().apply(world), atol=1e-12)


@pytest.mark.parametrize("err_ms", [0.0, 5.0, -40.0])
def test_clock_offset_error(err_ms):
    _, truth = _truth(drift_ref=0.0)
    t = Truth(**{**truth.__dict__, "clock_drift": {"kinect1": 0.0, "kinect3": 0.0}})
    host1 = t.true_t_ns["kinect1"] + t.clock_offset_ns["kinect1"]
    t.host_t_ns["kinect1"] = host1
    t.host_t_ns["kinect3"] = t.true_t_ns["kinect3"] + t.clock_offset_ns["kinect3"]
    true_off = t.clock_offset_ns["kinect1"] - t.clock_offset_ns["kinect3"]
    cal = Calibration("kinect1", "kinect3", RigidTransform.identity(), np.zeros(25), "test",
                      clock_offset_ns=int(true_off - err_ms * 1e6))
    # estimate too small an offset -> reference time too late by err
    assert clock_offset_error_s(t, cal, host1) == pytest.approx(err_ms / 1e3, abs=1e-6)
