"""Align: the FFT correlation sums, drift tracking on long sessions, the pair cap of the rigid
fit, and applying a session's own calibration (clocks included). Analytic and synthetic
cases from the walker of ``test_align`` (no timing here: speed is in benchmarks/bench_align.py)."""

from __future__ import annotations

import dataclasses

import numpy as np

from kinlog.stages.align import AlignParams, align_session
from kinlog.stages.align.timesync import _corr_curves, estimate_clock
from tests.stages.align.test_align import RIG, rel_truth, rot_err_deg, session, true_offset_ns

# the truth here is relative to kinect3: these stage runs pin the reference ("auto" is
# tested in test_align_reference.py; on these all-TRACKED sessions it picks the sensor with most frames)
K3 = AlignParams(reference="kinect3")


def _direct_curves(r: np.ndarray, s: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """Masked Pearson r lag by lag, straight from the definition (NaN where < 10 pairs)."""
    out = np.full((lags.size, r.shape[1]), np.nan)
    for li, lag in enumerate(lags):
        for c in range(r.shape[1]):
            k = np.arange(r.shape[0])
            k = k[(k + lag >= 0) & (k + lag < s.shape[0])]
            x, y = r[k, c], s[k + lag, c]
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.sum() < 10:
                continue
            x, y = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
            den = np.sqrt((x * x).sum() * (y * y).sum())
            out[li, c] = (x * y).sum() / den if den > 0 else 0.0
    return out


def test_fft_correlation_equals_the_definition() -> None:
    rng = np.random.default_rng(3)
    r = rng.normal(size=(700, 3))
    s = np.concatenate([rng.normal(size=(40, 3)), r + 0.3 * rng.normal(size=r.shape)])  # r delayed by 40
    r[rng.random(r.shape) < 0.2] = np.nan
    s[rng.random(s.shape) < 0.2] = np.nan
    s[:300, 2] = np.nan  # a channel missing for a while
    lags = np.arange(-60, 90)
    got, cnt = _corr_curves(r, s, lags)
    want = _direct_curves(r, s, lags)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.nanmax(np.abs(got - want)) < 1e-12
    assert (np.nanargmax(got, axis=0) == np.flatnonzero(lags == 40)[0]).all()
    assert cnt.max() <= 700


def test_drift_followed_beyond_the_global_span() -> None:
    """A drift of 4000 ppm moves the offset by 0.32 s over 80 s: +-0.16 s about the mean, more
    than the fine search half width (0.1 s) around one global peak (searching around it, only
    9 of the 14 windows find their peak). With the global span cut to 20 s the windows must
    follow the drift, all be accepted and the drift fit recover it."""
    none = {s: 0.0 for s, *_ in RIG}
    sk, truth = session(2, duration=80.0, noise=0.002, offsets_ms=none, drift_ppm=dict(none, kinect1=4000.0))
    # the fine search on its own (a numeric window): this is about following the drift
    p = dataclasses.replace(AlignParams().timesync, global_span_s=20.0, max_offset_s=0.5)
    c = estimate_clock(sk["kinect3"], sk["kinect1"], p)
    assert abs(c.drift - 4000e-6) < 50e-6
    assert abs(c.offset_ns - true_offset_ns(truth, sk["kinect1"], "kinect1")) < 3e6
    assert c.window_t_ns.size >= 13  # windows across the whole session were accepted


def test_rigid_fit_on_a_frame_subsample() -> None:
    """The pair cap keeps every k-th frame: the transform stays right."""
    sk, truth = session(7, duration=30.0)
    rp = dataclasses.replace(AlignParams().rigid, max_pairs=2000)
    res = align_session(sk, dataclasses.replace(K3, rigid=rp))
    for s in sk:
        assert rot_err_deg(res.calibrations[s].transform, rel_truth(truth, s)) < 0.5, s
        if s != "kinect3":
            assert res.calibrations[s].n_pairs <= 2 * 2000, s


def test_use_calibration_clocks_applies_the_given_clocks() -> None:
    sk, truth = session(8, duration=30.0)
    first = align_session(sk, K3)
    moved = {s: dataclasses.replace(c, clock_offset_ns=c.clock_offset_ns + (7_000_000 if s == "kinect1" else 0))
             for s, c in first.calibrations.items()}
    given = align_session(sk, K3, calibrations=moved, use_calibration_clocks=True)
    assert given.clocks["kinect1"].offset_ns == first.clocks["kinect1"].offset_ns + 7_000_000
    assert given.clocks["kinect1"].method == "calibration"
    assert given.calibrations["kinect1"].clock_offset_ns == moved["kinect1"].clock_offset_ns
    for s in ("kinect2", "kinect4", "kinect5"):
        assert given.clocks[s].offset_ns == first.clocks[s].offset_ns
        assert given.clocks[s].drift == first.clocks[s].drift
        np.testing.assert_allclose(given.aligned[s].positions, first.aligned[s].positions, atol=1e-9, equal_nan=True)
    # without the option the clocks are estimated again (the 7 ms are not taken)
    est = align_session(sk, K3, calibrations=moved)
    assert est.clocks["kinect1"].method == "xcorr"
    assert abs(est.clocks["kinect1"].offset_ns - true_offset_ns(truth, sk["kinect1"], "kinect1")) < 5e6
