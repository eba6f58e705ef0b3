"""kinlog's post-fusion steps: the windowed constant-velocity smoother against the analytic
steady-state RTS variance, nothing filled across gaps, the bone-length projection, and the
streaming form equal to the batch form with its lag."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kinlog.errors import ParameterError
from kinlog.joints import AZURE_KINECT, KINECT_V2
from kinlog.stages.fuse import FuseParams, StreamingFuser, fuse, params_from_dict
from kinlog.stages.fuse import smoother as sm
from kinlog.stages.fuse.core import stack
from kinlog.stages.fuse.params import CvSmootherParams, PairwiseVarianceParams
from kinlog.testing.aligned import default_mix, synth_session

F = np.array([[1.0, 1.0], [0.0, 1.0]])
QB = np.array([[1.0 / 3.0, 0.5], [0.5, 1.0]])


def _steady_state_rts(lam: float) -> tuple[float, float]:
    """Filtered and smoothed steady-state position variance of the CV model, r = 1, Q = lam QB
    (plain Riccati and RTS recursions, iterated to convergence)."""
    q = lam * QB
    p = np.eye(2)
    for _ in range(2000):
        pp = F @ p @ F.T + q
        k = pp[:, :1] / (pp[0, 0] + 1.0)
        p = pp - k @ pp[:1, :]
    pp = F @ p @ F.T + q
    g = p @ F.T @ np.linalg.inv(pp)
    ps = p.copy()
    for _ in range(2000):
        ps = p + g @ (ps - pp) @ g.T
    return float(p[0, 0]), float(ps[0, 0])


def _cv_trajectory(n: int, lam: float, r: float, rng: np.random.Generator) -> np.ndarray:
    """Positions (n,) of the CV model driven by white acceleration (Q = lam r QB), exact."""
    chol = np.linalg.cholesky(lam * r * QB)
    s = np.zeros(2)
    out = np.empty(n)
    w = rng.standard_normal((n, 2)) @ chol.T
    for k in range(n):
        s = F @ s + w[k]
        out[k] = s[0]
    return out


@pytest.mark.parametrize("lam", [0.1, 0.74, 5.0])
def test_smoother_reaches_the_steady_state_rts_variance(lam: float) -> None:
    """Noise reduction of the full-window smoother = the analytic steady-state RTS smoother's."""
    rng = np.random.default_rng(7)
    r = 1e-4
    n = 6000
    truth = np.stack([_cv_trajectory(n, lam, r, rng) for _ in range(6)], axis=1).reshape(n, 2, 3)
    y = truth + np.sqrt(r) * rng.standard_normal(truth.shape)
    out = sm.smooth_cv(y, np.ones((n, 2), bool), np.full(2, lam), half=30)
    mse = np.mean((out[40:-40] - truth[40:-40]) ** 2)
    p_filt, p_smooth = _steady_state_rts(lam)
    assert p_smooth < p_filt < 1.0
    assert mse / r == pytest.approx(p_smooth, rel=0.06)


def test_constant_velocity_noise_reduction_is_the_kernel_energy() -> None:
    """A straight line at constant speed is reproduced exactly (sum k = 1, sum u k_u = 0), so only
    the noise remains, with variance r sum k^2; for lam = 0.74 and H = 10 that is about 0.21 r."""
    k = sm.full_kernel(21, 0.74)
    u = np.arange(-10, 11)
    assert k.sum() == pytest.approx(1.0, abs=1e-12) and (k * u).sum() == pytest.approx(0.0, abs=1e-12)
    rng = np.random.default_rng(3)
    n = 20000
    t = np.arange(n, dtype=float)
    truth = np.zeros((n, 1, 3))
    truth[:, 0, 0] = 0.5 + 0.004 * t  # 12 cm/s at 30 Hz
    truth[:, 0, 2] = 2.5 - 0.002 * t
    r = 2.25e-4
    y = truth + np.sqrt(r) * rng.standard_normal(truth.shape)
    out = sm.smooth_cv(y, np.ones((n, 1), bool), np.full(1, 0.74), half=10)
    assert np.mean((out[10:-10] - truth[10:-10]) ** 2) / r == pytest.approx(np.sum(k**2), rel=0.03)
    assert 0.1 < np.sum(k**2) < 0.3


def test_partial_windows_reproduce_lines_and_nothing_is_filled() -> None:
    n = 80
    t = np.arange(n, dtype=float)
    pos = np.zeros((n, 2, 3))
    pos[:, 0, 0] = 1.0 + 0.01 * t
    pos[:, 1, 1] = -0.3 + 0.02 * t
    valid = np.ones((n, 2), bool)
    valid[30:33, 0] = False  # short gap
    valid[50:75, 1] = False  # long gap (> 2H)
    valid[78, 1] = False  # frame 79 alone in its window with 76, 77 -> still >= 2 samples
    pos[~valid] = np.nan
    out = sm.smooth_cv(pos, valid, np.array([0.74, 0.74]), half=10)
    np.testing.assert_allclose(out[valid], pos[valid], atol=1e-10)  # a line: exact, also one-sided
    assert np.isnan(out[~valid]).all()


def test_influence_ends_at_the_half_window() -> None:
    rng = np.random.default_rng(1)
    pos = rng.standard_normal((60, 1, 3)) * 0.01
    valid = np.ones((60, 1), bool)
    base = sm.smooth_cv(pos, valid, np.array([1.0]), half=10)
    far = pos.copy()
    far[41] += 1.0  # 11 frames after frame 30
    near = pos.copy()
    near[40] += 1.0  # 10 frames after
    assert np.array_equal(sm.smooth_cv(far, valid, np.array([1.0]), half=10)[30], base[30])
    assert not np.allclose(sm.smooth_cv(near, valid, np.array([1.0]), half=10)[30], base[30])


def test_lone_sample_is_kept_not_smoothed() -> None:
    pos = np.full((30, 1, 3), np.nan)
    valid = np.zeros((30, 1), bool)
    valid[15] = True
    pos[15] = [0.1, 0.2, 2.5]
    out = sm.smooth_cv(pos, valid, np.array([1.0]), half=5)
    np.testing.assert_array_equal(out[15], pos[15])
    assert np.isnan(out[~valid[:, 0]]).all()


def test_fused_gap_stays_missing_through_fuse() -> None:
    ss = synth_session(default_mix(3), n_frames=200, seed=5)
    for sk in ss.aligned.values():  # no sensor sees joint 7 for 40 frames
        sk.valid[60:100, 7] = False
        sk.positions[60:100, 7] = np.nan
    res = fuse(ss.aligned, FuseParams())
    avg = fuse(ss.aligned, FuseParams(method="average"))
    assert not res.fused.valid[60:100, 7].any() and np.isnan(res.fused.positions[60:100, 7]).all()
    np.testing.assert_array_equal(res.fused.valid, avg.fused.valid)  # coverage equal to the average's


# -- bone lengths ---------------------------------------------------------------------------------

def test_projection_restores_bone_lengths_and_respects_variances() -> None:
    rng = np.random.default_rng(2)
    bones = KINECT_V2.bone_index
    groups = sm.bone_groups(bones)
    for g in groups:  # no joint twice in a group
        joints = bones[g].ravel()
        assert joints.size == np.unique(joints).size
    true = rng.standard_normal((1, 25, 3)) * 0.3
    ln_true, _ = sm.bone_lengths(true, np.ones((1, 25), bool), bones)
    noisy = true + 0.01 * rng.standard_normal(true.shape)
    var = np.ones((1, 25))
    out = sm.project_bones(noisy, np.ones((1, 25), bool), var, ln_true, bones, groups, 50)
    ln_out, _ = sm.bone_lengths(out, np.ones((1, 25), bool), bones)
    np.testing.assert_allclose(ln_out, ln_true, atol=1e-6)
    # a joint known far better than its neighbour hardly moves: SpineBase vs SpineMid only
    two = np.zeros((1, 25, 3))
    two[0, 1, 1] = 0.3  # SpineMid 30 cm above SpineBase; target 27 cm
    valid = np.zeros((1, 25), bool)
    valid[0, :2] = True
    var = np.ones((1, 25))
    var[0, 0] = 1e-6
    tgt = np.full((1, bones.shape[0]), np.nan)
    tgt[0, 0] = 0.27
    out = sm.project_bones(two, valid, var, tgt, bones, groups, 1)
    assert abs(out[0, 0, 1]) < 1e-6 and out[0, 1, 1] == pytest.approx(0.27, abs=1e-6)
    np.testing.assert_array_equal(out[0, 2:], two[0, 2:])  # invalid joints untouched


def test_joint_classes_cover_both_joint_sets() -> None:
    for js in (KINECT_V2, AZURE_KINECT):
        cls = sm.joint_classes(js.joints)
        assert set(cls.tolist()) == set(range(len(sm.CLASSES)))
    names = dict(zip(AZURE_KINECT.joints, sm.joint_classes(AZURE_KINECT.joints), strict=True))
    assert sm.CLASSES[names["CLAVICLE_LEFT"]] == "trunk" and sm.CLASSES[names["SHOULDER_LEFT"]] == "arm"
    assert sm.CLASSES[names["THUMB_RIGHT"]] == "hand" and sm.CLASSES[names["FOOT_LEFT"]] == "foot"
    names = dict(zip(KINECT_V2.joints, sm.joint_classes(KINECT_V2.joints), strict=True))
    assert sm.CLASSES[names["SpineShoulder"]] == "trunk" and sm.CLASSES[names["KneeRight"]] == "knee"


# -- streaming == batch ---------------------------------------------------------------------------

@pytest.mark.parametrize(("seed", "kw"), [(0, {}), (1, {"half_window": 4, "bone_window_frames": 30}),
                                          (2, {"bones": False})])
def test_streaming_equals_batch_with_lag(seed: int, kw: dict) -> None:
    ss = synth_session(default_mix(5), n_frames=160, seed=seed)
    for i, sk in enumerate(ss.aligned.values()):  # gaps, one where no sensor sees joint 3
        sk.valid[40 + 5 * i:48 + 5 * i, 3] = False
        sk.positions[~sk.valid] = np.nan
    p = FuseParams(pairwise_variance=PairwiseVarianceParams(cv=replace(CvSmootherParams(), **kw)))
    batch = fuse(ss.aligned, p)
    st = stack(ss.aligned)
    sf = StreamingFuser(p, st.sensors, st.x.shape[2], joint_set=st.joint_set)
    got = []
    for k in range(st.x.shape[0]):
        fr = sf.push(st.x[k], st.valid[k], st.state[k], t_ns=int(st.t_ns[k]))
        assert (fr is None) == (k < sf.lag)
        if fr is not None:
            assert fr.index == k - sf.lag
            got.append(fr)
    got += sf.flush()
    assert len(got) == st.x.shape[0]
    pos = np.stack([f.positions for f in got])
    np.testing.assert_array_equal(np.stack([f.valid for f in got]), batch.fused.valid)
    np.testing.assert_allclose(pos, batch.fused.positions, atol=1e-9, rtol=0, equal_nan=True)
    np.testing.assert_allclose(np.stack([f.weights for f in got]), batch.weights.weights, atol=1e-12)
    assert not np.allclose(pos[batch.fused.valid], fuse(ss.aligned, replace(p, pairwise_variance=replace(
        p.pairwise_variance, smoother="none"))).fused.positions[batch.fused.valid], atol=1e-4)  # the smoother acted


def test_smoother_parameters_are_validated_and_read_from_toml_tables() -> None:
    p = params_from_dict({"pairwise_variance": {"smoother": "cv", "cv": {"half_window": 6, "q_foot": 8}}})
    assert p.pairwise_variance.cv.half_window == 6 and p.pairwise_variance.cv.q_foot == 8.0
    with pytest.raises(ParameterError, match="pairwise_variance.smoother"):
        PairwiseVarianceParams(smoother="kalman")
    with pytest.raises(ParameterError, match="half_window"):
        CvSmootherParams(half_window=31)
    with pytest.raises(ParameterError, match="q_hand"):
        CvSmootherParams(q_hand=0.0)
    with pytest.raises(ParameterError, match="bone_window_frames"):
        CvSmootherParams(bone_window_frames=0)


@pytest.mark.parametrize(("window", "every"), [(30, 7), (40, 10), (25, 1)])
def test_streaming_equals_batch_with_block_updates(window: int, every: int) -> None:
    """Variances re-estimated every ``update_every`` frames after the window has filled (the
    window rounded to whole blocks): the same schedule in both forms."""
    ss = synth_session(default_mix(4), n_frames=130, seed=11)
    p = FuseParams(pairwise_variance=PairwiseVarianceParams(window_frames=window, update_every=every))
    batch = fuse(ss.aligned, p)
    st = stack(ss.aligned)
    sf = StreamingFuser(p, st.sensors, st.x.shape[2])
    got = [fr for k in range(st.x.shape[0]) if (fr := sf.push(st.x[k], st.valid[k], st.state[k])) is not None]
    got += sf.flush()
    np.testing.assert_allclose(np.stack([f.variances for f in got]), batch.weights.variances,
                               rtol=1e-9, atol=1e-15, equal_nan=True)
    np.testing.assert_allclose(np.stack([f.positions for f in got]), batch.fused.positions,
                               atol=1e-9, rtol=0, equal_nan=True)
    # between updates the estimate is held
    if every > 1:
        w = (window // every) * every
        var = batch.weights.variances
        blk = var[w + every: w + 2 * every]  # frames after the block ending at w + every - 1
        np.testing.assert_array_equal(np.isnan(blk), np.isnan(np.broadcast_to(blk[0], blk.shape)))
        np.testing.assert_allclose(blk[:-1], np.broadcast_to(blk[0], blk[:-1].shape), equal_nan=True)
