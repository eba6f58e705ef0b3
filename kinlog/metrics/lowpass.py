"""Zero-phase low-pass of a series with gaps, run by run (the knee flexion of the stride table,
``gait_events.filtered_knee_flexion``), and the median frame interval of a series.

Each contiguous run of values is splined onto a uniform grid, filtered there forwards and
backwards and read back at its own times (``lowpass_runs``); the scipy calls this makes once
per run go through ``metrics.runfilter``'s lean equivalents, bit for bit the same numbers.

Pure numpy (+ scipy): no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.metrics.runfilter import butter2, filtfilt_odd, spline_runs

# low-pass cut-off of the knee flexion for per-stride ranges, peaks and curves (Winter 2009)
KNEE_CUTOFF_HZ = 6.0
# a run of valid samples ends at an interval longer than this (a dropped frame or more)
RUN_GAP_S = 0.1
# every run is filtered on a grid of at least this rate: the same response at any frame rate
FILTER_RATE_HZ = 200.0


def frame_interval_s(t_ns: np.ndarray) -> float:
    """Median frame interval in seconds (NaN for fewer than two frames)."""
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size < 2:
        return float("nan")
    d = np.diff(t)
    d = d[d > 0]
    return float(np.median(d)) / 1e9 if d.size else float("nan")


@dataclass(frozen=True)
class Lowpassed:
    """A low-passed series: ``values`` float64 (n,) (NaN where the input was, and where a run
    was too short to filter); ``dropped`` the number of input values left out (too short runs);
    ``filtered`` False when the rate is too low for the cut-off (values then unfiltered)."""

    values: np.ndarray
    dropped: int
    filtered: bool


def lowpass_runs(t_ns: np.ndarray, x: np.ndarray, cutoff_hz: float = KNEE_CUTOFF_HZ,
                 run_gap_s: float = RUN_GAP_S) -> Lowpassed:
    """Zero-phase low-pass of a series with gaps, each contiguous run of values on its own.

    t_ns int64 (n,) ascending; x float64 (n,), NaN = missing. A run is a maximal stretch of
    finite values with no interval over ``run_gap_s`` (s) between them; gaps are never filled
    or bridged. Each run is interpolated (cubic spline) onto a uniform grid of at least
    ``FILTER_RATE_HZ`` (its own rate if higher), filtered there by a 2nd-order Butterworth at
    ``cutoff_hz`` forwards and backwards (``scipy.signal.sosfiltfilt``: zero phase, 4th-order
    response; Winter 2009, 6 Hz for gait kinematics) and read back at its own times (cubic
    spline). The common grid gives a 30 Hz and a 100 Hz series the same response: filtered at
    their own rates, the bilinear transform's frequency warping cuts a 30 Hz series' 6-15 Hz
    content several times harder (a stride's knee range 0.4 deg below the same motion at
    100 Hz). A run shorter than one period of the cut-off or of fewer than 4 samples, or
    sampled at no more than 2.5 x the cut-off, cannot be filtered honestly: its values become
    NaN (counted in ``dropped``). ``cutoff_hz <= 0`` returns ``x`` unchanged; a series whose
    median rate is not above 2.5 x the cut-off is returned unfiltered with ``filtered`` False.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    dt = frame_interval_s(t)
    if cutoff_hz <= 0:
        return Lowpassed(x.copy(), 0, True)
    if not (np.isfinite(dt) and 1.0 / dt > 2.5 * cutoff_hz):
        return Lowpassed(x.copy(), 0, False)
    out = np.full(x.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(x))
    if ok.size == 0:
        return Lowpassed(out, 0, True)
    runs = _runs(t, ok, cutoff_hz, run_gap_s)
    if runs.bounds.size > 1:
        out[runs.index] = _filter_runs(runs, x[runs.index], cutoff_hz)
    return Lowpassed(out, runs.dropped, True)


@dataclass(frozen=True)
class _Runs:
    """``lowpass_runs``' runs one after the other: frame ``index`` (n,), times ``tr`` (n,) s from
    the run's first frame, run r at ``bounds[r]:bounds[r + 1]``; its filter grid (uniform, s) at
    ``grid[g_bounds[r]:g_bounds[r + 1]]``; ``dropped``: frames of runs too short to filter."""

    index: np.ndarray
    tr: np.ndarray
    bounds: np.ndarray
    grid: np.ndarray
    g_bounds: np.ndarray
    dropped: int


def _runs(t: np.ndarray, ok: np.ndarray, cutoff_hz: float, run_gap_s: float) -> _Runs:
    """The runs of the valid frames ``ok`` (int (n,) ascending) of ``t`` (int64 ns), for all runs
    at once in the arithmetic the per-run loop had: a repeated time stamp keeps its first value;
    a run is filtered when it has >= 4 frames, spans >= 1 / cutoff and its median interval is
    below 1 / (2.5 cutoff); its grid is ``np.linspace(0, tr[-1], ceil(tr[-1] / step) + 1)``
    with step = min(median interval, 1 / FILTER_RATE_HZ)."""
    dt_ok = np.diff(t[ok])
    start = np.zeros(ok.size, dtype=bool)
    start[0] = True
    start[1:] = (np.diff(ok) > 1) | (dt_ok > run_gap_s * 1e9)
    keep = np.ones(ok.size, dtype=bool)
    keep[1:] = dt_ok > 0
    keep |= start
    run_of = (np.cumsum(start) - 1)[keep]
    idx = ok[keep]
    sizes = np.bincount(run_of, minlength=int(start.sum()))
    first = np.cumsum(sizes) - sizes
    tr = (t[idx] - np.repeat(t[idx[first]], sizes)) / 1e9
    med = _run_medians(np.diff(tr), run_of, sizes)
    last = tr[first + sizes - 1]
    with np.errstate(invalid="ignore"):
        good = (sizes >= 4) & ~(last < 1.0 / cutoff_hz) & ~(med * 2.5 * cutoff_hz >= 1.0)
    dropped = int(sizes[~good].sum())
    sel = np.repeat(good, sizes)
    idx, tr, sizes, last = idx[sel], tr[sel], sizes[good], last[good]
    m = np.ceil(last / np.minimum(med[good], 1.0 / FILTER_RATE_HZ)).astype(np.int64) + 1
    g_bounds = np.concatenate(([0], np.cumsum(m)))
    local = (np.arange(g_bounds[-1]) - np.repeat(g_bounds[:-1], m)).astype(np.float64)
    grid = local * np.repeat((last - 0.0) / (m - 1).astype(np.float64), m) + 0.0  # linspace's steps
    grid[g_bounds[1:] - 1] = last  # and its exact end
    return _Runs(idx, tr, np.concatenate(([0], np.cumsum(sizes))), grid, g_bounds, dropped)


def _run_medians(d: np.ndarray, run_of: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """``np.median`` of each run's intervals (``d`` = np.diff of the runs' times one after the
    other, the run of each frame ``run_of``), float64 (n_runs,); NaN for a run of one frame."""
    inside = run_of[1:] == run_of[:-1]
    rid = run_of[1:][inside]
    v = d[inside]
    v = v[np.lexsort((v, rid))]
    count = np.maximum(sizes - 1, 0)
    off = np.cumsum(count) - count
    half = count // 2
    out = np.full(sizes.size, np.nan)
    odd = count % 2 == 1
    out[odd] = v[off[odd] + half[odd]]
    even = (count % 2 == 0) & (count > 0)
    pair = np.stack((v[off[even] + half[even] - 1], v[off[even] + half[even]]), axis=1)
    out[even] = pair.mean(axis=1)
    return out


def _filter_runs(runs: _Runs, x: np.ndarray, cutoff_hz: float) -> np.ndarray:
    """``lowpass_runs``' filtered values of ``runs`` (``x`` float64 (n,) their values): every
    run's spline onto its grid, the grid's Butterworth at ``cutoff_hz`` forwards and backwards,
    the spline back at the run's times (``runfilter``: scipy's CubicSpline / butter /
    sosfiltfilt bit for bit, the splines of all runs in one solve)."""
    gb = runs.g_bounds
    on_grid = spline_runs(runs.tr, x, runs.bounds, runs.grid, gb)
    filtered = [filtfilt_odd(*butter2(cutoff_hz * 2.0 * (runs.grid[i + 1] - runs.grid[i])), on_grid[i:j])
                for i, j in zip(gb[:-1].tolist(), gb[1:].tolist(), strict=True)]
    return spline_runs(runs.grid, np.concatenate(filtered), gb, runs.tr, runs.bounds)
