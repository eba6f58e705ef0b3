"""lowpass.lowpass_runs: the zero-phase low-pass of the knee flexion, run by run, gaps kept."""

import numpy as np
import pytest

from kinlog.metrics.lowpass import lowpass_runs

FS = 100.0


def _t(n: int, fs: float = FS) -> np.ndarray:
    return np.rint(np.arange(n) / fs * 1e9).astype(np.int64)


def test_keeps_a_slow_wave_and_removes_white_noise():
    t = _t(1000)
    clean = 30.0 * np.sin(2 * np.pi * 1.0 * t / 1e9)
    noisy = clean + np.random.default_rng(1).normal(0.0, 1.0, t.size)
    lp = lowpass_runs(t, noisy, 6.0)
    assert lp.filtered and lp.dropped == 0
    inner = slice(50, -50)
    # gain of the double-pass 2nd-order Butterworth at f/fc = 1/6: 1 / (1 + (1/6)^4) = 0.99923
    lp_clean = lowpass_runs(t, clean, 6.0).values
    assert np.ptp(lp_clean[inner]) == pytest.approx(np.ptp(clean[inner]) / (1 + (1 / 6) ** 4), rel=1e-3)
    # white noise of sd 1 over 0-50 Hz keeps about sqrt(6/50) ~ 0.35 of its sd
    resid = lp.values[inner] - lp_clean[inner]
    assert 0.25 < resid.std() < 0.45
    # the max - min of the noisy wave is widened by the noise, the filtered one much less
    assert np.ptp(noisy) - np.ptp(clean) > 3 * (np.ptp(lp.values) - np.ptp(clean))


def test_gaps_stay_gaps_and_runs_do_not_see_each_other():
    t = _t(300)
    x = np.sin(2 * np.pi * 0.8 * t / 1e9)
    x[100:103] = np.nan  # a 3-frame gap
    x[200:] += 1000.0  # a jump beyond the second gap
    x[199] = np.nan
    lp = lowpass_runs(t, x, 6.0)
    assert np.isnan(lp.values[100:103]).all() and np.isnan(lp.values[199])
    alone = lowpass_runs(t[:100], x[:100], 6.0).values
    np.testing.assert_allclose(lp.values[:100], alone, atol=1e-12)
    assert np.abs(lp.values[103:199] - x[103:199]).max() < 0.05  # no step from the far run leaks in


def test_short_runs_are_left_out_and_counted():
    t = _t(100)
    x = np.ones(100)
    x[[20, 30, 40]] = np.nan  # runs 0-19 (0.19 s), 21-29 and 31-39 (0.08 s each), 41-99
    lp = lowpass_runs(t, x, 6.0)  # a run shorter than 1/6 s is left out
    assert lp.dropped == 18
    assert np.isnan(lp.values[21:40]).all()
    np.testing.assert_allclose(lp.values[:20], 1.0, atol=1e-12)
    np.testing.assert_allclose(lp.values[41:], 1.0, atol=1e-12)


def test_the_response_of_the_analog_filter_at_30_and_100_hz():
    # a gait-like curve with harmonics up to 12 Hz: after the filter, at either frame rate, each
    # harmonic scaled by the analog double-pass gain 1 / (1 + (f / fc)^4), read at the frames
    # (filtered at its own rate, a 30 Hz series would lose ~4x more at 8-12 Hz: bilinear warping)
    harm = ((1, 25.0), (2, 10.0), (4, 3.0), (8, 2.0), (12, 1.0))

    def curve(s, gain=lambda f: 1.0):
        return sum(gain(k) * a * np.cos(2 * np.pi * k * s + k) for k, a in harm)

    for fs in (30.0, 100.0):
        t = _t(int(10 * fs), fs)
        inner = slice(int(fs), -int(fs))
        got = lowpass_runs(t, curve(t / 1e9), 6.0).values[inner]
        want = curve(t[inner] / 1e9, lambda f: 1.0 / (1.0 + (f / 6.0) ** 4))
        assert np.abs(got - want).max() < 0.05, fs  # own-rate filtering: 0.25 at 30 Hz
        assert np.ptp(got) == pytest.approx(np.ptp(want), abs=0.05)


def test_a_long_interval_splits_a_run():
    t = np.concatenate([_t(50), _t(50) + 2_000_000_000])  # 1.5 s without frames in between
    x = np.concatenate([np.zeros(50), np.full(50, 10.0)])
    lp = lowpass_runs(t, x, 6.0)
    np.testing.assert_allclose(lp.values, x, atol=1e-9)  # each run is constant: nothing smeared


def test_uneven_frame_times():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.025, 0.045, 600) * 1e9).astype(np.int64)  # Kinect-like arrival jitter
    clean = 20.0 * np.sin(2 * np.pi * 0.9 * t / 1e9)
    lp = lowpass_runs(t, clean + rng.normal(0.0, 1.0, t.size), 6.0)
    assert lp.dropped == 0
    # the wave itself (gain 0.9995 at 0.9 Hz) through the spline grid and back
    assert np.abs(lowpass_runs(t, clean, 6.0).values[30:-30] - clean[30:-30]).max() < 0.05
    # noise of sd 1 over 0-14 Hz (mean rate 28.6 Hz): ~sqrt(6.7 / 14) ~ 0.69 of it passes
    assert np.sqrt(np.mean((lp.values[30:-30] - clean[30:-30]) ** 2)) < 0.8


def test_too_low_a_rate_is_said_not_hidden():
    t = _t(100, fs=12.0)
    x = np.sin(np.arange(100.0))
    lp = lowpass_runs(t, x, 6.0)
    assert not lp.filtered
    np.testing.assert_array_equal(lp.values, x)
    np.testing.assert_array_equal(lowpass_runs(t, x, 0.0).values, x)
