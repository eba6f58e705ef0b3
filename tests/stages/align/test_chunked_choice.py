"""When align works in chunks (kinlog.stages.align.chunked.is_chunked) and the chunk_s parameter."""

from __future__ import annotations

import pytest

from kinlog.errors import ParameterError
from kinlog.stages.align import AlignParams
from kinlog.stages.align.chunked import is_chunked
from kinlog.stages.align.chunked_estimate import step_of
from kinlog.stages.chunks import FAR_CLOCKS_S

S = 1_000_000_000


def test_long_sessions_are_chunked_short_ones_and_zero_not() -> None:
    starts = {"a": 0, "b": 2 * S}
    assert is_chunked(starts, {"a": 300 * S, "b": 301 * S}, 120.0)
    assert not is_chunked(starts, {"a": 100 * S, "b": 119 * S}, 120.0)  # one chunk
    assert not is_chunked(starts, {"a": 300 * S, "b": 301 * S}, 0.0)  # 0 = the whole session
    assert not is_chunked({}, {}, 120.0)


def test_clocks_far_apart_are_aligned_whole() -> None:
    # host clocks minutes apart: a chunk of log time would not hold the same moments of both
    far = int((FAR_CLOCKS_S + 1) * S)
    assert not is_chunked({"a": 0, "b": far}, {"a": 600 * S, "b": far + 600 * S}, 120.0)


def test_chunk_s_must_be_a_finite_non_negative_number() -> None:
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ParameterError, match="chunk_s"):
            AlignParams(chunk_s=bad)
    assert AlignParams().chunk_s == 120.0


def test_subsample_step_keeps_at_most_the_budget() -> None:
    assert step_of(100, 200) == 1
    assert step_of(200, 200) == 1
    assert step_of(201, 200) == 2
    assert -(-36_000 // step_of(36_000, 12_000)) <= 12_000
