"""Gait events and per-stride parameters against the simulator's true gait (the tolerances
docs/report.md states) and against analytic cases."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.joints import KINECT_V2
from kinlog.metrics.gait import knee_angle, knee_flexion
from kinlog.metrics.gait_events import (
    gait_events,
    match_events,
    positions_at,
    stride_table,
    summarise,
    symmetry_index,
)
from kinlog.testing.walker import Walker

JS = KINECT_V2

# the tolerances of docs/report.md ("Gait events"), on the simulator's default subject
HS_BIAS_S = (-0.040, 0.010)  # Zeni's foot maximum comes ~16 ms before the cycle's heel strike
TO_BIAS_S = (-0.030, 0.030)
EVENT_SD_S = 0.015
MATCH_S = 0.060
DETECTED = 0.95


def test_knee_flexion_is_the_analytic_flexion_in_any_camera():
    w = Walker(duration_s=4)
    for seed in (0, 1):
        pos = w.camera_positions(Rotation.random(random_state=seed).as_matrix(), [0.4, 0.1, 2.2])
        for side in ("left", "right"):
            np.testing.assert_allclose(knee_flexion(pos, JS, side), w.knee_flexion_deg(side), atol=1e-9)
            np.testing.assert_allclose(knee_flexion(pos, JS, side), 180.0 - knee_angle(pos, JS, side), atol=1e-9)


def test_knee_hyperextension_is_negative():
    w = Walker(duration_s=4, knee_mean_deg=0.0, knee_amp_deg=10.0)  # -10 .. +10 deg
    pos = w.camera_positions(np.eye(3), [0.0, 0.0, 2.0])
    f = knee_flexion(pos, JS, "left")
    np.testing.assert_allclose(f, w.knee_flexion_deg("left"), atol=1e-9)
    assert f.min() < -9.0


def test_positions_at_interpolates_and_leaves_gaps_missing():
    t = np.array([0, 100, 200, 1_000_000_000], dtype=np.int64)
    x = np.array([0.0, 1.0, 2.0, 3.0])
    got = positions_at(t, x, np.array([50, 150, 500_000_000, 300], dtype=np.int64), max_gap_s=0.25)
    assert got[0] == pytest.approx(0.5) and got[1] == pytest.approx(1.5)
    assert np.isnan(got[2]) and np.isnan(got[3])


def test_match_events_signed_errors_and_misses():
    est = np.array([90, 310, 1000], dtype=np.int64) * 1_000_000
    true = np.array([100, 300, 700], dtype=np.int64) * 1_000_000
    np.testing.assert_allclose(match_events(est, true, 0.05), [-0.010, 0.010, np.nan])


def test_symmetry_index():
    assert symmetry_index(0.6, 0.6) == 0.0
    assert symmetry_index(0.66, 0.54) == pytest.approx(20.0)
    assert np.isnan(symmetry_index(np.nan, 1.0))


def _check_events(t_true_ns, pos, hs, to):
    ev = gait_events(t_true_ns, pos, JS)
    for side in ("left", "right"):
        inside = (hs[side] > t_true_ns[0] + 3e8) & (hs[side] < t_true_ns[-1] - 3e8)
        e = match_events(ev.heel_strike_ns[side], hs[side][inside], MATCH_S)
        assert np.isfinite(e).mean() >= DETECTED, f"{side} heel strikes detected {np.isfinite(e).mean():.2f}"
        assert HS_BIAS_S[0] <= np.nanmean(e) <= HS_BIAS_S[1], f"{side} heel strike bias {np.nanmean(e):.3f} s"
        assert np.nanstd(e) <= EVENT_SD_S
        inside = (to[side] > t_true_ns[0] + 3e8) & (to[side] < t_true_ns[-1] - 3e8)
        f = match_events(ev.toe_off_ns[side], to[side][inside], MATCH_S)
        assert np.isfinite(f).mean() >= DETECTED, f"{side} toe offs detected {np.isfinite(f).mean():.2f}"
        assert TO_BIAS_S[0] <= np.nanmean(f) <= TO_BIAS_S[1], f"{side} toe-off bias {np.nanmean(f):.3f} s"
        assert np.nanstd(f) <= EVENT_SD_S


def _check_parameters(t_true_ns, pos, true_pos, hs):
    got = summarise(stride_table(t_true_ns, pos, JS))
    ref = summarise(stride_table(t_true_ns, true_pos, JS))
    true_stride = np.mean(np.concatenate([np.diff(hs[s]) for s in hs])) / 1e9
    assert got["stride_time_s"]["mean"] == pytest.approx(true_stride, abs=0.010)
    assert got["cadence_steps_per_min"]["mean"] == pytest.approx(120.0 / true_stride, abs=1.0)
    assert got["step_length_m"]["mean"] == pytest.approx(ref["step_length_m"]["mean"], abs=0.02)
    assert got["step_width_m"]["mean"] == pytest.approx(ref["step_width_m"]["mean"], abs=0.02)
    assert got["stance_pct"]["mean"] == pytest.approx(62.0, abs=3.0)  # the cycle's toe off
    assert got["knee_flexion_range_deg"]["mean"] == pytest.approx(ref["knee_flexion_range_deg"]["mean"], abs=5.0)
    for p in ("step_length_m", "step_time_s", "stance_pct"):
        assert got[p]["symmetry_index_pct"] < 5.0  # the simulated walker is symmetric
    assert got["stride_time_s"]["n"] >= 0.9 * ref["stride_time_s"]["n"]


@pytest.fixture(scope="module")
def sim():
    from kinlog.adapters.simulate import SimConfig, simulate
    from kinlog.adapters.simulate.events import true_gait_events

    cfg = SimConfig(duration_s=30.0, seed=11)
    res = simulate(cfg)
    return cfg, res, true_gait_events(cfg)


def test_simulator_events_follow_its_walker(sim):
    from kinlog.adapters.simulate.events import subject_walker

    cfg, res, _ = sim
    np.testing.assert_array_equal(subject_walker(cfg).joints(res.truth.t_ns * 1e-9), res.truth.world)


@pytest.mark.parametrize("noise_m", [0.0, 0.005])
def test_events_on_the_truth_with_noise(sim, noise_m):
    _, res, (hs, to) = sim
    rng = np.random.default_rng(5)
    pos = res.truth.world + rng.normal(0.0, noise_m, res.truth.world.shape)
    _check_events(res.truth.t_ns, pos, hs, to)
    _check_parameters(res.truth.t_ns, pos, res.truth.world, hs)


def test_events_and_parameters_of_the_fused_feet(sim):
    from kinlog.metrics import truth as tm
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import CleanParams, clean_session
    from kinlog.stages.fuse import FuseParams, fuse

    _, res, (hs, to) = sim
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cl = clean_session(res.raws, CleanParams())
        al = align_session({s: r.skeletons for s, r in cl.items()}, AlignParams())
        fused = fuse(al.aligned, FuseParams()).fused
    t_true = tm.host_to_true(res.truth, al.reference, fused.t_ns)
    pos = np.where(fused.valid[..., None], fused.positions, np.nan)
    _check_events(t_true, pos, hs, to)
    _check_parameters(t_true, pos, tm.truth_at(res.truth, t_true), hs)
