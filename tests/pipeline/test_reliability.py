"""One writer per session, checks before any write, the session id from the data (a raw file
another tool wrote runs through every pipeline), byte-reproducible outputs, unwritable
outputs and damaged inputs as one error line."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinlog.errors import OutputError, ParameterError
from kinlog.io import Recording, session_id_of
from kinlog.pipeline.config import load_pipeline
from kinlog.pipeline.lock import LOCK_FILE, session_lock
from kinlog.pipeline.runner import run_session
from kinlog.pipeline.steps import build_steps
from tests.pipeline.cli import run_main
from tests.pipeline.fakes import TASKS, make_session
from tests.pipeline.sessions import copy_raw, simulated_session

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

REPO = Path(__file__).resolve().parents[2]
PIPELINES = {n: REPO / "pipelines" / f"{n}.toml" for n in ("paper", "default")}
STAGE_FILES = ("clean.mcap", "aligned.mcap", "fused.mcap")


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    return simulated_session(tmp_path_factory.mktemp("rel") / "S", seed=41, seconds=8.0)


_kinlog = run_main


def _one_error_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1, err
    return lines[0]


# --- one writer per session ------------------------------------------------------------------


def test_second_run_on_a_locked_session_refuses(tmp_path, monkeypatch, capsys):
    s = make_session(tmp_path / "s", seed=2)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from kinlog.pipeline.lock import session_lock\n"
         "with session_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(60)", str(s)],
        stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert holder.stdout.readline().strip() == "held"
        monkeypatch.setattr("kinlog.pipeline.runner.default_tasks", lambda: dict(TASKS))
        code, _out, err = _kinlog(monkeypatch, capsys, "run", str(PIPELINES["paper"]), str(s))
        line = _one_error_line(err)
        assert code == 1 and f"pid {holder.pid}" in line and "another kinlog run" in line
        assert not any((s / f).exists() for f in STAGE_FILES)
    finally:
        holder.kill()
        holder.wait()
    # the holder is dead (SIGKILL: it never cleaned up): its lock is taken over
    assert (s / LOCK_FILE).read_text().split()[0] == str(holder.pid)
    run = run_session(load_pipeline(PIPELINES["paper"]), s, tasks=TASKS)
    assert run.ran == [st.name for st in build_steps(load_pipeline(PIPELINES["paper"]))]
    assert (s / LOCK_FILE).read_text().split()[0] == str(os.getpid())


def test_lock_held_in_this_process_refuses_too(tmp_path):
    s = make_session(tmp_path / "s", seed=3)
    with session_lock(s), pytest.raises(OutputError, match=f"pid {os.getpid()}"):
        run_session(load_pipeline(PIPELINES["paper"]), s, tasks=TASKS)
    run_session(load_pipeline(PIPELINES["paper"]), s, tasks=TASKS)


# --- checks before any write -----------------------------------------------------------------


def _with(pl, stage: str, sub: str | None, **changes):
    params = getattr(pl, stage)
    if sub is None:
        return dataclasses.replace(pl, **{stage: dataclasses.replace(params, **changes)})
    inner = dataclasses.replace(getattr(params, sub), **changes)
    return dataclasses.replace(pl, **{stage: dataclasses.replace(params, **{sub: inner})})


@pytest.mark.parametrize(("change", "match"), [
    (("clean", "kmeans", {"k": 100000}), r"\[clean.kmeans\] k = 100000.*below the frames.*has 2\d\d"),
    (("align", None, {"reference": "kinect9"}), r"\[align\] reference = 'kinect9'.*kinect1 \(\d+ frames\)"),
    # a name of no joint set: refused when the pipeline is read (joint names go through the joint sets)
    (("clean", "region", {"boxes": {"Knee": (-1, 1, -1, 1, 0, 5)}}),
     r"clean.region.boxes.Knee = .*not a joint of any joint set"),
    (("fuse", None, {"method": "single", "sensor": "kinect7"}), r"\[fuse\] sensor = 'kinect7'"),
])
def test_pipeline_checked_against_the_data_before_any_write(template, tmp_path, change, match):
    s = copy_raw(template, tmp_path / "S")
    stage, sub, kw = change
    with pytest.raises(ParameterError, match=match):
        run_session(_with(load_pipeline(PIPELINES["default"]), stage, sub, **kw), s, rrd=False)
    assert sorted(p.name for p in s.iterdir()) == ["raw.mcap"]


def test_damaged_raw_found_before_any_write(template, tmp_path, monkeypatch, capsys):
    rng = np.random.default_rng(5)
    data = (template / "raw.mcap").read_bytes()
    for off in rng.integers(8, len(data) - 8, 3).tolist():
        s = tmp_path / f"S{off}"
        s.mkdir()
        b = bytearray(data)
        b[off] ^= 0xFF
        (s / "raw.mcap").write_bytes(bytes(b))
        code, _out, err = _kinlog(monkeypatch, capsys, "run", str(PIPELINES["default"]), str(s), "--no-rrd")
        line = _one_error_line(err)
        assert code == 1 and str(s / "raw.mcap") in line and "kinlog recover" in line
        assert sorted(p.name for p in s.iterdir()) == ["raw.mcap"]


def test_damaged_stage_files_are_one_error(template, tmp_path, monkeypatch, capsys):
    """A flipped byte in clean/aligned/fused: the next command fails with one line naming the file."""
    s = copy_raw(template, tmp_path / "S")
    run_session(load_pipeline(PIPELINES["paper"]), s, rrd=False)
    rng = np.random.default_rng(6)
    commands = {"clean.mcap": ["align", "{f}", "-o", "{o}/aligned.mcap"],
                "aligned.mcap": ["fuse", "{f}", "-o", "{o}/fused.mcap"],
                "fused.mcap": ["export", "{f}", "--format", "csv", "-o", "{o}/fused.csv"]}
    for name, argv in commands.items():
        data = (s / name).read_bytes()
        for off in rng.integers(8, len(data) - 8, 2).tolist():
            bad = tmp_path / f"bad-{off}-{name}"
            b = bytearray(data)
            b[off] ^= int(rng.integers(1, 256))
            bad.write_bytes(bytes(b))
            out = tmp_path / f"out-{off}-{name}"
            code, _o, err = _kinlog(monkeypatch, capsys, *[a.format(f=bad, o=out) for a in argv])
            assert code == 1 and str(bad) in _one_error_line(err)
            assert not out.exists() or not any(out.iterdir())


# --- the session id comes from the data ------------------------------------------------------


def _write_foreign_raw(src: Path, dest: Path, provenance: dict[str, str] | None) -> None:
    """The raw channels of ``src`` rewritten with plain mcap + mcap-protobuf (no kinlog code):
    messages as protobuf objects, no /kinect/<s>/info channel, no or partial provenance."""
    from mcap_protobuf.writer import Writer

    from kinlog.io import read_raw
    from kinlog.schemas import kinlog_pb2 as pb

    raws = read_raw(src)
    dest.parent.mkdir(parents=True)
    with open(dest, "wb") as fh:
        w = Writer(fh)
        for s, r in raws.items():
            for f in range(r.n_frames):
                msg = pb.BodyFrame(sensor=s, device_time_ns=int(r.device_t_ns[f]), host_time_ns=int(r.t_ns[f]),
                                   joint_set=r.joint_set.name)
                for b in range(int(r.body_count[f])):
                    msg.bodies.append(pb.Body(body_id=int(r.body_id[f, b]), position=r.positions[f, b].ravel().tolist(),
                                              tracking_state=r.state[f, b].tobytes()))
                w.write_message(f"/kinect/{s}/body", msg, log_time=int(r.t_ns[f]), publish_time=int(r.t_ns[f]))
        if provenance is not None:
            w._writer.add_metadata("kinlog.provenance", provenance)
        w.finish()


@pytest.mark.parametrize("provenance", [None, {"stage": "import", "params": "{not json"}],
                         ids=["no-provenance", "damaged-provenance"])
def test_raw_written_by_another_tool_runs_through_every_pipeline(template, tmp_path, provenance):
    for name, path in PIPELINES.items():
        s = tmp_path / name
        _write_foreign_raw(template / "raw.mcap", s / "raw.mcap", provenance)
        sid = session_id_of(None, s / "raw.mcap")
        run = run_session(load_pipeline(path), s, rrd=False)
        assert run.ran == [st.name for st in build_steps(load_pipeline(path))] and run.session_id == sid
        ids = {f: Recording(s / f).provenance.session_id for f in STAGE_FILES}
        assert set(ids.values()) == {sid}, ids
        again = run_session(load_pipeline(path), s, rrd=False)  # and the files are up to date
        assert again.ran == []


# --- reproducible bytes ----------------------------------------------------------------------


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_default_pipeline_gives_the_same_bytes_in_two_folders(template, tmp_path):
    env = {**os.environ, "RERUN_ANALYTICS": "false"}
    sums = []
    for folder in ("one", "elsewhere/two"):
        root = tmp_path / folder
        s = copy_raw(template, root / "S")
        shutil.copy(PIPELINES["default"], root / "default.toml")
        done = subprocess.run([sys.executable, "-m", "kinlog.cli", "run", str(root / "default.toml"), str(s),
                               "--no-rrd"], capture_output=True, env=env, cwd=REPO, timeout=600)
        assert done.returncode == 0, done.stderr.decode()
        names = sorted(p.name for p in s.iterdir() if p.suffix in (".mcap", ".md") or p.name == "report.json")
        sums.append({n: _sha(s / n) for n in names})
    assert {"clean.pass1.mcap", "aligned.pass1.mcap", *STAGE_FILES, "report.json", "report.md"} <= set(sums[0])
    assert sums[0] == sums[1]


def test_rerunning_align_gives_the_same_bytes(template, tmp_path):
    from kinlog.tasks.align import run_align
    from kinlog.tasks.clean import run_clean

    s = copy_raw(template, tmp_path / "S")
    pl = load_pipeline(PIPELINES["paper"])
    run_clean(s / "raw.mcap", s / "clean.mcap", pl.clean)
    shas = set()
    for _ in range(3):
        run_align(s / "clean.mcap", s / "aligned.mcap", pl.align)
        shas.add(_sha(s / "aligned.mcap"))
    assert len(shas) == 1


# --- unwritable outputs ----------------------------------------------------------------------


@pytest.fixture
def unwritable(tmp_path):
    """A folder nobody may write into (chmod for a user; chattr +i for root, on ext4)."""
    d = tmp_path / "ro"
    d.mkdir()
    (d / "S").mkdir()
    undo_list = []
    if os.geteuid() != 0:
        def lock(p: Path) -> None:
            p.chmod(0o555)
            undo_list.append(lambda: p.chmod(0o755))
    else:
        if shutil.which("chattr") is None:
            pytest.skip("running as root without chattr: no way to make a folder unwritable")

        def lock(p: Path) -> None:
            r = subprocess.run(["chattr", "+i", str(p)], capture_output=True)
            if r.returncode != 0:
                pytest.skip(f"chattr +i not supported here ({r.stderr.decode().strip()})")
            undo_list.append(lambda: subprocess.run(["chattr", "-i", str(p)], check=True))
    try:
        yield d, lock
    finally:
        for undo in reversed(undo_list):
            undo()


def test_unwritable_outputs_are_one_error_line(template, tmp_path, unwritable, monkeypatch, capsys):
    ro, lock = unwritable
    full = copy_raw(template, tmp_path / "full")
    run_session(load_pipeline(PIPELINES["paper"]), full, rrd=False)
    session = ro / "S"
    for f in ("raw.mcap", *STAGE_FILES):
        shutil.copy(full / f, session / f)
    lock(session)
    lock(ro)
    commands = [
        ["simulate", "-o", str(ro / "new" / "raw.mcap"), "--seconds", "2"],
        ["clean", str(full / "raw.mcap"), "-o", str(ro / "clean.mcap"), "--pipeline", str(PIPELINES["paper"])],
        ["export", str(full / "fused.mcap"), "--format", "csv", "-o", str(ro / "fused.csv")],
        ["report", str(session), "--no-rrd", "--no-figures"],
        ["run", str(PIPELINES["paper"]), str(session), "--no-rrd"],
        ["demo", "--out", str(ro / "demo")],
    ]
    for argv in commands:
        code, _out, err = _kinlog(monkeypatch, capsys, *argv)
        line = _one_error_line(err)
        assert code == 1 and str(ro) in line, (argv, line)
