"""The chunked report's plan: a session whose truth or host clocks lie far from the reference
timeline (here the truth on its own clock, 1.7e18 ns away) is reported whole, one window; a
session whose clocks are close is cut into chunks covering every file's frames."""

from __future__ import annotations

from kinlog.layout import FUSED
from kinlog.report.chunked import host_clocks_far, plan, session_span
from kinlog.stages.chunks import FAR_CLOCKS_S
from tests.report.conftest import write_session


def test_far_clocks_give_one_window(tmp_path):
    d = write_session(tmp_path / "s", seed=5)
    ref = session_span(d, (FUSED,))
    assert ref is not None and host_clocks_far(d, ref[0])
    assert len(plan(d, 1.0)) == 1  # the session is ~20 s long: 1 s chunks would be many


def test_close_clocks_are_chunked_over_every_file(tmp_path):
    d = write_session(tmp_path / "s", seed=5, truth=False)
    ref = session_span(d, (FUSED,))
    assert ref is not None
    span = session_span(d)
    assert span is not None and span[0] <= ref[0] and span[1] >= ref[1]
    if host_clocks_far(d, ref[0]):  # the fixture's host clocks sit 1.7e18 ns from the truth only
        raise AssertionError(f"host clocks more than {FAR_CLOCKS_S} s from the reference timeline")
    chunks = plan(d, 5.0)
    assert len(chunks) > 1
    assert chunks[0].start_ns == span[0] and chunks[-1].stop_ns == span[1] + 1
