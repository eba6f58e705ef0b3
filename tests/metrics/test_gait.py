import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.joints import KINECT_V2
from kinlog.metrics.gait import (
    autocorrelation,
    body_axes,
    cycle_consistency,
    gait,
    heel_strikes,
    knee_angle,
    periodicity_score,
    resample_uniform,
    step_width,
)
from kinlog.testing.walker import Walker

JS = KINECT_V2


def _cam(w: Walker, seed: int):
    rot = Rotation.random(random_state=seed).as_matrix()
    return rot, w.camera_positions(rot, [0.4, 0.1, 2.2])


def test_knee_angle_right_angle():
    pos = np.full((1, 25, 3), np.nan)
    pos[0, JS.index("HipLeft")] = [0, 1, 0]
    pos[0, JS.index("KneeLeft")] = [0, 0, 0]
    pos[0, JS.index("AnkleLeft")] = [1, 0, 0]
    assert knee_angle(pos, JS, "left")[0] == pytest.approx(90.0)
    assert np.isnan(knee_angle(pos, JS, "right")[0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_knee_angle_known_series_both_legs(seed):
    w = Walker(duration_s=4)
    _, pos = _cam(w, seed)
    for side in ("left", "right"):
        np.testing.assert_allclose(knee_angle(pos, JS, side), 180.0 - w.knee_flexion_deg(side), atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_axes_follow_the_walker_not_the_camera(seed):
    w = Walker(duration_s=6)
    rot, pos = _cam(w, seed)
    ax = body_axes(pos, JS)
    assert ax.source == "feet"
    np.testing.assert_allclose(ax.up, rot[:, 2], atol=1e-9)
    np.testing.assert_allclose(ax.forward, rot[:, 0], atol=1e-6)
    np.testing.assert_allclose(ax.lateral, rot[:, 1], atol=1e-6)  # the walker's left


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_step_width_known(seed):
    w = Walker(duration_s=6, hip_half_width_m=0.11)
    _, pos = _cam(w, seed)
    np.testing.assert_allclose(step_width(pos, JS), 0.22, atol=1e-6)


def test_step_width_with_sway():
    w = Walker(duration_s=12, sway_amp_m=0.03)
    _, pos = _cam(w, 5)
    np.testing.assert_allclose(step_width(pos, JS), 0.2 + w.sway_m(), atol=2e-3)


def test_axes_fall_back_to_pelvis_when_feet_still():
    w = Walker(duration_s=3, hip_amp_deg=0.0, knee_amp_deg=0.0)
    rot, pos = _cam(w, 4)
    ax = body_axes(pos, JS)
    assert ax.source == "pelvis"
    np.testing.assert_allclose(ax.lateral, rot[:, 1], atol=1e-9)
    np.testing.assert_allclose(step_width(pos, JS), 0.2, atol=1e-9)


@pytest.mark.parametrize("stride", [0.9, 1.1, 1.4])
def test_cadence_and_stride_time(stride):
    w = Walker(stride_s=stride, duration_s=20)
    _, pos = _cam(w, 7)
    g = gait(w.t_ns(), pos, JS)
    assert g.stride_time_s == pytest.approx(stride, abs=1.5 / w.rate_hz)
    assert g.cadence_steps_per_min == pytest.approx(120.0 / stride, rel=0.04)
    # heel strikes one stride apart, left and right half a stride apart
    hl, hr = g.heel_strikes_ns["left"], g.heel_strikes_ns["right"]
    assert abs(len(hl) - 20 / stride) <= 1.5 and abs(len(hr) - 20 / stride) <= 1.5
    off = ((hr[0] - hl[0]) / 1e9) % stride
    assert off == pytest.approx(stride / 2, abs=2 / w.rate_hz)


def test_heel_strike_is_foot_farthest_forward():
    w = Walker(duration_s=10, knee_amp_deg=0.0)  # foot forward = (L1+L2) sin(phi + ...) peaks at phi max
    _, pos = _cam(w, 8)
    hs = heel_strikes(w.t_ns(), pos, JS, "left")
    t = (hs - w.t_ns()[0]) / 1e9
    # phi max at t = stride/4 + k*stride
    phase = ((t - w.stride_s / 4) / w.stride_s + 0.5) % 1 - 0.5
    assert np.all(np.abs(phase * w.stride_s) <= 1.0 / w.rate_hz)


def test_knee_rom_per_cycle():
    w = Walker(duration_s=15, knee_amp_deg=30.0)
    _, pos = _cam(w, 9)
    g = gait(w.t_ns(), pos, JS)
    for side in ("left", "right"):
        rom = g.knee_rom_deg[side]
        assert len(rom) >= 10
        np.testing.assert_allclose(rom, 60.0, atol=1.0)  # 2 * amplitude, sampled at 30 Hz


def test_periodicity_orders_clean_noisy_and_noise():
    w = Walker(duration_s=20)
    rng = np.random.default_rng(11)
    x = 180 - w.knee_flexion_deg()
    dt = 1 / w.rate_hz
    clean = periodicity_score(x, dt, w.stride_s)
    noisy_x = x + rng.normal(0, 8, x.shape)
    spikes = rng.random(x.shape) < 0.05
    noisy_x[spikes] += rng.normal(0, 60, spikes.sum())
    noisy = periodicity_score(noisy_x, dt, w.stride_s)
    noise = periodicity_score(rng.normal(size=x.shape), dt, w.stride_s)
    assert clean > 0.99
    assert 0.2 < noisy < clean - 0.1
    assert abs(noise) < 0.2
    # without a known stride the dominant period is found
    assert periodicity_score(x, dt) == pytest.approx(clean, abs=0.01)


def test_autocorrelation_with_gaps():
    x = np.sin(np.arange(300) * 2 * np.pi / 30)
    x[50:80] = np.nan
    r = autocorrelation(x, 30)
    assert r[0] == pytest.approx(1.0)
    assert r[30] == pytest.approx(1.0, abs=1e-3)
    assert r[15] == pytest.approx(-1.0, abs=1e-2)


def test_resample_keeps_long_gaps_missing():
    t = np.arange(100, dtype=np.int64) * 33_333_333
    x = np.arange(100, dtype=float)
    keep = np.ones(100, bool)
    keep[40:60] = False  # 0.67 s gap
    keep[10] = False  # one frame
    grid, y, dt = resample_uniform(t[keep], x[keep])
    assert dt == pytest.approx(1 / 30, rel=1e-3)
    assert np.isfinite(y[10]) and y[10] == pytest.approx(10, abs=0.1)
    assert np.isnan(y[45:55]).all()


def test_gait_on_missing_everything_is_nan_not_zero():
    pos = np.full((60, 25, 3), np.nan)
    g = gait(np.arange(60, dtype=np.int64) * 33_333_333, pos, JS)
    assert np.isnan(g.step_width_m).all() and np.isnan(g.cadence_steps_per_min)
    assert g.notes


def _strikes(w):
    # left heel strike = left foot farthest forward; for the analytic walker at phase pi/2 (+wobble)
    t = w.times_s()
    ph = np.unwrap(w.phase())
    k = np.arange(np.ceil((ph[0] - np.pi / 2) / (2 * np.pi)), np.floor((ph[-1] - np.pi / 2) / (2 * np.pi)) + 1)
    return w.t_ns()[0] + np.rint(np.interp(np.pi / 2 + 2 * np.pi * k, ph, t) * 1e9).astype(np.int64)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cycle_consistency_orders_clean_noisy_and_noise(seed):
    w = Walker(duration_s=20, phase_wobble_rad=0.6)
    rng = np.random.default_rng(seed)
    x = 180 - w.knee_flexion_deg()
    hs = _strikes(w)
    clean, n = cycle_consistency(w.t_ns(), x, hs)
    assert n >= 15 and clean > 0.98  # varying stride duration does not hurt it
    noisy_x = x + rng.normal(0, 8, x.shape)
    spikes = rng.random(x.shape) < 0.05
    noisy_x[spikes] += rng.normal(0, 60, spikes.sum())
    noisy, _ = cycle_consistency(w.t_ns(), noisy_x, hs)
    noise, _ = cycle_consistency(w.t_ns(), rng.normal(size=x.shape), hs)
    assert 0.2 < noisy < clean - 0.1
    assert abs(noise) < 0.2
    # the plain autocorrelation at the stride lag is lowered by the wobble alone
    assert periodicity_score(x, 1 / w.rate_hz, w.stride_s) < clean


def test_cycle_consistency_needs_three_strides():
    w = Walker(duration_s=3)
    score, n = cycle_consistency(w.t_ns(), 180 - w.knee_flexion_deg(), _strikes(w))
    assert np.isnan(score) and n < 3


def test_gait_periodicity_uses_cycles():
    w = Walker(duration_s=20, phase_wobble_rad=0.6)
    _, pos = _cam(w, 3)
    g = gait(w.t_ns(), pos, JS)
    assert g.periodicity["left"] > 0.98 and g.periodicity["right"] > 0.98
    assert g.stride_time_s == pytest.approx(1.1, abs=0.1)


def test_gait_periodicity_on_given_strides():
    w = Walker(duration_s=20, phase_wobble_rad=0.6)
    _, pos = _cam(w, 4)
    hs = _strikes(w)
    g = gait(w.t_ns(), pos, JS, cycle_strikes={"left": hs, "right": hs})
    assert g.periodicity["left"] > 0.98
    # strides cut at random places are not consistent cycles
    rng = np.random.default_rng(0)
    bad = np.sort(rng.choice(w.t_ns(), size=len(hs), replace=False))
    g2 = gait(w.t_ns(), pos, JS, cycle_strikes={"left": bad, "right": bad})
    assert g2.periodicity["left"] < g.periodicity["left"] - 0.2
