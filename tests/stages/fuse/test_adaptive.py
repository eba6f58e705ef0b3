"""kinlog's second round on the default estimator: the shrinkage of early variance estimates, the
per-joint measurement variance of the smoother from kinlog's own fused variances, and the pelvis
as a rigid bone; hand-computed cases, and the streaming form still equal to the batch form."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kinlog.errors import ParameterError
from kinlog.joints import AZURE_KINECT, KINECT_V2
from kinlog.stages.fuse import FuseParams, StreamingFuser, fuse
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse import smoother as sm
from kinlog.stages.fuse.core import cv_setup, stack
from kinlog.stages.fuse.params import CvSmootherParams, PairwiseVarianceParams
from kinlog.testing.aligned import default_mix, synth_session

# -- shrinkage toward equal weights ---------------------------------------------------------------


def test_shrink_to_mean_hand_computed() -> None:
    """Three sensors, pair counts (0,1) 10, (0,2) 20, (1,2) 30 -> n = (20, 30, 30); the
    count-weighted mean of (1, 2, 3) is 170 / 80 = 2.125; with n0 = 10:
    s0 = (20 * 1 + 10 * 2.125) / 30, s1 = (30 * 2 + 21.25) / 40, s2 = (30 * 3 + 21.25) / 40."""
    var = np.array([1.0, 2.0, 3.0])[:, None]
    counts = np.array([10.0, 20.0, 30.0])[:, None]
    out = m.shrink_to_mean(var, counts, 3, 10.0)[:, 0]
    np.testing.assert_allclose(out, [41.25 / 30, 81.25 / 40, 111.25 / 40], rtol=1e-12)
    # no samples at all: nothing to shrink toward, the input is returned
    np.testing.assert_allclose(m.shrink_to_mean(var, np.zeros_like(counts), 3, 10.0), var)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shrinkage_pulls_early_estimates_toward_equal_and_fades(seed: int) -> None:
    """Static joint, three sensors of per-axis std 1, 2, 3 cm. After 20 frames the shrunk estimate
    is the raw one pulled toward the sensors' mean by 30 / (20 + 30) (before the floor: a raw
    estimate this early can even be negative); after 3000 frames both recover the true variances."""
    rng = np.random.default_rng(seed)
    stds = np.array([0.01, 0.02, 0.03])
    x = np.zeros((3000, 3, 1, 3)) + np.array([0.1, 0.0, 2.5])
    x += stds[None, :, None, None] * rng.standard_normal(x.shape)
    valid = np.ones(x.shape[:3], bool)
    sums = m.running_sums(m.pair_moments(x, valid))
    p0, p30 = PairwiseVarianceParams(shrink_samples=0.0), PairwiseVarianceParams(shrink_samples=30.0)
    r, s = m.window_variances(sums[20], 3, p0)[:, 0], m.window_variances(sums[20], 3, p30)[:, 0]
    np.testing.assert_allclose(s, 0.4 * r + 0.6 * r.mean(), rtol=1e-9)  # equal counts: plain mean
    assert np.ptp(s) < np.ptp(r) and (s > 0).all()
    late = m.window_variances(sums[-1], 3, p30)[:, 0]
    np.testing.assert_allclose(late, 3 * stds**2, rtol=0.1)
    raw = m.window_variances(sums[-1], 3, p0)[:, 0]
    np.testing.assert_allclose(late, (3000 * raw + 30 * raw.mean()) / 3030, rtol=1e-9)  # 1 % pull


def test_shrink_parameter_is_validated() -> None:
    with pytest.raises(ParameterError, match="shrink_samples"):
        PairwiseVarianceParams(shrink_samples=-1.0)
    assert PairwiseVarianceParams(shrink_samples=0.0).shrink_samples == 0.0


# -- per-joint measurement variance of the smoother ------------------------------------------------


def test_quantize_lam_steps_are_exact_powers_of_two() -> None:
    lam = np.array([1.0, 1.09, 1.1, 2.0 ** 0.25 * 0.999, 3.0, 0.01])
    q = sm.quantize_lam(lam, 4)
    k = np.round(np.log2(q) * 4)
    np.testing.assert_allclose(np.log2(q) * 4, k, atol=1e-12)  # on the grid 2^(k/4)
    assert q[0] == 1.0 and q[1] == 1.0 and q[2] == q[3] == np.exp2(0.25)  # one cell, one float
    assert np.all(np.abs(np.log2(q / lam)) <= 0.125 + 1e-12)  # within half a step (+-9 %)


def test_adaptive_lam_is_the_running_mean_with_a_prior_on_its_schedule() -> None:
    """Constant fused variance c on every frame of joint 0: r(t) = (c n + n0 r_class) / (n + n0),
    n = frames up to the last block end; before the first block end, the class prior."""
    p = CvSmootherParams(r_every_frames=5, r_prior_frames=20.0, lam_steps_per_octave=64)
    cs = cv_setup(KINECT_V2, p, 25)
    f = 40
    c = 4 * cs.r_joint
    fvar = np.broadcast_to(c, (f, 25)).copy()
    ok = np.ones((f, 25), bool)
    ok[:, 1] = False  # joint 1 never fused: keeps its class prior
    lam = sm.adaptive_lam(fvar, ok, cs)
    np.testing.assert_array_equal(lam[:4], np.broadcast_to(sm.quantize_lam(cs.lam, 64), (4, 25)))
    for t in (4, 9, 20, 39):
        n = (t + 1) // 5 * 5
        r = (c[0] * n + 20.0 * cs.r_joint[0]) / (n + 20.0)
        assert lam[t, 0] == pytest.approx(cs.q_dt3[0] / r, rel=0.006)  # 1/64 octave grid
    np.testing.assert_array_equal(lam[:, 1], sm.quantize_lam(cs.lam[1:2], 64)[0])  # prior only
    assert lam[-1, 0] < lam[4, 0]  # the noisier joint is smoothed more (lower q / r)


def test_noisier_joint_of_a_class_is_smoothed_more() -> None:
    """Two joints of one class (hand tip and wrist), the tip 4x as noisy: with r from the data
    its lam is lower, i.e. its kernel is wider (lower centre weight)."""
    cs = cv_setup(KINECT_V2, CvSmootherParams(), 25)
    wrist, tip = KINECT_V2.joints.index("WristLeft"), KINECT_V2.joints.index("HandTipLeft")
    assert cs.classes[wrist] == cs.classes[tip]
    fvar = np.broadcast_to(cs.r_joint, (600, 25)).copy()
    fvar[:, tip] *= 4.0
    lam = sm.adaptive_lam(fvar, np.ones((600, 25), bool), cs)
    assert lam[-1, tip] < lam[-1, wrist]
    k_tip, k_wrist = sm.full_kernel(21, float(lam[-1, tip])), sm.full_kernel(21, float(lam[-1, wrist]))
    assert k_tip[10] < k_wrist[10] and np.sum(k_tip**2) < np.sum(k_wrist**2)


def test_smooth_cv_with_per_frame_lam_equals_per_run_smoothing() -> None:
    """lam changing at frame 50: frames before use the first kernel, after the second (each frame
    its own kernel, also near the change); a line is still reproduced exactly."""
    rng = np.random.default_rng(4)
    n = 100
    pos = rng.standard_normal((n, 2, 3)) * 0.01
    valid = np.ones((n, 2), bool)
    valid[70:72, 1] = False
    pos[~valid] = np.nan
    lam = np.full((n, 2), 0.5)
    lam[50:, 0] = 2.0
    out = sm.smooth_cv(pos, valid, lam, half=6)
    a = sm.smooth_cv(pos, valid, np.array([0.5, 0.5]), half=6)
    b = sm.smooth_cv(pos, valid, np.array([2.0, 0.5]), half=6)
    np.testing.assert_allclose(out[:50], a[:50], atol=1e-15, equal_nan=True)
    np.testing.assert_allclose(out[50:], b[50:], atol=1e-15, equal_nan=True)
    line = np.zeros((n, 2, 3))
    line[:, :, 0] = 0.01 * np.arange(n)[:, None]
    line[~valid] = np.nan
    np.testing.assert_allclose(sm.smooth_cv(line, valid, lam, half=6)[valid], line[valid], atol=1e-10)


def test_cv_parameters_are_validated() -> None:
    with pytest.raises(ParameterError, match="r_source"):
        CvSmootherParams(r_source="median")
    with pytest.raises(ParameterError, match="r_prior_frames"):
        CvSmootherParams(r_prior_frames=0.0)
    with pytest.raises(ParameterError, match="r_every_frames"):
        CvSmootherParams(r_every_frames=0)
    with pytest.raises(ParameterError, match="lam_steps_per_octave"):
        CvSmootherParams(lam_steps_per_octave=0)


# -- the pelvis ------------------------------------------------------------------------------------


def test_pelvis_pair_in_both_joint_sets_and_added_as_a_bone() -> None:
    for js in (KINECT_V2, AZURE_KINECT):
        a, b = sm.pelvis_pair(js.joints)
        assert js.joints[a].lower().replace("_", "") == "hipleft"
        assert js.joints[b].lower().replace("_", "") == "hipright"
        with_p = cv_setup(js, CvSmootherParams(), len(js.joints))
        without = cv_setup(js, CvSmootherParams(pelvis=False), len(js.joints))
        assert with_p.bones.shape[0] == without.bones.shape[0] + 1
        assert tuple(with_p.bones[-1]) == (a, b)
    assert sm.pelvis_pair(("a", "b")) is None
    assert cv_setup(None, CvSmootherParams(), 3).bones.shape[0] == 0  # unknown joints: no bones


def test_pelvis_width_is_held_constant() -> None:
    """The fused hip-to-hip distance varies much less with the pelvis bone than without."""
    ss = synth_session(default_mix(5), n_frames=300, seed=2)
    hl, hr = KINECT_V2.joints.index("HipLeft"), KINECT_V2.joints.index("HipRight")

    def width_sd(p: FuseParams) -> float:
        pos = fuse(ss.aligned, p).fused.positions
        return float(np.nanstd(np.linalg.norm(pos[60:, hl] - pos[60:, hr], axis=-1)))

    kp = PairwiseVarianceParams()
    assert width_sd(FuseParams()) < 0.3 * width_sd(replace(FuseParams(), pairwise_variance=replace(
        kp, cv=replace(kp.cv, pelvis=False))))


# -- streaming == batch ---------------------------------------------------------------------------


@pytest.mark.parametrize(("kw", "kin"), [({"r_every_frames": 3}, {}),
                                         ({"r_source": "class", "pelvis": False}, {}),
                                         ({"r_every_frames": 1, "lam_steps_per_octave": 1}, {}),
                                         ({}, {"state_weights": True, "shrink_samples": 0.0})])
def test_streaming_equals_batch_with_adaptive_r(kw: dict, kin: dict) -> None:
    ss = synth_session(default_mix(5), n_frames=140, seed=6)
    for i, sk in enumerate(ss.aligned.values()):  # gaps, and joint 5 unseen by all for a while
        sk.valid[30 + 4 * i:40 + 4 * i, 5] = False
        sk.positions[~sk.valid] = np.nan
    kp = PairwiseVarianceParams(window_frames=60, **kin)
    p = replace(FuseParams(), pairwise_variance=replace(kp, cv=replace(kp.cv, **kw)))
    batch = fuse(ss.aligned, p)
    st = stack(ss.aligned)
    sf = StreamingFuser(p, st.sensors, st.x.shape[2], joint_set=st.joint_set)
    got = [fr for k in range(st.x.shape[0])
           if (fr := sf.push(st.x[k], st.valid[k], st.state[k])) is not None]
    got += sf.flush()
    assert [f.index for f in got] == list(range(st.x.shape[0]))
    np.testing.assert_allclose(np.stack([f.positions for f in got]), batch.fused.positions,
                               atol=1e-9, rtol=0, equal_nan=True)
    np.testing.assert_allclose(np.stack([f.variances for f in got]), batch.weights.variances,
                               rtol=1e-9, atol=1e-15, equal_nan=True)
    np.testing.assert_array_equal(np.stack([f.state for f in got]), batch.fused.state)
    np.testing.assert_array_equal(np.stack([f.n_sensors for f in got]), batch.n_sensors)
    assert sf.n_floored == batch.summary["floored"]


def test_new_parameters_map_from_pipeline_tables() -> None:
    from kinlog.stages.fuse import params_from_dict

    p = params_from_dict({"kinlog": {"shrink_samples": 10, "cv": {"r_source": "class", "pelvis": False,
                                                                    "r_every_frames": 5}}})
    assert p.pairwise_variance.shrink_samples == 10.0 and p.pairwise_variance.cv.r_source == "class"
    assert p.pairwise_variance.cv.pelvis is False and p.pairwise_variance.cv.r_every_frames == 5
