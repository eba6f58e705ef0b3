"""kinlog.stages.robust: the masked median over the sensor axis against numpy's nanmedian
(both of its paths: the sort for small arrays and the min/max network), and ``median_of``
(one array per sensor) against it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from kinlog.stages.robust import masked_median, median_of


def _reference(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """nanmedian over the sensor axis (-3) with the invalid entries as NaN (NaN where none)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices
        return np.nanmedian(np.where(valid[..., None], x, np.nan), axis=-3)


@pytest.mark.parametrize("n_sensors", [1, 2, 3, 4, 5, 6, 7])
@pytest.mark.parametrize("frames", [2, 300])  # 2 frames: the sort path; 300: the network
def test_masked_median_is_the_nanmedian_of_the_valid_entries(n_sensors: int, frames: int) -> None:
    rng = np.random.default_rng(n_sensors * 100 + frames)
    x = rng.normal(size=(frames, n_sensors, 25, 3)) * rng.lognormal(size=(1, n_sensors, 1, 1))
    valid = rng.random((frames, n_sensors, 25)) < 0.7
    valid[0, :, 0] = False  # a joint-frame no sensor has: NaN
    valid[-1, :, 1] = True  # one every sensor has
    got = masked_median(x, valid)
    np.testing.assert_array_equal(got, _reference(x, valid))
    assert np.isnan(got[0, 0]).all()
    # every count of valid sensors occurs, so each count's middle rows were used
    assert set(np.unique(valid.sum(axis=1))) >= set(range(n_sensors + 1)) or frames == 2


def test_masked_median_by_hand_and_median_of_the_same() -> None:
    # 4 sensors, one joint, 2000 frames of the same values: 1, 5, 2 and 9 (valid pattern per frame)
    vals = np.array([1.0, 5.0, 2.0, 9.0])
    x = np.broadcast_to(vals[None, :, None, None], (2000, 4, 1, 3)).copy()
    valid = np.ones((2000, 4, 1), dtype=bool)
    valid[1, 3] = False          # 1, 5, 2 -> 2
    valid[2, 1:] = False         # 1 -> 1
    valid[3, [0, 2]] = False     # 5, 9 -> 7
    valid[4] = False             # none -> NaN
    med = masked_median(x, valid)[:, 0, 0]
    assert med[0] == 3.5 and med[1] == 2.0 and med[2] == 1.0 and med[3] == 7.0 and np.isnan(med[4])
    got = median_of([x[:, i] for i in range(4)], [valid[:, i] for i in range(4)])
    np.testing.assert_array_equal(got, masked_median(x, valid))


@pytest.mark.parametrize("frames", [3, 500])
def test_median_of_equals_masked_median_of_the_stack(frames: int) -> None:
    rng = np.random.default_rng(frames)
    xs = [rng.normal(size=(frames, 25, 3)) for _ in range(4)]
    vs = [rng.random((frames, 25)) < 0.8 for _ in range(4)]
    got = median_of(xs, vs)
    np.testing.assert_array_equal(got, masked_median(np.stack(xs, axis=-3), np.stack(vs, axis=-2)))
    np.testing.assert_array_equal(got, _reference(np.stack(xs, axis=-3), np.stack(vs, axis=-2)))
