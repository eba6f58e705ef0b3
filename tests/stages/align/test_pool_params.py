"""PoolParams: its declared constraints, checked at their bounds, name the field."""

from __future__ import annotations

import pytest

from kinlog.params import InvalidParameter
from kinlog.stages.align.params import RigidParams
from kinlog.stages.align.pool import DEFAULT_MAX_CHI2, PoolParams


def test_bounds_name_the_field() -> None:
    assert PoolParams(max_disagreement_chi2=1e-9).max_disagreement_chi2 == 1e-9
    assert PoolParams(min_sessions=1).min_sessions == 1
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InvalidParameter) as ei:
            PoolParams(max_disagreement_chi2=bad)
        assert ei.value.key == "max_disagreement_chi2"
    for bad_n in (0, 1.5, True):
        with pytest.raises(InvalidParameter) as ei:
            PoolParams(min_sessions=bad_n)
        assert ei.value.key == "min_sessions"
    with pytest.raises(InvalidParameter) as ei:
        PoolParams(rigid={"prior_deg": 1.0})
    assert ei.value.key == "rigid"
    assert PoolParams().max_disagreement_chi2 == DEFAULT_MAX_CHI2 and isinstance(PoolParams().rigid, RigidParams)
