"""Fuse stage: estimators against known variances, renormalisation, missing joints, cross-view
consistency, streaming == batch, leave-one-out, and accuracy on synthetic sessions with truth."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from kinlog.errors import EmptyInputError, ParameterError, StageError
from kinlog.stages.fuse import (
    METHODS,
    FuseParams,
    StreamingFuser,
    fuse,
    fuse_leave_one_out,
    params_from_dict,
)
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse.consensus import cross_view_check, masked_median
from kinlog.stages.fuse.core import stack
from kinlog.stages.fuse.params import ConsensusParams, PairwiseVarianceParams
from kinlog.testing.aligned import SynthSensor, default_mix, rmse, synth_session
from kinlog.types import Skeletons, TrackingState

T, INFERRED = TrackingState.TRACKED, TrackingState.INFERRED


def _series(x: np.ndarray, name: str, state: np.ndarray | None = None) -> Skeletons:
    t = np.arange(x.shape[0], dtype=np.int64) * 33_333_333
    return Skeletons.from_positions(name, t, x, frame="kinect3", state=state)


def _static(stds: list[float], n: int, seed: int, centre=(0.0, 0.0, 0.0), biases=None) -> tuple[dict, np.ndarray]:
    """Static truth, isotropic noise of per-axis std ``stds[i]``: 3-D variance 3 std^2."""
    rng = np.random.default_rng(seed)
    truth = np.broadcast_to(np.asarray(centre, float), (n, 2, 3)).copy()
    truth[:, 1] += 0.3
    out = {}
    for i, s in enumerate(stds):
        b = np.zeros(3) if biases is None else np.asarray(biases[i])
        out[f"kinect{i + 1}"] = _series(truth + b + s * rng.standard_normal(truth.shape), f"kinect{i + 1}")
    return out, truth


# -- parameters ----------------------------------------------------------------------------

def test_params_from_dict_nested_and_unknown_keys() -> None:
    p = params_from_dict({"method": "average", "consensus": {"max_dev_m": 0.2},
                          "pairwise_variance": {"window_frames": 30}})
    assert p.method == "average" and p.consensus.max_dev_m == 0.2 and p.pairwise_variance.window_frames == 30
    with pytest.raises(ParameterError, match="fuse.bogus"):
        params_from_dict({"bogus": 1})
    with pytest.raises(ParameterError, match="fuse.pairwise_variance.windw"):
        params_from_dict({"pairwise_variance": {"windw": 3}})
    with pytest.raises(ParameterError, match="fuse.kinlog.windw"):  # the old name: named as written
        params_from_dict({"kinlog": {"windw": 3}})
    with pytest.raises(ParameterError, match="method"):
        params_from_dict({"method": "median"})
    with pytest.raises(ParameterError, match="window_frames"):
        params_from_dict({"kinlog": {"window_frames": 1}})
    with pytest.raises(ParameterError, match="must be true or false"):
        params_from_dict({"consensus": {"enabled": 1}})


# -- variance estimators recover known variances ------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kinlog_pairwise_recovers_variances_with_bias_far_from_origin(seed: int) -> None:
    stds = [0.006, 0.012, 0.02, 0.01, 0.03]
    biases = [(0.02, 0, 0), (0, -0.015, 0.01), (0, 0, 0), (-0.01, 0, 0.02), (0.0, 0.03, 0)]
    aligned, _ = _static(stds, 3000, seed, centre=(0.3, 0.2, 2.5), biases=biases)
    st = stack(aligned)
    # the whole series around frame 1500; the estimator itself, without the shrinkage
    p = PairwiseVarianceParams(window_frames=3000, centered=True, shrink_samples=0.0)
    var, _ = m.pairwise_variances(st.x, st.valid, p, 1e-9)
    est = var[1500, :, 0]
    true = 3 * np.square(stds)
    np.testing.assert_allclose(est, true, rtol=0.12)


def test_kinlog_three_sensors_exact_solution() -> None:
    """With three sensors the pair equations are square: s1 = (v12 + v13 - v23) / 2, etc."""
    v = np.array([5.0, 4.0, 3.0])[None, :, None] * 1e-4  # v12, v13, v23
    sol = m.solve_pairs(v, np.ones_like(v), 3, PairwiseVarianceParams(prior_weight=1e-12))[0, :, 0]
    np.testing.assert_allclose(sol, np.array([3.0, 2.0, 1.0]) * 1e-4, rtol=1e-6)


def test_kinlog_two_sensors_split_evenly() -> None:
    v = np.array([4e-4])[None, :, None]
    sol = m.solve_pairs(v, np.ones_like(v), 2, PairwiseVarianceParams())[0, :, 0]
    np.testing.assert_allclose(sol, [2e-4, 2e-4], rtol=1e-3)


def test_kinlog_window_follows_a_noise_change() -> None:
    """A sensor whose noise quadruples in the second half: the windowed estimate follows."""
    n = 1200
    rng = np.random.default_rng(5)
    truth = np.zeros((n, 1, 3)) + [0, 0, 2.5]
    std = np.where(np.arange(n) < n // 2, 0.01, 0.04)[:, None, None]
    aligned = {
        "kinect1": _series(truth + std * rng.standard_normal(truth.shape), "kinect1"),
        "kinect2": _series(truth + 0.01 * rng.standard_normal(truth.shape), "kinect2"),
        "kinect3": _series(truth + 0.01 * rng.standard_normal(truth.shape), "kinect3"),
    }
    st = stack(aligned)
    var, _ = m.pairwise_variances(st.x, st.valid, PairwiseVarianceParams(window_frames=90, shrink_samples=0.0), 1e-9)
    early, late = var[100:500, 0, 0].mean(), var[700:1100, 0, 0].mean()
    assert early == pytest.approx(3e-4, rel=0.2)
    assert late == pytest.approx(3 * 0.04**2, rel=0.2)


def test_awf_paper_recovers_variances_near_origin() -> None:
    """The paper's estimator works when coordinates have (near) zero mean and no bias."""
    stds = [0.01, 0.02, 0.03]
    aligned, _ = _static(stds, 20000, 3, centre=(0.0, 0.0, 0.0))
    st = stack(aligned)
    var, _ = m.awf_paper_variances(st.x[:, :, :1], st.valid[:, :, :1], 1e-12)
    np.testing.assert_allclose(var[-1, :, 0], 3 * np.square(stds), rtol=0.15)


def test_awf_paper_breaks_at_kinect_depth_with_a_small_bias() -> None:
    """Measure first: at z = 2.5 m, a 1 cm bias between sensors enters R_ii - R_ij as ~2.5 cm x
    1 cm = 2.5e-2 m^2 per axis pair: two orders above the variances (1e-4 to 1e-3 m^2)."""
    stds = [0.01, 0.02, 0.03]
    biases = [(0, 0, 0.01), (0, 0, 0.0), (0, 0, -0.01)]
    aligned, _ = _static(stds, 5000, 4, centre=(0.0, 0.0, 2.5), biases=biases)
    st = stack(aligned)
    var, nf = m.awf_paper_variances(st.x, st.valid, 1e-6)
    true = 3 * np.square(stds)
    paper = var[-1, :, 0]
    assert np.max(np.abs(paper - true) / true) > 10  # off by more than 10x ...
    assert nf > 0  # ... and negative for the sensor biased towards the camera (floored)
    kin, _ = m.pairwise_variances(st.x, st.valid, PairwiseVarianceParams(window_frames=5000), 1e-9)
    np.testing.assert_allclose(kin[2500, :, 0], true, rtol=0.15)  # pairwise differences do not care


def test_awf_paper_matches_hand_computed_eqs_17_19() -> None:
    x = np.array([[[1.0, 0, 0]], [[2.0, 0, 0]], [[3.0, 0, 0]]])  # sensor 1, 3 frames
    y = np.array([[[1.5, 0, 0]], [[np.nan, 0, 0]], [[2.0, 0, 0]]])  # sensor 2, frame 2 an outlier
    a = {"kinect1": _series(x, "kinect1"), "kinect2": _series(y, "kinect2")}
    st = stack(a)
    var, _ = m.awf_paper_variances(st.x, st.valid, 1e-12)
    # k = 3: R11 = (1 + 4 + 9)/3, R22 = (2.25 + 4)/2, R12 = (1.5 + 6)/2 (l = 2 frames)
    assert var[2, 0, 0] == pytest.approx(14 / 3 - 3.75)
    assert var[2, 1, 0] == pytest.approx(3.125 - 3.75 if 3.125 - 3.75 > 1e-12 else 1e-12)


def test_confidence_weights_follow_tracking_state() -> None:
    x = np.zeros((1, 1, 3))
    a = {"kinect1": _series(x + [0, 0, 1.0], "kinect1", state=np.array([[T]])),
         "kinect2": _series(x + [0, 0, 2.0], "kinect2", state=np.array([[INFERRED]]))}
    r = fuse(a, FuseParams(method="confidence"))
    w = 1.0 / 1.2
    assert r.weights.weights[0, :, 0] == pytest.approx([w, 0.2 * w])
    assert r.fused.positions[0, 0, 2] == pytest.approx(w * 1.0 + 0.2 * w * 2.0)


# -- renormalisation, missing joints, floors ----------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_weights_renormalised_and_unseen_joint_missing(method: str) -> None:
    ss = synth_session({f"kinect{i}": SynthSensor(std_m=0.01 * i, missing_frac=0.2) for i in (1, 2, 3)},
                       n_frames=200, seed=7)
    a = dict(ss.aligned)
    # joint 4 seen by nobody in frames 50-59; sensor kinect3 sees nothing of joint 5
    for s, sk in a.items():
        pos, val = sk.positions.copy(), sk.valid.copy()
        pos[50:60, 4], val[50:60, 4] = np.nan, False
        if s == "kinect3":
            pos[:, 5], val[:, 5] = np.nan, False
        a[s] = sk.with_(positions=pos, valid=val)
    r = fuse(a, FuseParams(method=method, sensor="kinect1"))
    w = r.weights.weights
    st = stack(a)
    used = w > 0
    assert not (used & ~st.valid).any()  # never weights an invalid sample
    tot = w.sum(axis=1)
    np.testing.assert_allclose(tot[r.fused.valid], 1.0, atol=1e-12)
    assert np.all(tot[~r.fused.valid] == 0)
    assert not r.fused.valid[50:60, 4].any() and np.isnan(r.fused.positions[50:60, 4]).all()
    if method != "single":
        assert r.fused.valid.mean() > 0.95  # any sensor's sample is used
        np.testing.assert_array_equal(r.n_sensors, used.sum(axis=1))


def test_floored_variances_are_counted() -> None:
    aligned, _ = _static([0.01, 0.02, 0.03], 500, 4, centre=(0, 0, 2.5),
                         biases=[(0, 0, 0.01), (0, 0, 0), (0, 0, -0.01)])
    r = fuse(aligned, FuseParams(method="awf-paper"))
    assert r.summary["floored"] > 0
    assert np.nanmin(r.weights.variances) >= 1e-6


def test_bad_inputs() -> None:
    with pytest.raises(EmptyInputError):
        fuse({}, FuseParams())
    x = np.zeros((3, 1, 3))
    a = {"kinect1": _series(x, "kinect1"), "kinect2": _series(x[:2], "kinect2")}
    with pytest.raises(StageError, match="kinect2"):
        fuse(a, FuseParams())
    with pytest.raises(ParameterError, match="kinect7"):
        fuse({"kinect1": _series(x, "kinect1")}, FuseParams(method="single", sensor="kinect7"))


# -- cross-view consistency -----------------------------------------------------------------

def test_masked_median_matches_nanmedian(rng: np.random.Generator) -> None:
    x = rng.normal(size=(50, 5, 4, 3))
    v = rng.random((50, 5, 4)) > 0.3
    xn = np.where(v[..., None], x, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices
        ref = np.nanmedian(xn, axis=1)
    np.testing.assert_array_equal(masked_median(x, v), ref)


def test_cross_view_rejects_a_mistracked_arm_among_three() -> None:
    """The NTU case: one camera places the arm 45 cm off, consistently: rejected every frame."""
    mix = {"kinect1": SynthSensor(std_m=0.01), "kinect2": SynthSensor(std_m=0.01, mistrack_arm_m=0.45),
           "kinect3": SynthSensor(std_m=0.01)}
    ss = synth_session(mix, n_frames=300, seed=11)
    r = fuse(ss.aligned, FuseParams())
    arm = [4, 5, 6, 7, 21, 22]
    assert r.cross_view[:, 1, arm].mean() > 0.99
    assert r.cross_view[:, [0, 2]].mean() < 0.001
    assert r.cross_view[:, 1, [0, 1, 2, 3]].mean() < 0.001
    assert rmse(r.fused, ss.truth) < 0.015
    avg = fuse(ss.aligned, FuseParams(method="average"))
    assert rmse(avg.fused, ss.truth) > 0.05


def test_cross_view_two_sensors() -> None:
    x = np.zeros((1, 2, 1, 3))
    x[0, 1, 0] = [0.5, 0, 0]
    v = np.ones((1, 2, 1), bool)
    rej, amb = cross_view_check(x, v, np.array([[[T], [INFERRED]]], np.uint8), ConsensusParams())
    assert not rej.any() and amb[0, 0]  # default: keep both, flag
    p = ConsensusParams(two_sensors="state")
    rej, amb = cross_view_check(x, v, np.array([[[T], [INFERRED]]], np.uint8), p)
    assert rej[0, :, 0].tolist() == [False, True] and not amb.any()  # worse state loses
    rej, amb = cross_view_check(x, v, np.array([[[T], [T]]], np.uint8), p)
    assert not rej.any() and amb[0, 0]  # no way to tell: keep both, flag
    x[0, 1, 0] = [0.2, 0, 0]  # 20 cm apart: within 2 x 0.15 m, no disagreement
    rej, amb = cross_view_check(x, v, np.array([[[T], [INFERRED]]], np.uint8), p)
    assert not rej.any() and not amb.any()


def test_ambiguous_two_sensor_joint_is_marked_inferred() -> None:
    x = np.zeros((2, 1, 3)) + [0, 0, 2.5]
    y = x + [0.6, 0, 0]
    r = fuse({"kinect1": _series(x, "kinect1"), "kinect3": _series(y, "kinect3")}, FuseParams())
    assert r.fused.valid.all() and (r.fused.state == INFERRED).all()
    assert r.summary["cross_view"]["ambiguous"] == 2


# -- streaming == batch ----------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_streaming_matches_batch(method: str) -> None:
    ss = synth_session(default_mix(5), n_frames=150, seed=3)
    # frame-by-frame (no lag): kinlog without the fixed-lag smoother (tested in tests/stages/fuse/)
    p = FuseParams(method=method, sensor="kinect2",
                   pairwise_variance=PairwiseVarianceParams(window_frames=20, centered=False, smoother="savgol"))
    batch = fuse(ss.aligned, p)
    st = stack(ss.aligned)
    sf = StreamingFuser(p, st.sensors, st.x.shape[2])
    for k in range(st.x.shape[0]):
        fr = sf.push(st.x[k], st.valid[k], st.state[k], t_ns=int(st.t_ns[k]))
        np.testing.assert_array_equal(fr.valid, batch.fused.valid[k])
        np.testing.assert_allclose(fr.positions, batch.fused.positions[k], atol=1e-12, rtol=0)
        np.testing.assert_allclose(fr.weights, batch.weights.weights[k], atol=1e-12, rtol=0)
        np.testing.assert_array_equal(fr.state, batch.fused.state[k])
    assert sf.n_floored == batch.summary["floored"]


def test_default_streaming_equals_batch_with_its_lag() -> None:
    ss = synth_session(default_mix(3), n_frames=80, seed=9)
    p = FuseParams()
    assert not p.pairwise_variance.centered  # causal variance window: the streaming form can equal the batch
    st = stack(ss.aligned)
    sf = StreamingFuser(p, st.sensors, st.x.shape[2])
    frames = [fr for k in range(st.x.shape[0]) if (fr := sf.push(st.x[k], st.valid[k], st.state[k])) is not None]
    frames += sf.flush()
    assert [f.index for f in frames] == list(range(st.x.shape[0])) and sf.lag == p.pairwise_variance.cv.half_window
    out = np.stack([f.positions for f in frames])
    np.testing.assert_allclose(out, fuse(ss.aligned, p).fused.positions, atol=1e-9, rtol=0, equal_nan=True)


# -- leave-one-out ---------------------------------------------------------------------------

def test_leave_one_out_is_fusion_of_the_rest() -> None:
    ss = synth_session(default_mix(4), n_frames=60, seed=2)
    p = FuseParams()
    loo = fuse_leave_one_out(ss.aligned, p)
    assert set(loo) == set(ss.aligned)
    rest = {k: v for k, v in ss.aligned.items() if k != "kinect2"}
    np.testing.assert_array_equal(loo["kinect2"].positions, fuse(rest, p).fused.positions)
    with pytest.raises(StageError):
        fuse_leave_one_out({"kinect1": ss.aligned["kinect1"]}, p)


# -- accuracy on synthetic sessions with truth --------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_default_beats_average_and_paper_on_synthetic_sessions(seed: int) -> None:
    ss = synth_session(default_mix(5), n_frames=450, seed=seed)
    res = {meth: fuse(ss.aligned, FuseParams(method=meth, sensor="kinect3")) for meth in METHODS}
    err = {k: rmse(r.fused, ss.truth) for k, r in res.items()}
    singles = [rmse(fuse(ss.aligned, FuseParams(method="single", sensor=s)).fused, ss.truth) for s in ss.aligned]
    assert err["pairwise-variance"] <= 0.8 * err["average"]
    assert err["pairwise-variance"] < err["awf-paper"]
    assert err["pairwise-variance"] < min(singles)
    assert res["pairwise-variance"].fused.valid.mean() >= res["average"].fused.valid.mean()


# -- smoothing of the fused series --------------------------------------------------------------

def test_masked_savgol_reproduces_a_quadratic_across_gaps() -> None:
    t = np.arange(60, dtype=float)
    pos = np.zeros((60, 2, 3))
    pos[:, 0, 0] = 0.01 * t**2 - 0.3 * t + 2.0
    pos[:, 1, 2] = 2.5 + 0.02 * t
    valid = np.ones((60, 2), bool)
    valid[20:23, 0] = False  # a gap: the fit uses the samples on both sides, never fills it
    pos[~valid] = np.nan
    out = m.smooth_fused(pos, valid, 9, 2, centered=True)
    np.testing.assert_allclose(out[valid], pos[valid], atol=1e-9)
    assert np.isnan(out[~valid]).all()


def test_masked_savgol_reduces_white_noise(rng: np.random.Generator) -> None:
    pos = 0.01 * rng.standard_normal((4000, 1, 3))
    out = m.smooth_fused(pos, np.ones((4000, 1), bool), 9, 2, centered=True)
    # variance reduction of a 9-point quadratic SG at the centre: 59/231 = 0.255
    assert np.var(out[50:-50]) / np.var(pos) == pytest.approx(59 / 231, rel=0.08)


def test_streaming_smoothing_matches_batch_causal() -> None:
    ss = synth_session(default_mix(3), n_frames=90, seed=4)
    p = FuseParams(pairwise_variance=PairwiseVarianceParams(centered=False, smooth_causal=True, smooth_frames=7,
                                                            smoother="savgol"))
    batch = fuse(ss.aligned, p)
    st = stack(ss.aligned)
    sf = StreamingFuser(p, st.sensors, st.x.shape[2])
    out = np.stack([sf.push(st.x[k], st.valid[k], st.state[k]).positions for k in range(st.x.shape[0])])
    np.testing.assert_allclose(out, batch.fused.positions, atol=1e-12, rtol=0, equal_nan=True)
    plain = fuse(ss.aligned, replace(p, pairwise_variance=replace(p.pairwise_variance, smooth_causal=False)))
    assert np.nanmax(np.abs(plain.fused.positions - batch.fused.positions)) > 1e-4  # the fit did act


# -- Kalman baseline -----------------------------------------------------------------------------

def test_kalman_static_joint_reaches_below_measurement_noise() -> None:
    """Static joint, two sensors of per-axis std 1.5 cm (= the filter's R): the filtered error
    falls below the two-sensor mean's (std 1.5/sqrt(2) cm per axis); with the gait-sized process
    noise (q = 2 m^2/s^3) the filter is loose, so by ~20 % only (measured 0.80)."""
    rng = np.random.default_rng(8)
    truth = np.zeros((900, 1, 3)) + [0.1, 0.2, 2.5]
    a = {f"kinect{i}": _series(truth + 0.015 * rng.standard_normal(truth.shape), f"kinect{i}") for i in (1, 2)}
    kf = fuse(a, FuseParams(method="kalman")).fused.positions[300:]
    avg = fuse(a, FuseParams(method="average")).fused.positions[300:]
    e_kf = np.sqrt(np.mean((kf - truth[300:]) ** 2))
    e_avg = np.sqrt(np.mean((avg - truth[300:]) ** 2))
    assert e_avg == pytest.approx(0.015 / np.sqrt(2), rel=0.1)
    assert e_kf < 0.9 * e_avg


def test_kalman_follows_constant_velocity_without_lag_and_never_predicts_missing() -> None:
    t = np.arange(300) / 30.0
    truth = np.zeros((300, 1, 3)) + [0.0, 0.0, 2.5]
    truth[:, 0, 0] = 0.8 * t  # 0.8 m/s
    x = truth.copy()
    x[100:110] = np.nan  # nobody sees it for 10 frames
    r = fuse({"kinect1": _series(x, "kinect1")}, FuseParams(method="kalman")).fused
    assert not r.valid[100:110].any() and np.isnan(r.positions[100:110]).all()
    np.testing.assert_allclose(r.positions[250:], truth[250:], atol=1e-3)


@pytest.mark.parametrize("method", [m_ for m_ in METHODS if m_ != "single"])
def test_sensor_order_does_not_matter_and_nothing_is_invented(method: str) -> None:
    ss = synth_session(default_mix(4), n_frames=120, seed=13)
    p = FuseParams(method=method)
    a = fuse(ss.aligned, p)
    rev = dict(reversed(list(ss.aligned.items())))
    b = fuse(rev, p)
    np.testing.assert_array_equal(a.fused.valid, b.fused.valid)
    np.testing.assert_allclose(a.fused.positions, b.fused.positions, atol=1e-9, equal_nan=True)
    any_valid = np.stack([sk.valid for sk in ss.aligned.values()]).any(axis=0)
    assert not (a.fused.valid & ~any_valid).any()
