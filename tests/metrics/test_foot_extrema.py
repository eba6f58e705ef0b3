"""gait.foot_extrema: heel strikes and toe offs share one resampling / autocorrelation / filter
(the minima's signal is the maxima's negated): the same times as each computed on its own
(the reference below is foot_extrema as it was), in either order and at either sign."""

import numpy as np
import pytest
from scipy.signal import butter, filtfilt, find_peaks

from kinlog.joints import KINECT_V2, role
from kinlog.metrics import gait
from kinlog.metrics.gait import body_axes, dominant_period, heel_strikes, resample_uniform, toe_offs
from kinlog.testing.walker import Walker

JS = KINECT_V2


def reference_extrema(t_ns, pos, axes, side, sign, cutoff_hz=6.0):
    foot = role(JS, "foot_l" if side == "left" else "foot_r")
    s = sign * ((pos[:, foot] - pos[:, role(JS, "pelvis")]) @ axes.forward)
    grid, x, dt = resample_uniform(t_ns, s)
    ok = np.isfinite(x)
    if ok.sum() < 5:
        return np.zeros(0, dtype=np.int64)
    period, _ = dominant_period(x, dt)
    if not np.isfinite(period):
        return np.zeros(0, dtype=np.int64)
    lo_v, hi_v = np.percentile(x[ok], [5, 95])
    filled = np.interp(np.arange(len(x)), np.flatnonzero(ok), x[ok])
    if cutoff_hz > 0 and 1.0 / dt > 2.5 * cutoff_hz and len(filled) > 15:
        filled = filtfilt(*butter(2, cutoff_hz * 2.0 * dt), filled)
    peaks, _ = find_peaks(filled, distance=max(1, int(0.4 * period / dt)), prominence=0.25 * (hi_v - lo_v))
    peaks = peaks[ok[peaks]]
    inner = (peaks > 0) & (peaks < len(x) - 1)
    shift = np.zeros(len(peaks))
    if inner.any():
        p = peaks[inner]
        a, b, c = filled[p - 1], filled[p], filled[p + 1]
        den = a - 2 * b + c
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.where(np.isfinite(den) & (den < 0), 0.5 * (a - c) / den, 0.0)
        shift[inner] = np.clip(np.nan_to_num(d), -0.5, 0.5)
    return grid[peaks] + np.rint(shift * dt * 1e9).astype(np.int64)


def _noisy_walk(seed: int, rate_hz: float):
    rng = np.random.default_rng(seed)
    w = Walker(duration_s=12.0, rate_hz=rate_hz)
    t = w.t_ns()
    n = t.size
    pos = w.body_positions() + rng.normal(0.0, 0.01, (n, len(JS), 3))
    pos[rng.random(n) < 0.08] = np.nan  # dropped frames
    start = int(rng.integers(50, n - 50))
    pos[start:start + 20] = np.nan  # a gap longer than resample_uniform bridges
    return t, pos


@pytest.mark.parametrize("seed, rate_hz", [(1, 30.0), (2, 30.0), (3, 100.0)])
def test_shared_signal_gives_each_extremum_as_alone(seed, rate_hz):
    t, pos = _noisy_walk(seed, rate_hz)
    axes = body_axes(pos, JS)
    for side in ("left", "right"):
        want_hs = reference_extrema(t, pos, axes, side, 1.0)
        want_to = reference_extrema(t, pos, axes, side, -1.0)
        assert len(want_hs) >= 8 and len(want_to) >= 8
        gait._FOOT_SIGNALS.clear()
        assert np.array_equal(toe_offs(t, pos, JS, side, axes=axes), want_to)  # toe offs first
        assert np.array_equal(heel_strikes(t, pos, JS, side, axes=axes), want_hs)  # from the shared signal
        gait._FOOT_SIGNALS.clear()
        assert np.array_equal(heel_strikes(t, pos, JS, side, axes=axes), want_hs)
        assert np.array_equal(toe_offs(t, pos, JS, side, axes=axes), want_to)
    # another sign is computed on its own: a scaled signal has the same extrema
    scaled = gait.foot_extrema(t, pos, JS, "left", axes=axes, sign=2.0)
    assert np.array_equal(scaled, reference_extrema(t, pos, axes, "left", 2.0))


def test_few_signals_are_kept():
    for seed in range(6):
        t, pos = _noisy_walk(10 + seed, 30.0)
        heel_strikes(t, pos, JS, "left")
    assert len(gait._FOOT_SIGNALS) <= gait._FOOT_SIGNALS_KEPT
