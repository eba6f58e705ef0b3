"""``kinlog view``: the printed command does not wrap; ``--web`` prints one URL, serves the
bundled web viewer there and stops cleanly on Ctrl-C; RrdOut's time columns."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from kinlog.viz.rr import TIMELINE, WALL_TIMELINE, RrdOut
from kinlog.viz.session import SessionInfo


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_print_is_one_unwrapped_line(session):
    from kinlog.cli.main import _load, app

    _load()
    res = CliRunner().invoke(app, ["view", "--print", str(session)], env={"COLUMNS": "80"})
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].strip().startswith("rerun ")
    assert lines[0].strip().endswith("kinlog.rbl") and "clean.rrd" in lines[0] and "fused.rrd" in lines[0]


@pytest.mark.slow
def test_web_prints_one_url_serves_it_and_stops_on_ctrl_c(session):
    exe = str(Path(sys.executable).with_name("kinlog"))
    wport, gport = _free_port(), _free_port()
    env = dict(os.environ, RERUN_ANALYTICS="false")
    proc = subprocess.Popen([exe, "view", "--web", "--web-port", str(wport), "--grpc-port", str(gport), str(session)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith(f"http://localhost:{wport}/?url=rerun%2Bhttp%3A%2F%2F")
        assert f"%3A{gport}%2Fproxy" in url
        with urllib.request.urlopen(url, timeout=30) as r:  # the bundled web viewer's page
            assert r.status == 200 and b"<html" in r.read(4096).lower()
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err
    assert "http" not in out  # one URL, printed once
    assert "Traceback" not in err


def test_time_columns_session_time_and_wall_clock(tmp_path):
    start = 1_700_000_000 * 10**9  # a capture whose host clock is the wall clock
    info = SessionInfo(name="s1", session_id="sid", start_ns=start, wall_clock=True)
    t = start + np.array([0, 33_000_000, 66_000_000], dtype=np.int64)
    with RrdOut(tmp_path / "x.rrd", "sid", "fused", info) as out:
        out.send_scalars("/fused/x", t, np.array([1.0, 2.0, 3.0]))
    (chunk,) = [c for c in RrdReader(tmp_path / "x.rrd").stream() if c.entity_path == "/fused/x"]
    rb = chunk.to_record_batch()
    assert set(chunk.timeline_names) == {TIMELINE, WALL_TIMELINE}
    assert np.asarray(rb.column(TIMELINE).cast("int64")).tolist() == [0, 33_000_000, 66_000_000]
    assert np.asarray(rb.column(WALL_TIMELINE).cast("int64")).tolist() == t.tolist()
    assert str(rb.column(WALL_TIMELINE).type).startswith("timestamp")


@pytest.mark.slow
def test_a_broken_rrd_is_one_error_line_before_any_viewer(session, tmp_path):
    import shutil

    d = tmp_path / "s"
    d.mkdir()
    shutil.copyfile(session / "fused.rrd", d / "fused.rrd")
    (d / "clean.rrd").write_bytes((session / "clean.rrd").read_bytes()[:2000])  # truncated
    exe = str(Path(sys.executable).with_name("kinlog"))
    res = subprocess.run([exe, "view", "--web", "--web-port", str(_free_port()), "--grpc-port", str(_free_port()),
                          str(d)], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, RERUN_ANALYTICS="false"))
    assert res.returncode == 1 and res.stdout == ""
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "clean.rrd" in errors[0] and "not a readable .rrd" in errors[0]
