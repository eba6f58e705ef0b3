"""metrics.runfilter: bit for bit what scipy's butter / CubicSpline / sosfiltfilt give, and
gait.lowpass_runs bit for bit what its scipy version (kept below as the reference) gives."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfilt_zi, sosfiltfilt

from kinlog.metrics import runfilter
from kinlog.metrics.lowpass import FILTER_RATE_HZ, frame_interval_s, lowpass_runs


def reference_lowpass_runs(t_ns, x, cutoff_hz=6.0, run_gap_s=0.1):
    """gait.lowpass_runs as it was with scipy's calls per run (values, dropped, filtered)."""
    t = np.asarray(t_ns, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    dt = frame_interval_s(t)
    if cutoff_hz <= 0:
        return x.copy(), 0, True
    if not (np.isfinite(dt) and 1.0 / dt > 2.5 * cutoff_hz):
        return x.copy(), 0, False
    out = np.full(x.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(x))
    if ok.size == 0:
        return out, 0, True
    cut = np.flatnonzero((np.diff(ok) > 1) | (np.diff(t[ok]) > run_gap_s * 1e9)) + 1
    dropped = 0
    for run in np.split(ok, cut):
        run = run[np.r_[True, np.diff(t[run]) > 0]]
        tr = (t[run] - t[run[0]]) / 1e9
        if run.size < 4 or tr[-1] < 1.0 / cutoff_hz or np.median(np.diff(tr)) * 2.5 * cutoff_hz >= 1.0:
            dropped += int(run.size)
            continue
        step = min(float(np.median(np.diff(tr))), 1.0 / FILTER_RATE_HZ)
        m = int(np.ceil(tr[-1] / step)) + 1
        grid = np.linspace(0.0, tr[-1], m)
        sos = butter(2, cutoff_hz * 2.0 * (grid[1] - grid[0]), output="sos")
        y = sosfiltfilt(sos, CubicSpline(tr, x[run])(grid))
        out[run] = CubicSpline(grid, y)(tr)
    return out, dropped, True


def test_butter2_is_scipys_design_bit_for_bit():
    rng = np.random.default_rng(7)
    # the cut-offs lowpass_runs asks for (12 Hz x a grid step <= 5 ms) and the whole range
    for wn in np.r_[12.0 * rng.uniform(1e-4, 0.005, 400), rng.uniform(1e-4, 0.9999, 400), 0.5, 0.06]:
        sos, zi = runfilter.butter2(float(wn))
        ref = butter(2, float(wn), output="sos")
        assert sos.tobytes() == ref.tobytes(), wn
        assert zi.tobytes() == sosfilt_zi(ref).tobytes(), wn


@pytest.mark.parametrize("wn", [0.0, 1.0, -0.2, 1.5])
def test_butter2_refuses_an_impossible_cut_off(wn):
    with pytest.raises(ValueError, match="0 < wn < 1"):
        runfilter.butter2(wn)


def _one_run(x, y, at):
    return runfilter.spline_runs(x, y, np.array([0, x.size]), at, np.array([0, at.size]))


def test_spline_and_filter_are_scipys_bit_for_bit():
    rng = np.random.default_rng(11)
    for i in range(300):
        n = int(rng.integers(4, 400))
        x = np.cumsum(rng.uniform(0.005, 0.06, n))
        x = np.linspace(0.0, x[-1] - x[0], n) if i % 3 == 0 else x - x[0]
        y = rng.normal(size=n) * 10 ** rng.uniform(-3, 3)
        at = np.sort(np.r_[rng.uniform(0.0, x[-1], 40), x])  # every knot and the last one too
        assert _one_run(x, y, at).tobytes() == CubicSpline(x, y)(at).tobytes()
        if n > 9:
            sos, zi = runfilter.butter2(float(rng.uniform(0.01, 0.6)))
            assert runfilter.filtfilt_odd(sos, zi, y).tobytes() == sosfiltfilt(sos, y).tobytes()


def test_the_public_sosfilt_fallback_gives_the_same_numbers(monkeypatch):
    x = np.random.default_rng(2).normal(size=200)
    sos, zi = runfilter.butter2(0.07)
    fast = runfilter.filtfilt_odd(sos, zi, x)
    monkeypatch.setattr(runfilter, "_sosfilt", None)
    assert runfilter.filtfilt_odd(sos, zi, x).tobytes() == fast.tobytes() == sosfiltfilt(sos, x).tobytes()


def test_spline_runs_is_one_scipy_spline_per_run_bit_for_bit():
    rng = np.random.default_rng(5)
    for _ in range(60):
        knots, values, at, ref = [], [], [], []
        for r in range(int(rng.integers(1, 15))):
            n = int(rng.integers(4, 150))
            x = np.cumsum(rng.uniform(0.005, 0.06, n))
            x = np.linspace(0.0, x[-1] - x[0], n) if r % 2 else x - x[0]  # every run starts at 0
            y = np.zeros(n) if rng.random() < 0.1 else rng.normal(size=n) * 10 ** rng.uniform(-3, 3)
            a = np.sort(np.r_[rng.uniform(0.0, x[-1], int(rng.integers(0, 50))), x])
            knots.append(x), values.append(y), at.append(a), ref.append(CubicSpline(x, y)(a))
        bounds = np.cumsum([0] + [k.size for k in knots])
        at_bounds = np.cumsum([0] + [a.size for a in at])
        out = runfilter.spline_runs(np.concatenate(knots), np.concatenate(values), bounds, np.concatenate(at),
                                    at_bounds)
        assert out.tobytes() == np.concatenate(ref).tobytes()


def test_spline_interpolates_and_reproduces_a_cubic():
    x = np.array([0.0, 0.3, 0.5, 1.1, 1.2, 2.0])
    y = 2.0 - x + 0.5 * x**2 - 0.25 * x**3  # not-a-knot reproduces a cubic exactly
    at = np.linspace(0.0, 2.0, 41)
    np.testing.assert_allclose(_one_run(x, y, at), 2.0 - at + 0.5 * at**2 - 0.25 * at**3, atol=1e-12)
    assert _one_run(x, y, x).tolist() == pytest.approx(y.tolist(), abs=1e-14)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match=">= 4 knots per run"):
        runfilter.spline_runs(np.r_[np.arange(4.0), np.arange(3.0)], np.zeros(7), np.array([0, 4, 7]),
                              np.zeros(2), np.array([0, 1, 2]))
    sos, zi = runfilter.butter2(0.1)
    with pytest.raises(ValueError, match="padlen"):
        runfilter.filtfilt_odd(sos, zi, np.zeros(9))


def _series(rng, n, fs, drop):
    t = np.cumsum(rng.normal(1e9 / fs, 0.02e9 / fs, n)).astype(np.int64)
    x = 20.0 + 30.0 * np.sin(2 * np.pi * 0.9 * t / 1e9) + rng.normal(0.0, 1.5, n)
    lose = rng.random(n) < drop
    for start in np.flatnonzero(rng.random(n) < drop / 8):  # gaps of several frames
        lose[start:start + int(rng.integers(2, 12))] = True
    x[lose] = np.nan
    return t, x


@pytest.mark.parametrize("fs, drop", [(30.0, 0.05), (30.0, 0.3), (30.0, 0.5), (100.0, 0.1), (200.0, 0.02),
                                      (250.0, 0.01)])
def test_lowpass_runs_is_the_scipy_version_bit_for_bit(fs, drop):
    rng = np.random.default_rng(int(fs * 10 + drop * 100))
    for _ in range(4):
        t, x = _series(rng, int(rng.integers(50, 3000)), fs, drop)
        if rng.random() < 0.5:
            dup = rng.integers(1, t.size, 6)
            t[dup] = t[dup - 1]  # repeated time stamps: their first value
            t = np.maximum.accumulate(t)
        lp = lowpass_runs(t, x, 6.0)
        ref, dropped, filtered = reference_lowpass_runs(t, x, 6.0)
        assert lp.values.tobytes() == ref.tobytes()
        assert (lp.dropped, lp.filtered) == (dropped, filtered)
        assert np.isfinite(lp.values).sum() > 0
