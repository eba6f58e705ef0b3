"""``kinlog view``: ``--print`` writes nothing; a viewer that fails to start is an error."""

from __future__ import annotations

import shutil
import sys

import pytest
from typer.testing import CliRunner

import kinlog.cli.report as cli
from kinlog.errors import OutputError
from tests.conftest import command_app


def _session(tmp_path):
    import rerun as rr

    d = tmp_path / "s"
    d.mkdir()
    rec = rr.RecordingStream("kinlog", recording_id="s")  # a real, tiny .rrd: view checks it before any viewer
    rec.save(d / "fused.rrd")
    rec.log("/fused/x", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    return d


def test_print_writes_nothing(tmp_path, monkeypatch):
    d = _session(tmp_path)
    before = sorted(p.name for p in d.iterdir())
    res = CliRunner().invoke(command_app(cli), ["view", str(d), "--print"], env={"COLUMNS": "300"})
    assert res.exit_code == 0, res.output
    assert "fused.rrd" in res.output
    assert sorted(p.name for p in d.iterdir()) == before


@pytest.mark.parametrize("viewer", ["false", "/nonexistent/rerun"])
def test_viewer_that_fails_to_start_is_an_error(tmp_path, monkeypatch, viewer):
    d = _session(tmp_path)
    monkeypatch.setattr("kinlog.viz.blueprint.has_display", lambda *a, **k: True)
    exe = viewer if viewer.startswith("/") else shutil.which(viewer)
    monkeypatch.setattr("kinlog.viz.blueprint.rerun_executable", lambda: exe)
    res = CliRunner().invoke(command_app(cli), ["view", str(d)])
    assert isinstance(res.exception, OutputError), res.output
    msg = str(res.exception)
    assert exe in msg and ("status 1" in msg or "could not be started" in msg)


def test_viewer_that_keeps_running_is_success(tmp_path, monkeypatch):
    d = _session(tmp_path)
    script = tmp_path / "viewer"
    script.write_text(f"#!{sys.executable}\nimport time\ntime.sleep(5)\n")
    script.chmod(0o755)
    monkeypatch.setattr("kinlog.viz.blueprint.has_display", lambda *a, **k: True)
    monkeypatch.setattr("kinlog.viz.blueprint.rerun_executable", lambda: str(script))
    monkeypatch.setattr(cli, "_start_viewer", lambda argv, grace_s=3.0, _f=cli._start_viewer: _f(argv, grace_s=0.5))
    streamed = []
    monkeypatch.setattr("kinlog.viz.view.open_native", lambda session, spawn=True: streamed.append((session, spawn)))
    res = CliRunner().invoke(command_app(cli), ["view", str(d)])
    assert res.exit_code == 0, res.output
    assert streamed == [(d, False)]  # streamed into the viewer it started, not a second one
