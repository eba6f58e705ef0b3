"""kinlog.stages.clean.resampled: the cross-view pass's resampling remembered between rounds
gives exactly what resampling everything again gives, and resamples only the changed joints."""

from __future__ import annotations

import numpy as np
import pytest

import kinlog.stages.clean.resampled as rs
from kinlog.stages.align.resample import frame_geometry, interpolate, valid_brackets
from kinlog.stages.align.timesync import ClockFit
from kinlog.stages.clean.resampled import Resampler, changed_joints
from kinlog.types import RigidTransform

N, J = 240, 7
GAP_NS = 0.1e9


def _series(rng: np.random.Generator, d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An other's host times (30 Hz, a few dropped frames), values (N, J, d), valid (N, J)."""
    t = np.cumsum(np.where(rng.random(N) < 0.05, 66_666_667, 33_333_333)).astype(np.int64)
    valid = rng.random((N, J)) < 0.85
    src = np.where(valid[..., None], rng.normal(size=(N, J, d)), np.nan)
    return t, src, valid


def _fresh(src: np.ndarray, valid: np.ndarray, geo, rows: slice) -> tuple[np.ndarray, np.ndarray]:
    return interpolate(src, valid, valid_brackets(valid), geo, GAP_NS, rows)


@pytest.mark.parametrize("d", [3, 4])
def test_rounds_give_what_resampling_everything_gives(d: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(d)
    t, src, valid = _series(rng, d)
    clock = ClockFit(offset_ns=12_345_678, drift=2e-5, t0_ns=int(t[0]))
    target = t[5:-5] - 4_000_000  # the judged sensor's frames on the reference clock
    cache = Resampler()
    cache.geometry[("b", "a")] = geo = frame_geometry(t, clock, target)
    widths: list[int] = []
    real = rs.interpolate

    def counting(s, v, *a, **k):  # type: ignore[no-untyped-def]
        widths.append(v.shape[1])
        return real(s, v, *a, **k)

    monkeypatch.setattr(rs, "interpolate", counting)
    rows = slice(0, target.size)
    x0, ok0 = cache.resample("b", "a", src, valid, GAP_NS, rows)
    np.testing.assert_array_equal(x0, _fresh(src, valid, geo, rows)[0])
    np.testing.assert_array_equal(ok0, _fresh(src, valid, geo, rows)[1])
    # round 2: the same values in new arrays -> nothing resampled, the same result
    x1, ok1 = cache.resample("b", "a", src.copy(), valid.copy(), GAP_NS, rows)
    assert x1 is x0 and ok1 is ok0 and widths == [J]
    # round 3: joint 2 loses samples (calls left out), joint 5 relabelled values; invalid
    # samples changing their (unused) values change nothing
    src2, valid2 = src.copy(), valid.copy()
    valid2[40:60, 2] = False
    src2[valid[:, 5], 5] += 0.25
    src2[~valid[:, 4], 4] = 7.0
    assert list(changed_joints(src, valid, src2, valid2)) == [2, 5]
    x2, ok2 = cache.resample("b", "a", src2, valid2, GAP_NS, rows)
    ref_x, ref_ok = _fresh(src2, valid2, geo, rows)
    np.testing.assert_array_equal(x2, ref_x)
    np.testing.assert_array_equal(ok2, ref_ok)
    assert widths == [J, 2]
    assert not np.array_equal(x2[:, 5], x0[:, 5], equal_nan=True)
    with pytest.raises(ValueError):
        x2[0, 0, 0] = 1.0  # shared with later rounds: read-only


def test_a_pair_skipped_for_a_round_is_resampled_whole() -> None:
    rng = np.random.default_rng(9)
    t, src, valid = _series(rng, 3)
    clock = ClockFit(offset_ns=0, drift=0.0, t0_ns=int(t[0]))
    cache = Resampler()
    for judged in ("a", "c"):
        cache.geometry[("b", judged)] = frame_geometry(t, clock, t[::2])
    rows = slice(0, t[::2].size)
    cache.resample("b", "a", src, valid, GAP_NS, rows)
    cache.resample("b", "c", src, valid, GAP_NS, rows)
    v1 = valid.copy()
    v1[:, 0] = False
    cache.resample("b", "c", src, v1, GAP_NS, rows)  # "a" not judged this round
    v2 = v1.copy()
    v2[:, 3] = False
    x, ok = cache.resample("b", "a", src, v2, GAP_NS, rows)  # two versions later
    ref_x, ref_ok = _fresh(src, v2, cache.geometry[("b", "a")], rows)
    np.testing.assert_array_equal(x, ref_x)
    np.testing.assert_array_equal(ok, ref_ok)
    assert not ok[:, [0, 3]].any()


def test_placed_moves_valid_finite_samples_once() -> None:
    rng = np.random.default_rng(2)
    pos = rng.normal(size=(10, J, 3))
    pos[3, 1, 2] = np.nan
    valid = np.ones((10, J), dtype=bool)
    valid[4, 0] = False
    tf = RigidTransform(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.array([1.0, 2.0, 3.0]))
    cache = Resampler()
    p, ok = cache.placed("a", pos, valid, tf)
    assert not ok[3, 1] and not ok[4, 0] and ok.sum() == 10 * J - 2
    np.testing.assert_array_equal(p[5, 2], [1.0 - pos[5, 2, 1], 2.0 + pos[5, 2, 0], 3.0 + pos[5, 2, 2]])
    assert np.isnan(p[3, 1]).all() and np.isnan(p[4, 0]).all()
    assert cache.placed("a", pos, valid, tf)[0] is p
    assert cache.placed("a", pos.copy(), valid, tf)[0] is not p
