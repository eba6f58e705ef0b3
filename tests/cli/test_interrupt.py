"""Ctrl-C / SIGTERM of real ``kinlog`` processes: exit 130 / 143, one line saying what was
finished and what was not, no temporary left, nothing incomplete committed; a SIGKILLed
run's temporaries are removed by the next run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.pipeline.sessions import copy_raw, simulated_session

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "pipelines" / "paper.toml"
OUTPUTS = {"clean": "clean.mcap", "align": "aligned.mcap", "fuse": "fused.mcap", "report": "report.json"}


@pytest.fixture(scope="module")
def session_template(tmp_path_factory) -> Path:
    return simulated_session(tmp_path_factory.mktemp("sig") / "S", seed=31, seconds=8.0)


def _spawn(*args: str) -> subprocess.Popen:
    env = {**os.environ, "RERUN_ANALYTICS": "false", "COLUMNS": "200"}
    return subprocess.Popen([sys.executable, "-m", "kinlog.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, cwd=REPO)


def _wait_for(cond, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"kinlog ended (status {proc.returncode}) before the moment to interrupt it: {err.decode()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("timed out waiting for the run to reach the moment to interrupt it")
        time.sleep(0.02)


def _catches(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (the SigCgt mask of /proc/PID/status)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next((int(ln.split()[1], 16) for ln in text.splitlines() if ln.startswith("SigCgt:")), 0)
    return bool(mask >> (sig - 1) & 1)


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob(".*.tmp-*"))


def _interrupt_line(err: str, name: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error: interrupted")]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: interrupted by {name}"), lines[0]
    return lines[0]


@pytest.mark.parametrize("jobs", ["1", "2"])
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_run_interrupted_during_align(session_template, tmp_path, sig, code, jobs):
    s = copy_raw(session_template, tmp_path / "S")
    proc = _spawn("run", str(PAPER), str(s), "--no-rrd", "--jobs", jobs)
    _wait_for(lambda: (s / "clean.mcap").exists(), proc)  # clean done: align is running
    proc.send_signal(sig)
    _out, err = proc.communicate(timeout=60)
    line = _interrupt_line(err.decode(), signal.Signals(sig).name)
    assert proc.returncode == code
    finished = line.split("finished ", 1)[1].split(";")[0].split(", ")
    not_finished = line.split("not finished ", 1)[1].split(" (")[0].split(", ")
    assert "clean" in finished and "fuse" in not_finished and "report" in not_finished
    for step, out in OUTPUTS.items():  # what is said to be finished is there, the rest is not
        assert (s / out).exists() == (step in finished), (step, line)
    assert _temporaries(s) == []


def test_batch_interrupted(session_template, tmp_path):
    archive = tmp_path / "A"
    for name in ("s1", "s2", "s3"):
        copy_raw(session_template, archive / name)
    proc = _spawn("batch", str(PAPER), str(archive), "--no-rrd", "-j", "2")
    _wait_for(lambda: any((archive / n / "clean.mcap").exists() for n in ("s1", "s2", "s3")), proc)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    line = _interrupt_line(err.decode(), "SIGINT")
    assert proc.returncode == 130
    assert "not finished" in line and "s3" in line  # two workers: the third session had not started
    time.sleep(0.5)  # the workers are gone: nothing more appears
    before = sorted(p.relative_to(archive).as_posix() for p in archive.rglob("*"))
    time.sleep(1.0)
    assert sorted(p.relative_to(archive).as_posix() for p in archive.rglob("*")) == before
    assert _temporaries(archive) == []
    assert not (archive / "summary.json").exists()


def test_killed_run_leftovers_removed_by_next_run(session_template, tmp_path):
    s = copy_raw(session_template, tmp_path / "S")
    proc = _spawn("run", str(PAPER), str(s), "--no-rrd", "--jobs", "1")
    _wait_for(lambda: bool(_temporaries(s)), proc)  # a stage is writing its output
    proc.kill()
    proc.wait(timeout=30)
    left = _temporaries(s)
    assert left and all(f".tmp-{proc.pid}" in n for n in left)
    done = subprocess.run([sys.executable, "-m", "kinlog.cli", "run", str(PAPER), str(s), "--no-rrd"],
                          capture_output=True, env={**os.environ, "RERUN_ANALYTICS": "false"}, cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr.decode()
    assert _temporaries(s) == []
    assert (s / "fused.mcap").exists()


def _lock_free(folder: Path) -> bool:
    import fcntl

    with open(folder / ".kinlog.lock", "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(fh, fcntl.LOCK_UN)
    return True


def test_killed_parallel_run_takes_its_workers_with_it(session_template, tmp_path):
    """--jobs 2, the runner SIGKILLed while a worker writes: the workers (sent SIGTERM by the
    kernel) remove their temporaries and end, and with them goes the session's lock (they hold
    its descriptor); the next run completes."""
    s = copy_raw(session_template, tmp_path / "S")
    proc = _spawn("run", str(PAPER), str(s), "--no-rrd", "--jobs", "2")
    _wait_for(lambda: bool(_temporaries(s)), proc)  # a worker is writing its output
    assert all(f".tmp-{proc.pid}" not in n for n in _temporaries(s))  # the runner itself writes none
    proc.kill()
    proc.wait(timeout=30)
    t0 = time.monotonic()
    while not _lock_free(s):
        assert time.monotonic() - t0 < 60, "the workers of a killed run still hold the session"
        time.sleep(0.05)
    assert _temporaries(s) == []
    done = subprocess.run([sys.executable, "-m", "kinlog.cli", "run", str(PAPER), str(s), "--no-rrd", "--jobs", "2"],
                          capture_output=True, env={**os.environ, "RERUN_ANALYTICS": "false"}, cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr.decode()
    assert _temporaries(s) == [] and (s / "report.json").exists()


def test_interrupted_single_command(session_template, tmp_path):
    """A command without steps: the line says it did not finish; its output is not there."""
    s = copy_raw(session_template, tmp_path / "S")
    if not Path("/proc/self/status").exists():
        pytest.skip("needs /proc to see when kinlog's signal handlers are installed")
    proc = _spawn("clean", str(s / "raw.mcap"), "-o", str(s / "clean.mcap"), "--pipeline", str(PAPER))
    _wait_for(lambda: _catches(proc.pid, signal.SIGTERM), proc)  # main() has started; clean has not ended
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=60)
    line = _interrupt_line(err.decode(), "SIGTERM")
    assert proc.returncode == 143 and "did not finish" in line
    assert not (s / "clean.mcap").exists() and _temporaries(s) == []
