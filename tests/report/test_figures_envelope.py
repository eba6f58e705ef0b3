"""``kinlog.report.figures.envelope``: the decimation long series are drawn from."""

from __future__ import annotations

import numpy as np

from kinlog.report.figures import envelope


def test_short_series_are_drawn_as_they_are():
    t = np.arange(10.0)
    y = np.sin(t)
    et, ey = envelope(t, y, max_points=10)
    np.testing.assert_array_equal(et, t)
    np.testing.assert_array_equal(ey, y)


def test_each_bucket_gives_its_extremes_in_time_order():
    t = np.arange(9.0) * 0.5
    y = np.array([0.0, 5.0, 1.0, 2.0, 9.0, 3.0, 4.0, 4.0, 4.0])
    # 2 buckets of 5 samples: [0 5 1 2 9] -> 0 at t=0, 9 at t=2; [3 4 4 4] -> 3 at t=2.5, 4 at t=3
    et, ey = envelope(t, y, max_points=4)
    np.testing.assert_array_equal(et, [0.0, 2.0, 2.5, 3.0])
    np.testing.assert_array_equal(ey, [0.0, 9.0, 3.0, 4.0])
    # reversed: [4 4 4 3 9] -> 3 at t=1.5, 9 at t=2; [2 1 5 0] -> its maximum 5 (t=3.5) comes before 0 (t=4)
    et, ey = envelope(t, y[::-1].copy(), max_points=4)
    np.testing.assert_array_equal(et, [1.5, 2.0, 3.5, 4.0])
    np.testing.assert_array_equal(ey, [3.0, 9.0, 5.0, 0.0])


def test_nan_buckets_keep_the_gap_and_nan_is_skipped():
    t = np.arange(8.0)
    y = np.array([1.0, np.nan, 3.0, 2.0, np.nan, np.nan, np.nan, np.nan])
    et, ey = envelope(t, y, max_points=4)  # buckets [1 nan 3 2] and [nan nan nan nan]
    np.testing.assert_array_equal(et[:2], [0.0, 2.0])
    np.testing.assert_array_equal(ey[:2], [1.0, 3.0])
    assert np.isnan(ey[2:]).all()


def test_long_series_keep_range_and_size():
    rng = np.random.default_rng(0)
    t = np.arange(108_000) / 30.0  # one hour at 30 Hz
    y = np.cumsum(rng.normal(size=t.size))
    et, ey = envelope(t, y)
    assert len(et) <= 4000 and (np.diff(et) >= 0).all()
    assert ey.min() == y.min() and ey.max() == y.max()
    assert set(ey.tolist()) <= set(y.tolist())


def _axes(width_in: float = 9.0):
    from kinlog.report.figures import _figure, _panels

    fig = _figure(width_in, 3.0)
    (ax,) = _panels(fig, 1, top_in=0.4, bottom_in=0.5, gap_in=0.0)
    return fig, ax


def test_trace_draws_a_short_series_point_for_point():
    from kinlog.report.figures import _trace

    _fig, ax = _axes()
    t = np.arange(1000) / 30.0  # 1000 samples < 2 x 875 pixel columns of a 9-inch figure
    y = np.sin(t)
    _trace(ax, t, y, "C0", 0.9)
    (line,) = ax.get_lines()
    np.testing.assert_array_equal(line.get_xdata(), t)
    np.testing.assert_array_equal(line.get_ydata(), y)
    assert not ax.collections


def test_trace_draws_a_long_series_as_the_band_of_its_extremes():
    from kinlog.report.figures import DPI, _trace

    fig, ax = _axes()
    rng = np.random.default_rng(3)
    t = np.arange(108_000) / 30.0  # one hour at 30 Hz
    y = np.cumsum(rng.normal(size=t.size))
    y[50_000:51_000] = np.nan  # 33 s without data: a gap of several columns
    _trace(ax, t, y, "C1", 0.8)
    assert not ax.get_lines()
    (band,) = ax.collections
    xy = np.concatenate([p.vertices for p in band.get_paths()])
    columns = int(ax.get_position().width * 9.0 * DPI)
    assert len(xy) <= 2 * (2 * columns + 3)  # upper and lower edges of one point per bucket (+ closing)
    assert xy[:, 1].max() == np.nanmax(y) and xy[:, 1].min() == np.nanmin(y)
    assert len(band.get_paths()) == 2  # the NaN stretch splits the band in two
    gap = (xy[:, 0] > t[50_000] + 1.0) & (xy[:, 0] < t[51_000] - 1.0)
    assert not gap.any()
