"""The fine clock search's steps (kinlog.stages.align.timesync._estimate_clock) on hand-made
inputs: the grid layout's index bookkeeping and the offset/drift fit of step 6."""

from __future__ import annotations

import dataclasses

import numpy as np

from kinlog.stages.align.params import TimeSyncParams
from kinlog.stages.align.timesync import _layout, fit_offsets
from tests.stages.align.test_align import session

P = TimeSyncParams()


def _lay(center_s: float = 0.03, half_s: float = 0.25):
    sk, _ = session(1, duration=40.0)
    return _layout(sk["kinect3"], sk["kinect1"], P, center_s, half_s), sk


def test_layout_puts_both_grids_on_one_lag_axis() -> None:
    lay, sk = _lay()
    dt = 1.0 / P.signal_rate_hz
    assert lay.dt == dt
    # sensor grid sample k + base is reference grid sample k at zero lag (the centre)
    k = np.arange(max(0, -lay.base), min(lay.g_ref.size, lay.g_sen.size - lay.base))
    assert k.size > 1000
    np.testing.assert_allclose(lay.g_sen[k + lay.base], lay.g_ref[k], atol=1e-9)
    # the lags: the +-0.25 s search window plus the window search half width on both sides
    assert (lay.m_lo, lay.m_hi) == (-60, 60)
    assert lay.wl == round(P.window_search_s / dt)
    assert lay.n_full == 121 + 2 * lay.wl and lay.lag_lo == -60 - lay.wl
    sl = lay.around(0)
    assert sl.stop - sl.start == 2 * lay.wl + 1 and sl.start == 60  # lag 0 is search index 60 + wl - wl
    # windows: window_s long every window_step_s over the reference span, whole blocks
    assert lay.block == round(P.window_step_s / dt) and lay.per_win == round(P.window_s / P.window_step_s)
    span = (sk["kinect3"].t_ns[-1] - sk["kinect3"].t_ns[0]) / 1e9
    assert abs(lay.span - span) <= dt
    np.testing.assert_allclose(lay.starts, np.arange(0.0, lay.span - P.window_s + 1e-9, P.window_step_s))


def test_offset_and_drift_fit_recovers_a_line_and_drops_an_alias() -> None:
    lay, _ = _lay()
    t0_rel = 0.3
    wt = np.arange(5.0, 40.0, 5.0)  # window centres, s
    wo = 0.021 + 80e-6 * (wt - t0_rel)  # offsets on an exact line
    wo_alias = wo.copy()
    wo_alias[3] += 0.55  # one window jumped a step alias
    off, off_std, drift, drift_std, kt, ko = fit_offsets(wt, wo_alias, 0.02, t0_rel, lay, P)
    assert kt.size == wt.size - 1 and not np.isin(wt[3], kt)
    assert abs(off - 0.021) < 1e-12 and abs(drift - 80e-6) < 1e-12
    # no scatter about the line: the standard errors are the floor alone, and 0 for the drift
    assert abs(off_std - P.offset_std_floor_s) < 1e-12 and drift_std < 1e-12
    # without the drift fit: the mean offset and its standard error (windows overlap: inflated)
    q = dataclasses.replace(P, fit_drift=False)
    off2, off_std2, drift2, _ds, _kt, _ko = fit_offsets(wt, wo, 0.02, t0_rel, lay, q)
    inflate = np.sqrt(P.window_s / P.window_step_s)
    se = np.std(wo, ddof=1) / np.sqrt(wo.size) * inflate
    assert drift2 == 0.0 and abs(off2 - wo.mean()) < 1e-15
    assert abs(off_std2 - np.hypot(se, P.offset_std_floor_s)) < 1e-15
    # fewer than two windows: the global peak's offset, no standard error
    off3, off_std3, *_ = fit_offsets(wt[:1], wo[:1], 0.02, t0_rel, lay, P)
    assert off3 == 0.02 and np.isnan(off_std3)
