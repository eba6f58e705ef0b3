"""check_plausible's fast path refuses exactly what the full check refuses."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.errors import InputError
from kinlog.io.reader import MAX_ABS_POSITION_M, check_plausible


def _bad_reference(pos, valid):
    with np.errstate(invalid="ignore"):
        far = np.abs(pos) > MAX_ABS_POSITION_M
    return bool((far.any(axis=-1) | (valid & ~np.isfinite(pos).all(axis=-1))).any())


@pytest.mark.parametrize("case", range(40))
def test_fast_path_agrees_with_the_full_check(case):
    rng = np.random.default_rng(case)
    pos = rng.normal(0.0, 2.0, size=(30, 25, 3))
    valid = rng.random((30, 25)) > 0.2
    pos[~valid] = np.nan
    f, j, c = rng.integers(30), rng.integers(25), rng.integers(3)
    # one damage per case: none, far, at the bound, inf, -inf, NaN where valid, everything NaN
    kind = case % 7
    if kind == 1:
        pos[f, j, c] = MAX_ABS_POSITION_M * 1.01 * rng.choice([-1, 1])
    elif kind == 2:
        pos[f, j, c] = -MAX_ABS_POSITION_M  # |x| <= 20 m is possible
    elif kind in (3, 4):
        pos[f, j, c] = np.inf if kind == 3 else -np.inf
        valid[f, j] = bool(case % 2)  # infinity is far whether valid or not
    elif kind == 5:
        valid[f, j], pos[f, j, c] = True, np.nan
    elif kind == 6:
        pos[:] = np.nan
        valid[:] = case % 2 == 0
    expect_bad = _bad_reference(pos, valid)
    assert expect_bad == (kind in (1, 3, 4, 5) or (kind == 6 and case % 2 == 0))
    if expect_bad:
        with pytest.raises(InputError, match="outside the physically possible"):
            check_plausible("f.mcap", "/t", np.arange(30), pos, valid)
    else:
        check_plausible("f.mcap", "/t", np.arange(30), pos, valid)
