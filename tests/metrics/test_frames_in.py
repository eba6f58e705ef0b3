"""gait.frames_in: the frames of each window, by binary search on an ascending series; the stride
loops that use it (knee_rom_per_cycle, stride_cycles) give what their per-stride masks gave."""

import numpy as np

from kinlog.metrics.gait import frames_in, knee_rom_per_cycle, stride_cycles


def test_windows_half_open_and_closed():
    t = np.array([0, 10, 20, 20, 30, 40, 50], dtype=np.int64)
    b = np.array([10, 20, 45, 45, 5], dtype=np.int64)
    half = [t[s].tolist() for s in frames_in(t, b)]
    closed = [t[s].tolist() for s in frames_in(t, b, closed=True)]
    assert half == [[10], [20, 20, 30, 40], [], []]  # [45, 45) and [45, 5) are empty
    assert closed == [[10, 20, 20], [20, 20, 30, 40], [], []]


def test_slices_select_what_masks_select():
    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(0, 10_000, 500)).astype(np.int64)
    b = np.sort(rng.integers(-100, 10_100, 30)).astype(np.int64)
    x = rng.normal(size=t.size)
    for closed in (False, True):
        for sel, s0, s1 in zip(frames_in(t, b, closed), b[:-1], b[1:], strict=True):
            mask = (t >= s0) & ((t <= s1) if closed else (t < s1))
            assert isinstance(sel, slice)
            assert x[sel].tobytes() == x[mask].tobytes()
    # a series not in time order gets masks, the same frames
    shuffled = rng.permutation(t)
    for sel, s0, s1 in zip(frames_in(shuffled, b), b[:-1], b[1:], strict=True):
        assert np.array_equal(shuffled[sel], shuffled[(shuffled >= s0) & (shuffled < s1)])


def test_knee_rom_of_a_known_triangle_wave():
    t = np.arange(0, 3_000_000_000, 10_000_000, dtype=np.int64)  # 3 s at 100 Hz
    phase = (t % 1_000_000_000) / 1e9
    angle = 10.0 + 40.0 * np.minimum(phase, 1.0 - phase) / 0.5  # 10..50 deg per 1 s stride
    strikes = np.array([0, 1_000_000_000, 2_000_000_000], dtype=np.int64)
    np.testing.assert_allclose(knee_rom_per_cycle(t, angle, strikes), [40.0, 40.0])


def reference_stride_cycles(t, x, st, n_points=101, min_cover=0.8):
    """stride_cycles as it was: a mask and np.linspace per stride."""
    dur = np.diff(st)
    med = np.median(dur)
    cycles = []
    for s0, s1, d in zip(st[:-1], st[1:], dur, strict=True):
        if d > 1.6 * med:
            continue
        sel = (t >= s0) & (t <= s1)
        v = x[sel]
        ok = np.isfinite(v)
        if sel.sum() < 5 or ok.mean() < min_cover:
            continue
        tt = (t[sel][ok] - s0).astype(np.float64)
        cycles.append(np.interp(np.linspace(0.0, float(d), n_points), tt, v[ok]))
    return np.asarray(cycles).reshape(-1, n_points)


def test_stride_cycles_as_the_per_stride_masks_and_linspace_gave():
    rng = np.random.default_rng(8)
    t = np.cumsum(rng.integers(30_000_000, 36_000_000, 900)).astype(np.int64)
    x = np.sin(2 * np.pi * t / 1.07e9) + rng.normal(0.0, 0.05, t.size)
    x[rng.random(t.size) < 0.1] = np.nan
    x[300:330] = np.nan  # a stride with too few values
    st = np.sort(rng.choice(t, 26, replace=False))
    st = np.r_[st, st[-1] + 4_000_000_000]  # and one far too long
    got = stride_cycles(t, x, st)
    want = reference_stride_cycles(t, x, st)
    assert got.shape[0] >= 10
    assert got.tobytes() == want.tobytes()
