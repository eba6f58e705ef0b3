"""``resample.interpolate`` gathers its brackets with np.take on flat indices; the values must
be exactly those of the fancy-indexing version it replaced (kept here as the reference), on
random series with gaps, exact hits and times outside the recording."""

from __future__ import annotations

import numpy as np

from kinlog.stages.align.resample import frame_geometry, interpolate, valid_brackets
from kinlog.stages.align.timesync import ClockFit


def _interpolate_fancy(positions, valid, brackets, geo, gap_ns, rows=slice(None)):
    """The interpolation as it was written before (fancy indexing)."""
    prev, nxt = brackets
    ts, q = geo.ts, geo.q[rows]
    il, ir, inside = geo.il[rows], geo.ir[rows], geo.inside[rows]
    n, nj = valid.shape
    pp = prev[il]
    nx = np.where((il + 1 <= n - 1)[:, None], nxt[np.clip(il + 1, 0, n - 1)], n)
    pc = np.clip(pp, 0, n - 1)
    nc = np.clip(nx, 0, n - 1)
    span = ts[nc] - ts[pc]
    ok = (pp >= 0) & (nx < n) & (span <= gap_ns) & inside[:, None]
    a = np.where(span > 0, (q[:, None] - ts[pc]) / np.where(span > 0, span, 1.0), 0.0)
    cols = np.arange(nj)
    p0 = positions[pc, cols]
    out = positions[nc, cols]
    out -= p0
    out *= a[..., None]
    out += p0
    for hit, k in ((geo.hit_l[rows], il), (geo.hit_r[rows], ir)):
        hr = np.flatnonzero(hit & inside)
        if hr.size == 0:
            continue
        use = valid[k[hr]]
        out[hr] = np.where(use[..., None], positions[k[hr]], out[hr])
        ok[hr] |= use
    out[~ok] = np.nan
    return out, ok


def test_interpolate_equals_the_fancy_indexing_version() -> None:
    rng = np.random.default_rng(5)
    for trial in range(40):
        n, nj = int(rng.integers(2, 300)), int(rng.integers(1, 8))
        t = np.cumsum(rng.integers(20_000_000, 45_000_000, n)).astype(np.int64)
        pos = rng.normal(size=(n, nj, 4 if trial % 3 == 0 else 3))  # clean's cross-view pass: 4 values
        valid = rng.random((n, nj)) > rng.uniform(0.0, 0.6)
        pos[~valid] = np.nan
        # reference times: some on the sensor's frames (exact hits), some before and after it
        ref = np.sort(np.concatenate([rng.integers(int(t[0]) - 10**8, int(t[-1]) + 10**8, n),
                                      t[rng.random(n) < 0.3]])).astype(np.int64)
        clock = ClockFit(0, 0.0, int(t[0]), method="assumed") if trial % 2 else \
            ClockFit(int(rng.integers(-5 * 10**6, 5 * 10**6)), float(rng.uniform(-1e-4, 1e-4)), int(t[0]))
        geo = frame_geometry(t, clock, ref)
        br = valid_brackets(valid)
        gap = float(rng.uniform(3e7, 1.5e8))
        rows = slice(int(rng.integers(0, 3)), None)
        want = _interpolate_fancy(pos, valid, br, geo, gap, rows)
        got = interpolate(pos, valid, br, geo, gap, rows)
        assert np.array_equal(got[1], want[1]), trial
        assert np.array_equal(got[0], want[0], equal_nan=True), trial
        assert want[1].any()  # something was interpolated


def test_interpolate_halfway_and_on_a_frame() -> None:
    """Analytic: halfway between two valid samples 40 ms apart; on a frame, the frame itself."""
    t = np.array([0, 40_000_000, 200_000_000], dtype=np.int64)
    pos = np.array([[[0.0, 0.0, 0.0]], [[2.0, 4.0, -2.0]], [[9.0, 9.0, 9.0]]])
    valid = np.ones((3, 1), dtype=bool)
    geo = frame_geometry(t, ClockFit(0, 0.0, 0, method="assumed"), np.array([20_000_000, 40_000_000, 120_000_000]))
    out, ok = interpolate(pos, valid, valid_brackets(valid), geo, 1e8)
    assert ok.tolist() == [[True], [True], [False]]  # the 160 ms gap is longer than 100 ms
    assert out[0, 0].tolist() == [1.0, 2.0, -1.0] and out[1, 0].tolist() == [2.0, 4.0, -2.0]
