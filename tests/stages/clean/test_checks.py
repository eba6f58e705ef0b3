"""The clean-check registry: the built-in checks in their declared order, a check registered
from this file runs where it was placed (the first reason wins, so the place matters), and
bad registrations are refused."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kinlog.errors import ParameterError
from kinlog.joints import KINECT_V2
from kinlog.stages.clean import CleanParams, checks, clean_sensor
from kinlog.types import Reason
from tests.stages.clean.clean_toy import as_raw, walker

BUILTIN = ("tracking", "leg_swap", "region", "velocity", "structure", "lateral", "twin", "bone", "phase")
HAND = KINECT_V2.joints.index("HandLeft")
N = 60


def _only_region() -> CleanParams:
    """Every check off but the region (and no K-means, no Table I rule): the reasons are
    exactly what the region check and the registered one decide."""
    p = CleanParams()
    off = {name: replace(getattr(p, name), enabled=False) for name in ("tracking", "leg_swap", "velocity", "bone",
                                                                       "phase", "kmeans")}
    return replace(p, region=replace(p.region, structure=False), unusable=False, **off)


def _toy():
    pos = walker(N, seed=3)
    pos[10:15, HAND, 2] += 20.0  # 20 m behind the subject: outside the region box
    return as_raw("kinect1", pos)


def _mark_hand(s: checks.Series, params: CleanParams) -> None:
    """The extra check: HandLeft of frames 10-19 -> BONE_LENGTH."""
    mask = np.zeros(s.reason.shape, bool)
    mask[10:20, HAND] = True
    s.reject(mask, Reason.BONE_LENGTH)


@pytest.fixture
def extra():
    yield "hand-test"
    if "hand-test" in checks.names():
        checks.unregister("hand-test")


def test_builtin_order():
    assert checks.names() == BUILTIN


def test_without_the_extra_check_only_the_region_rejects():
    r = clean_sensor(_toy(), _only_region()).skeletons.reason
    assert (r[10:15, HAND] == Reason.REGION).all()
    expect = np.full(r.shape, Reason.OK)
    expect[10:15, HAND] = Reason.REGION
    np.testing.assert_array_equal(r, expect)


@pytest.mark.parametrize(("where", "region_frames"), [({"before": "region"}, range(0)),
                                                      ({"after": "region"}, range(10, 15)),
                                                      ({}, range(10, 15))])
def test_registered_check_runs_where_placed(extra, where, region_frames):
    checks.register(extra, _mark_hand, **where)
    names = checks.names()
    if "before" in where:
        assert names.index(extra) == names.index("region") - 1
    elif "after" in where:
        assert names.index(extra) == names.index("region") + 1
    else:
        assert names[-1] == extra
    r = clean_sensor(_toy(), _only_region()).skeletons.reason
    # by hand: the first check to see a sample decides its reason
    expect = np.full(r.shape, Reason.OK)
    expect[10:20, HAND] = Reason.BONE_LENGTH
    expect[list(region_frames), HAND] = Reason.REGION
    np.testing.assert_array_equal(r, expect)


def test_unregistered_check_no_longer_runs(extra):
    checks.register(extra, _mark_hand)
    checks.unregister(extra)
    assert checks.names() == BUILTIN
    r = clean_sensor(_toy(), _only_region()).skeletons.reason
    assert (r[15:20, HAND] == Reason.OK).all()


def test_bad_registrations(extra):
    with pytest.raises(ParameterError, match="already registered"):
        checks.register("region", _mark_hand)
    with pytest.raises(ParameterError, match="registered: tracking, leg_swap, region"):
        checks.register(extra, _mark_hand, before="no-such-check")
    with pytest.raises(ParameterError, match="not both"):
        checks.register(extra, _mark_hand, before="region", after="region")
    with pytest.raises(ParameterError, match="callable"):
        checks.register(extra, "not a function")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="no clean check"):
        checks.get("no-such-check")
    assert checks.names() == BUILTIN
