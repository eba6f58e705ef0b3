"""kinlog.report.decimate: bounded envelopes that keep every group's extremes."""

from __future__ import annotations

import numpy as np

from kinlog.report.decimate import Decimator


def test_short_series_kept_whole() -> None:
    d = Decimator(["y"], max_points=100)
    t = np.arange(60, dtype=np.int64)
    d.add(t[:30], {"y": np.arange(30.0)})
    d.add(t[30:], {"y": np.arange(30.0, 60.0)})
    assert np.array_equal(d.t_ns, t) and np.array_equal(d.values["y"], np.arange(60.0))


def test_long_series_bounded_and_extremes_kept() -> None:
    rng = np.random.default_rng(0)
    n = 100_000
    t = np.arange(n, dtype=np.int64) * 33_333_333
    y = rng.normal(size=n)
    y[12_345] = 50.0  # a spike must survive
    y[70_000:70_100] = np.nan  # a gap (stays a gap only if a whole group is NaN)
    d = Decimator(["y", "z"], max_points=1000)
    for a in range(0, n, 3600):  # chunk by chunk
        d.add(t[a:a + 3600], {"y": y[a:a + 3600], "z": -y[a:a + 3600]})
    assert len(d.t_ns) <= 1000 and len(d.t_ns) == len(d.values["y"]) == len(d.values["z"])
    assert np.all(np.diff(d.t_ns) >= 0)
    assert np.nanmax(d.values["y"]) == 50.0 and np.nanmin(d.values["z"]) == -50.0
    assert np.nanmin(d.values["y"]) == np.nanmin(y)
    assert set(d.values["y"][np.isfinite(d.values["y"])]) <= set(y[np.isfinite(y)])  # only real samples
