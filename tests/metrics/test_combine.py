"""Statistics combined over windows (kinlog.metrics.combine) equal the whole-series ones."""

from __future__ import annotations

import numpy as np

from kinlog.metrics.bones import nanstd
from kinlog.metrics.combine import CycleSums, Moments
from kinlog.metrics.gait import cycle_consistency, stride_cycles


def test_moments_of_windows_equal_the_whole() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(0.4, 0.02, size=(1000, 3))
    x[rng.random(x.shape) < 0.1] = np.nan
    x[:, 2] = np.nan  # a column without values
    x[5, 2] = 1.0  # ... but one: std undefined (min_count 2), mean 1
    acc = Moments.empty(3)
    for a, b in ((0, 7), (7, 7), (7, 400), (400, 1000)):  # an empty window too
        acc = acc + Moments.of(x[a:b])
    np.testing.assert_allclose(acc.std()[:2], nanstd(x[:, :2]), rtol=1e-12)
    np.testing.assert_allclose(acc.nanmean()[:2], np.nanmean(x[:, :2], axis=0), rtol=1e-12)
    assert np.isnan(acc.std()[2]) and acc.nanmean()[2] == 1.0
    assert acc.n.tolist() == np.isfinite(x).sum(axis=0).tolist()


def test_moments_hand_computed() -> None:
    m = Moments.of(np.array([1.0, 3.0])) + Moments.of(np.array([5.0, np.nan]))
    assert m.n[0] == 3 and m.mean[0] == 3.0 and m.m2[0] == 8.0  # deviations -2, 0, 2
    assert np.isclose(m.std()[0], np.sqrt(8.0 / 3.0))


def test_cycle_sums_give_cycle_consistency() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0, 60_000_000_000, 33_333_333, dtype=np.int64)
    x = 30 + 25 * np.sin(2 * np.pi * t / 1.1e9) + rng.normal(0, 2, len(t))
    strikes = np.arange(200_000_000, 59_000_000_000, 1_100_000_000, dtype=np.int64)
    whole, n = cycle_consistency(t, x, strikes)
    assert n > 40 and 0.8 < whole < 1.0
    half = int(strikes[len(strikes) // 2])
    parts = CycleSums.of(stride_cycles(t, x, strikes, starts=(0, half))) + CycleSums.of(
        stride_cycles(t, x, strikes, starts=(half, int(t[-1]) + 1)))
    assert parts.k == n
    assert abs(parts.score() - whole) < 1e-9
    assert np.isnan(CycleSums.of(stride_cycles(t, x, strikes[:3])).score())  # < 3 cycles
