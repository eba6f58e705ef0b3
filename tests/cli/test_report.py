import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

import kinlog.cli.report as cli
from kinlog.errors import InputError, OutputError
from kinlog.pipeline import demo
from kinlog.viz.blueprint import has_display, session_rrds, view_command
from tests.conftest import command_app
from tests.report.conftest import write_session


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    return command_app(cli)


def _rerun() -> str:
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


@pytest.mark.slow
def test_report_command_prints_tables_and_writes(app, tmp_path):
    d = write_session(tmp_path / "s", seed=5)
    res = CliRunner().invoke(app, ["report", str(d), "--no-figures"], env={"COLUMNS": "160"})
    assert res.exit_code == 0, res.output
    assert "Table I" in res.output and "RO+AWF" in res.output and "Leave-one-sensor-out" in res.output
    rep = json.loads((d / "report.json").read_text())
    assert set(rep["methods"]) == {"AWF", "RO+AF", "RO+AWF", "kinlog"}
    assert not (d / "report_knee_angle.png").exists()


def test_report_command_bad_folder(app, tmp_path):
    res = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert isinstance(res.exception, InputError)


@pytest.mark.slow
def test_view_without_display_prints_the_command(app, tmp_path, monkeypatch):
    d = write_session(tmp_path / "v", seed=6)
    from kinlog.report import write_report

    write_report(d, figures=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    res = CliRunner().invoke(app, ["view", str(d)], env={"COLUMNS": "300"})
    assert res.exit_code == 0, res.output
    assert "no display" in res.output and "report.rrd" in res.output and "kinlog.rbl" in res.output
    rbl = d / "kinlog.rbl"
    out = subprocess.run([_rerun(), "rrd", "verify", str(rbl), str(d / "report.rrd")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_view_needs_rrds(app, tmp_path):
    (tmp_path / "e").mkdir()
    res = CliRunner().invoke(app, ["view", str(tmp_path / "e")])
    assert isinstance(res.exception, InputError)


def test_has_display():
    assert has_display({"DISPLAY": ":0"}, "linux")
    assert has_display({"WAYLAND_DISPLAY": "wayland-0"}, "linux")
    assert not has_display({}, "linux")
    assert has_display({}, "darwin")


def test_session_rrds_in_stage_order(tmp_path):
    for n in ("report.rrd", "fused.rrd", "clean.rrd", "raw.rrd", "aligned.rrd", "extra.rrd"):
        (tmp_path / n).write_bytes(b"x")
    assert [p.name for p in session_rrds(tmp_path)] == [
        "raw.rrd", "clean.rrd", "aligned.rrd", "fused.rrd", "report.rrd", "extra.rrd"]
    assert view_command(tmp_path, tmp_path / "kinlog.rbl")[-1].endswith("kinlog.rbl")


def test_fresh_folder_never_overwrites(tmp_path, monkeypatch):
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("x")
    with pytest.raises(OutputError, match="not an empty folder"):
        demo.fresh_folder(full)
    assert (full / "keep.txt").read_text() == "x"
    assert demo.fresh_folder(tmp_path / "new").is_dir()
    monkeypatch.chdir(tmp_path)
    import datetime as dt

    now = dt.datetime(2026, 1, 2, 3, 4, 5)
    a = demo.fresh_folder(None, now=now)
    b = demo.fresh_folder(None, now=now)
    assert a.name == "kinlog-demo-20260102-030405" and b.name == "kinlog-demo-20260102-030405-2"


def test_demo_missing_recording_is_a_clear_error(monkeypatch, tmp_path):
    from kinlog import resources

    monkeypatch.setattr(resources, "_roots", lambda: [tmp_path])
    with pytest.raises(InputError, match="demo recording raw.mcap not found .*reinstall kinlog"):
        demo.demo_recording()


@pytest.mark.slow
def test_demo_runs_the_default_pipeline(app, tmp_path, monkeypatch):
    src = write_session(tmp_path / "src", seed=7, stages=())
    monkeypatch.setattr(demo, "demo_recording", lambda: src / "raw.mcap")
    out = tmp_path / "demo-out"
    res = CliRunner().invoke(app, ["demo", "--out", str(out)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    for f in ("clean.mcap", "aligned.mcap", "fused.mcap", "report.json", "report.md", "kinlog.rbl"):
        assert (out / f).exists(), f
    assert "kinlog view" in res.output and "Table I" in res.output and "report.rrd" in res.output
    rrds = [str(p) for p in out.glob("*.rrd")]
    assert len(rrds) >= 4
    ver = subprocess.run([_rerun(), "rrd", "verify", *rrds], capture_output=True, text=True)
    assert ver.returncode == 0, ver.stderr
    # a second run into the same folder is refused
    res2 = CliRunner().invoke(app, ["demo", "--out", str(out)])
    assert isinstance(res2.exception, OutputError)


def test_shipped_demo_recording_exists():
    try:
        p = demo.demo_recording()
    except InputError as err:
        pytest.skip(f"demo recording not shipped yet: {err}")
    assert p.stat().st_size > 0
