"""RrdOut: a failure while flushing the recording is raised and nothing is committed."""

from __future__ import annotations

import pytest

from kinlog.viz.rr import RrdOut


def test_flush_failure_is_raised_and_the_rrd_not_committed(tmp_path, monkeypatch):
    target = tmp_path / "clean.rrd"
    with pytest.raises(RuntimeError, match="disk gone"), RrdOut(target, "sid", "clean") as out:
        def boom() -> None:
            raise RuntimeError("disk gone")

        monkeypatch.setattr(out.rec, "flush", boom)
    assert list(tmp_path.iterdir()) == []


def test_flush_success_commits(tmp_path):
    target = tmp_path / "clean.rrd"
    with RrdOut(target, "sid", "clean") as out:
        out.log_static("/clean/x", __import__("rerun").TextDocument("hi"))
    assert target.exists() and target.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == ["clean.rrd"]
