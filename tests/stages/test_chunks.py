"""The chunk plan: cores tile the session exactly, overlaps are clipped to it, short sessions
are one chunk, bad lengths are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.errors import ParameterError
from kinlog.stages.chunks import plan_chunks

S = 1_000_000_000


def test_cores_tile_the_session():
    t = np.arange(0, 125 * S, S // 30, dtype=np.int64)  # 125 s at 30 Hz
    plan = plan_chunks(int(t[0]), int(t[-1]), 30.0, lead_s=2.0, trail_s=1.0)
    assert [c.start_ns for c in plan] == [0, 30 * S, 60 * S, 90 * S]  # the 5 s remainder joins the last
    assert plan[-1].stop_ns == int(t[-1]) + 1
    owners = sum(c.core(t).astype(int) for c in plan)
    assert (owners == 1).all()
    assert plan[0].read_start_ns == 0 and plan[1].read_start_ns == 28 * S
    assert plan[1].read_stop_ns == 61 * S and plan[-1].read_stop_ns == plan[-1].stop_ns
    for c in plan:
        s = c.core_slice(t)
        np.testing.assert_array_equal(np.flatnonzero(c.core(t)), np.arange(s.start, s.stop))


def test_a_long_remainder_is_its_own_chunk():
    plan = plan_chunks(0, 100 * S - 1, 40.0)
    assert [(c.start_ns, c.stop_ns) for c in plan] == [(0, 40 * S), (40 * S, 80 * S), (80 * S, 100 * S)]


@pytest.mark.parametrize("chunk_s", [0.0, 60.0, 1000.0])
def test_short_session_is_one_chunk(chunk_s):
    plan = plan_chunks(5, 60 * S, chunk_s, lead_s=3.0)
    assert len(plan) == 1
    assert (plan[0].start_ns, plan[0].stop_ns, plan[0].window) == (5, 60 * S + 1, (5, 60 * S + 1))


@pytest.mark.parametrize("kw", [{"chunk_s": -1.0}, {"chunk_s": float("nan")}, {"chunk_s": 1.0, "lead_s": -2.0}])
def test_bad_lengths_are_named(kw):
    name = [k for k, v in kw.items() if not v >= 0][0]
    with pytest.raises(ParameterError, match=name):
        plan_chunks(0, 10 * S, **kw)
