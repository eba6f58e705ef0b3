"""The simulator's files, parameters and command line."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from kinlog.adapters.simulate import (
    FaultConfig,
    RigConfig,
    SensorPlacement,
    SimConfig,
    SubjectConfig,
    gross_outlier_mask,
    simulate,
)
from kinlog.errors import OutputError, ParameterError
from kinlog.io import Recording, read_infos, read_raw, read_truth
from kinlog.tasks.simulate import run_simulate
from tests.conftest import rerun_cli

SMALL = SimConfig(duration_s=3, seed=4)


def _kinlog(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "kinlog.cli", *args], capture_output=True, text=True)


def test_run_simulate_round_trip(tmp_path):
    p = tmp_path / "s" / "raw.mcap"
    summary = run_simulate(SMALL, p)
    r = simulate(SMALL)
    raws = read_raw(p)
    assert list(raws) == ["kinect1", "kinect2", "kinect3", "kinect4", "kinect5"]
    for s, raw in raws.items():
        exp = r.raws[s]
        np.testing.assert_array_equal(raw.t_ns, exp.t_ns)
        np.testing.assert_array_equal(raw.device_t_ns, exp.device_t_ns)
        np.testing.assert_array_equal(raw.body_count, exp.body_count)
        mb = min(raw.max_bodies, exp.max_bodies)
        np.testing.assert_array_equal(raw.positions[:, :mb], exp.positions[:, :mb])
        np.testing.assert_array_equal(raw.state[:, :mb], exp.state[:, :mb])
    truth = read_truth(p)
    assert truth is not None
    np.testing.assert_array_equal(truth.world, r.truth.world)
    for s in raws:
        np.testing.assert_array_equal(truth.faults[s], r.truth.faults[s])
        np.testing.assert_array_equal(truth.host_t_ns[s], raws[s].t_ns)
        np.testing.assert_array_equal(gross_outlier_mask(truth, s), gross_outlier_mask(r, s))
        np.testing.assert_allclose(truth.poses[s].matrix(), r.truth.poses[s].matrix(), atol=1e-12)
        assert truth.clock_offset_ns[s] == r.truth.clock_offset_ns[s]
    infos = read_infos(p)
    assert infos["kinect3"].known_pose is not None and infos["kinect3"].nominal_rate_hz == 30.0
    rec = Recording(p)
    prov = rec.provenance
    assert prov is not None and prov.stage == "simulate" and prov.is_raw
    assert prov.session_id == summary["session_id"]
    assert prov.params["seed"] == 4 and prov.params["subject"]["height_m"] == 1.75
    assert rec.summary_record()["reference"] == "kinect3"


def test_session_id_is_seed_derived(tmp_path):
    a = run_simulate(SMALL, tmp_path / "a.mcap")["session_id"]
    b = run_simulate(SMALL, tmp_path / "b.mcap")["session_id"]
    c = run_simulate(replace(SMALL, seed=5), tmp_path / "c.mcap")["session_id"]
    assert a == b != c


def test_refuses_to_overwrite(tmp_path):
    p = tmp_path / "raw.mcap"
    run_simulate(SMALL, p)
    before = p.read_bytes()
    with pytest.raises(OutputError, match="raw.mcap"):
        run_simulate(SMALL, p)
    assert p.read_bytes() == before


@pytest.mark.skipif(rerun_cli() is None, reason="rerun CLI not installed")
def test_files_pass_rerun_checks(tmp_path):
    p, rrd = tmp_path / "raw.mcap", tmp_path / "raw.rrd"
    run_simulate(SimConfig(duration_s=2, seed=1), p, rrd_path=rrd)
    for args in (["mcap", "check", str(p)], ["rrd", "verify", str(rrd)]):
        res = subprocess.run([rerun_cli(), *args], capture_output=True, text=True)
        assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.parametrize("make,name", [
    (lambda: SimConfig(duration_s=-1), "duration_s"),
    (lambda: SimConfig(duration_s=0), "duration_s"),
    (lambda: SimConfig(rate_hz=0), "rate_hz"),
    (lambda: SimConfig(rate_hz=float("nan")), "rate_hz"),
    (lambda: SimConfig(seed=-3), "seed"),
    (lambda: RigConfig(sensors=()), "rig.sensors"),
    (lambda: RigConfig.paper(0), "sensors"),
    (lambda: RigConfig(sensors=(SensorPlacement("kinect1", 180, 0.3),)), "rig.sensors[0].distance_m"),
    (lambda: RigConfig(sensors=(SensorPlacement("k", 0, 2), SensorPlacement("k", 90, 2))), "rig.sensors"),
    (lambda: RigConfig(reference="kinect9"), "rig.reference"),
    (lambda: SubjectConfig(height_m=0.2), "subject.height_m"),
    (lambda: SubjectConfig(speed_mps=-1), "subject.speed_mps"),
    (lambda: FaultConfig.from_names("spikes,teleport"), "faults"),
    (lambda: FaultConfig.from_names(""), "faults"),
    (lambda: FaultConfig(spike_rate=1.5), "faults.spike_rate"),
    (lambda: FaultConfig(drop_rate=-0.1), "faults.drop_rate"),
])
def test_bad_parameters_name_the_parameter(make, name):
    with pytest.raises(ParameterError) as ei:
        make()
    assert str(ei.value).startswith(name + ":") or str(ei.value).startswith(name + " "), str(ei.value)


def test_fault_names():
    assert FaultConfig.from_names("none").enabled() == ()
    assert set(FaultConfig.from_names("all").enabled()) == set(FaultConfig().enabled())
    fc = FaultConfig.from_names("spikes, occlusion")
    assert fc.enabled() == ("occlusion", "spikes")
    assert "mirror" not in FaultConfig.from_names("all,-mirror").enabled()


@pytest.mark.slow
def test_cli_writes_a_session(tmp_path):
    p = tmp_path / "raw.mcap"
    res = _kinlog("simulate", "-o", str(p), "--sensors", "3", "--seconds", "2", "--seed", "3",
                  "--height", "1.6", "--faults", "spikes,clock")
    assert res.returncode == 0, res.stderr
    assert read_raw(p).keys() == {"kinect1", "kinect2", "kinect3"}
    prov = Recording(p).provenance
    assert prov is not None and prov.params["subject"]["height_m"] == 1.6


@pytest.mark.slow
@pytest.mark.parametrize("args,word", [
    (["--sensors", "0"], "--sensors"),
    (["--seconds", "-5"], "--seconds"),
    (["--rate", "0"], "--rate"),
    (["--faults", "teleport"], "--faults"),
    (["--height", "9"], "--height"),
])
def test_cli_errors_are_one_line(tmp_path, args, word):
    res = _kinlog("simulate", "-o", str(tmp_path / "raw.mcap"), *args)
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and word in lines[0], res.stderr
    assert not (tmp_path / "raw.mcap").exists()


@pytest.mark.slow
def test_cli_refuses_overwrite(tmp_path):
    p = tmp_path / "raw.mcap"
    assert _kinlog("simulate", "-o", str(p), "--seconds", "1").returncode == 0
    res = _kinlog("simulate", "-o", str(p), "--seconds", "1")
    assert res.returncode == 1 and res.stderr.startswith("error: ") and "raw.mcap" in res.stderr
