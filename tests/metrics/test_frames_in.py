"""gait.frames_in: the frames of each window, by binary search on an ascending series."""

import numpy as np

from kinlog.metrics.gait import frames_in, knee_rom_per_cycle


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
