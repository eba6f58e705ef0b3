"""Live capture with a fake device, the streaming writer, recovery of killed captures."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from kinlog.adapters.capture import Device, make_device
from kinlog.adapters.capture.fake import FakeDevice, read_fake_log
from kinlog.adapters.capture.writer import StreamingRawWriter
from kinlog.adapters.recover import recover, salvage
from kinlog.errors import DeviceError, InputError, OutputError, ParameterError
from kinlog.io import McapOut, Provenance, Recording, read_infos, read_raw
from kinlog.tasks.importers import run_capture
from tests.conftest import make_raw


def _kinlog(*args: str, **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "kinlog.cli", *args], capture_output=True, text=True, **kw)


def test_fake_device_capture_in_process(tmp_path, rng):
    raw = make_raw("kinect7", 40, rng, bodies=2)
    dev = FakeDevice("kinect2", raw=raw, rate_hz=30.0, realtime=False, log_path=tmp_path / "log.txt")
    assert isinstance(dev, Device)
    out = tmp_path / "cap.mcap"
    s = run_capture(dev, out)["capture"]
    assert s["frames"] == 40 and s["stopped"] == "device stream ended"
    got = read_raw(out)["kinect2"]
    np.testing.assert_array_equal(got.positions, raw.positions)
    np.testing.assert_array_equal(got.body_count, raw.body_count)
    np.testing.assert_array_equal(got.state[raw.body_count > 0, 0], raw.state[raw.body_count > 0, 0])
    np.testing.assert_array_equal(got.device_t_ns, raw.device_t_ns - raw.device_t_ns[0])
    log = read_fake_log(tmp_path / "log.txt")
    np.testing.assert_array_equal(got.t_ns, log[:, 2])  # host time = when the device handed the frame out
    rec = Recording(out)
    assert rec.provenance.stage == "capture" and rec.summary_record()["capture"]["frames"] == 40
    assert read_infos(out)["kinect2"].model == "fake"
    with pytest.raises(OutputError, match="exists; capture never overwrites"):
        run_capture(FakeDevice("kinect2", raw=raw, realtime=False), out)


def test_fake_device_loops_and_stops_at_max_frames(tmp_path, rng):
    raw = make_raw("kinect1", 10, rng)
    dev = FakeDevice(raw=raw, rate_hz=30.0, realtime=False, loop=True)
    out = tmp_path / "cap.mcap"
    s = run_capture(dev, out, max_frames=25)["capture"]
    assert s["frames"] == 25 and s["stopped"] == "max frames"
    got = read_raw(out)["kinect1"]
    span = int(raw.device_t_ns[-1] - raw.device_t_ns[0]) + 33_333_333
    np.testing.assert_array_equal(got.device_t_ns[10:20], raw.device_t_ns - raw.device_t_ns[0] + span)
    assert (np.diff(got.device_t_ns) > 0).all()
    np.testing.assert_array_equal(got.positions[20:25], raw.positions[0:5])


def test_sdk_missing_says_what_to_install(tmp_path):
    for kind, pkg in (("azure", "pykinect_azure"), ("kinect2", "pykinect2")):
        try:
            __import__(pkg)
        except (ImportError, OSError):
            pass
        else:
            pytest.skip(f"{pkg} is installed here")
        with pytest.raises(DeviceError, match=rf"{pkg} is not importable.*pip install 'kinlog\[{kind}\]'"):
            make_device(kind).open()
    with pytest.raises(ParameterError, match="expected azure, kinect2 or fake"):
        make_device("kinect1")
    r = _kinlog("capture", "--device", "azure", "-o", str(tmp_path / "x.mcap"))
    assert r.returncode == 1 and "error: --device azure: pykinect_azure is not importable" in r.stderr
    assert not (tmp_path / "x.mcap").exists()


def _streamed(tmp_path, raw, flush_every_frame=True):
    p = tmp_path / "s.mcap"
    info = FakeDevice(raw=raw).info
    with StreamingRawWriter(p, Provenance("capture", "sess-1"), info,
                            flush_interval_s=0.0 if flush_every_frame else 1e9) as w:
        for f in range(raw.n_frames):
            bodies = [(int(raw.body_id[f, b]), raw.positions[f, b], raw.state[f, b]) for b in range(raw.body_count[f])]
            w.write_frame(int(raw.device_t_ns[f]), int(raw.t_ns[f]), bodies)
    return p


def test_recover_truncated_at_every_cut(tmp_path, rng):
    raw = make_raw("kinect1", 12, rng)
    p = _streamed(tmp_path, raw)
    data = p.read_bytes()
    previous = -1
    for k, cut in enumerate(np.linspace(200, len(data) - 1, 15).astype(int)):
        broken = tmp_path / f"broken{k}.mcap"
        broken.write_bytes(data[:cut])
        with pytest.raises(InputError, match="truncated MCAP.*kinlog recover"):
            Recording(broken)
        fixed = tmp_path / f"fixed{k}.mcap"
        try:
            s = recover(broken, fixed)
        except InputError as err:
            assert "no complete message" in str(err)
            continue
        # a cut between the first chunk (schemas, channels, the info message) and the first body
        # chunk recovers the body channel with no message: 0 frames, not a readable series
        body = Recording(fixed).channels.get("/kinect/kinect1/body")
        got = read_raw(fixed)["kinect1"] if body is not None and body.count > 0 else None
        n = got.n_frames if got is not None else 0
        assert n >= previous  # more bytes never recover fewer frames
        previous = n
        if got is not None:
            np.testing.assert_array_equal(got.t_ns, raw.t_ns[:n])
            np.testing.assert_array_equal(got.positions, raw.positions[:n])
        prov = Recording(fixed).provenance
        assert prov.stage == "recover" and prov.session_id == "sess-1" and not s["complete"]
        assert prov.params["original"]["stage"] == "capture"
    # one chunk per frame: a cut just before the end keeps all but the last frame or so
    assert previous >= raw.n_frames - 2


def test_recover_complete_file_and_refusals(tmp_path, rng):
    raw = make_raw("kinect1", 5, rng)
    p = _streamed(tmp_path, raw, flush_every_frame=False)
    s = recover(p, tmp_path / "same.mcap")
    assert s["complete"] and s["per_topic"]["/kinect/kinect1/body"] == 5
    with pytest.raises(OutputError, match="overwrite the broken input"):
        recover(p, p)
    with pytest.raises(OutputError, match="exists"):
        recover(p, tmp_path / "same.mcap")
    (tmp_path / "x.mcap").write_text("not mcap")
    with pytest.raises(InputError, match="not an MCAP file"):
        salvage(tmp_path / "x.mcap")


@pytest.mark.slow
def test_sigkill_loses_at_most_the_last_second(tmp_path, rng):
    """A capture killed mid-run: everything but the last second is recovered.

    What counts is the fake device's own log (index, device time, host time of every frame it
    handed out), not wall-clock timing in the test.
    """
    raw = make_raw("kinect1", 300, rng)  # 10 s at 30 Hz: more than the test runs
    replay = tmp_path / "replay.mcap"
    with McapOut(replay, Provenance("simulate", "replay")) as out:
        out.write_raw(raw)
    log, cap, fixed = tmp_path / "fake.log", tmp_path / "cap.mcap", tmp_path / "fixed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "kinlog.cli", "capture", "--device", "fake", "--replay",
                             str(replay), "--rate", "30", "--fake-log", str(log), "-o", str(cap)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and len(read_fake_log(log)) >= 75:  # ~2.5 s of frames
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    handed = read_fake_log(log)
    assert len(handed) >= 75
    r = _kinlog("recover", str(cap), "-o", str(fixed))
    assert r.returncode == 0, r.stderr
    got = read_raw(fixed)["kinect1"]
    # frames handed out more than 1 s (+ one frame period) before the last one must be there
    last_host = int(handed[-1, 2])
    must = int((handed[:, 2] <= last_host - 1_000_000_000 - 33_333_333).sum())
    assert got.n_frames >= must, (got.n_frames, must, len(handed))
    assert got.n_frames >= 75 - 31 - 1
    np.testing.assert_array_equal(got.device_t_ns, handed[: got.n_frames, 1])
    np.testing.assert_array_equal(got.t_ns, handed[: got.n_frames, 2])
    np.testing.assert_array_equal(got.positions, raw.positions[: got.n_frames])
    assert Recording(fixed).provenance.stage == "recover"


def test_sigterm_finishes_the_file(tmp_path, rng):
    raw = make_raw("kinect1", 300, rng)
    replay = tmp_path / "replay.mcap"
    with McapOut(replay, Provenance("simulate", "replay")) as out:
        out.write_raw(raw)
    log, cap = tmp_path / "fake.log", tmp_path / "cap.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "kinlog.cli", "capture", "--device", "fake", "--replay",
                             str(replay), "--rate", "60", "--fake-log", str(log), "-o", str(cap)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and len(read_fake_log(log)) >= 10:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert "stopped by SIGTERM" in stdout
    got = read_raw(cap)["kinect1"]  # a complete file: no recover needed
    handed = read_fake_log(log)
    assert got.n_frames == len(handed)
    np.testing.assert_array_equal(got.t_ns, handed[:, 2])
    assert Recording(cap).summary_record()["capture"]["frames"] == len(handed)


def test_capture_flushes_every_second_of_data_even_when_faster_than_real_time(tmp_path, rng):
    """A replay writes 5 s of frames in a fraction of a second: chunks still close per second of
    host time, so a kill loses at most about a second of data."""
    from mcap.reader import make_reader

    raw = make_raw("kinect1", 150, rng)  # ~5 s at ~30 Hz
    p = tmp_path / "s.mcap"
    with StreamingRawWriter(p, Provenance("capture", "sess-1"), FakeDevice(raw=raw).info,
                            flush_interval_s=1.0, chunk_size=1 << 30) as w:
        for f in range(raw.n_frames):
            bodies = [(int(raw.body_id[f, b]), raw.positions[f, b], raw.state[f, b]) for b in range(raw.body_count[f])]
            w.write_frame(int(raw.device_t_ns[f]), int(raw.t_ns[f]), bodies)
    with open(p, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    body = [c for c in chunks if c.message_end_time > c.message_start_time]
    span_s = (raw.t_ns[-1] - raw.t_ns[0]) / 1e9
    assert len(body) >= int(span_s)  # one per second at least, not one for the whole replay
    assert all((c.message_end_time - c.message_start_time) / 1e9 < 1.0 for c in chunks)
