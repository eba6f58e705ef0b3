"""The simulator's parameters: constraints declared beside each field, checked at their bounds,
every error an InvalidParameter whose ``key`` names the field; the CLI names the option."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.adapters.simulate import FaultConfig, RigConfig, SensorPlacement, SimConfig, SubjectConfig
from kinlog.params import InvalidParameter
from tests.pipeline.cli import run_main


def _key(make) -> str:
    with pytest.raises(InvalidParameter) as ei:
        make()
    return ei.value.key


@pytest.mark.parametrize(("make", "ok", "bad", "key"), [
    # closed intervals: the bound itself is accepted, the next value beyond it is not
    (lambda v: SubjectConfig(height_m=v), 1.0, 0.999, "subject.height_m"),
    (lambda v: SubjectConfig(height_m=v), 2.3, 2.301, "subject.height_m"),
    (lambda v: SubjectConfig(trunk_lean_deg=v), -10.0, -10.01, "subject.trunk_lean_deg"),
    (lambda v: SubjectConfig(cadence_spm=v), 160.0, 160.5, "subject.cadence_spm"),
    (lambda v: FaultConfig(spike_rate=v), 1.0, 1.0 + 1e-9, "faults.spike_rate"),
    (lambda v: FaultConfig(clock_jitter_ms=v), 0.0, -1e-9, "faults.clock_jitter_ms"),
    (lambda v: FaultConfig(spike_size_m=v), (0.3, 0.3), (0.3, 0.299), "faults.spike_size_m"),
    (lambda v: FaultConfig(body_lost_duration_s=v), (0.0, 1.0), (-0.1, 1.0), "faults.body_lost_duration_s"),
    # open at 0: the smallest positive value is accepted, 0 is not
    (lambda v: FaultConfig(noise_ref_distance_m=v), 1e-9, 0.0, "faults.noise_ref_distance_m"),
    (lambda v: FaultConfig(drift_tau_s=v), 1e-9, 0.0, "faults.drift_tau_s"),
    (lambda v: SimConfig(duration_s=v), 3600.0, 3600.001, "duration_s"),
    (lambda v: SimConfig(rate_hz=v), 120.0, 120.01, "rate_hz"),
    (lambda v: SimConfig(seed=v), 0, -1, "seed"),
    # the 2-frame rule across duration_s and rate_hz: 2 frames at 30 Hz pass, 1.9 do not
    (lambda v: SimConfig(duration_s=v, rate_hz=30.0), 2 / 30, 1.9 / 30, "duration_s"),
    (lambda v: RigConfig(sensors=(SensorPlacement("kinect1", 180.0, v),)), 0.5, 0.499, "rig.sensors[0].distance_m"),
    (lambda v: RigConfig(range_m=v), (0.0, 0.1), (0.1, 0.1), "rig.range_m"),
    (lambda v: RigConfig(fov_v_deg=v), 170.0, 170.1, "rig.fov_v_deg"),
])
def test_constraints_hold_at_their_bounds(make, ok, bad, key) -> None:
    make(ok)
    with pytest.raises(InvalidParameter) as ei:
        make(bad)
    assert ei.value.key == key
    assert str(ei.value).startswith(key + " = ") or str(ei.value).startswith(key + ":"), str(ei.value)


def test_wrong_types_and_non_finite_values_are_refused() -> None:
    assert _key(lambda: FaultConfig(noise=1)) == "faults.noise"  # a switch is a bool, not 1
    assert _key(lambda: SimConfig(seed=True)) == "seed"
    assert _key(lambda: SimConfig(duration_s=float("inf"))) == "duration_s"
    assert _key(lambda: SubjectConfig(speed_mps=float("nan"))) == "subject.speed_mps"
    assert _key(lambda: SimConfig(faults=RigConfig())) == "faults"
    assert _key(lambda: RigConfig(sensors=[SensorPlacement("kinect1", 0.0, 2.0)])) == "rig.sensors"  # a list
    assert _key(lambda: RigConfig(sensors=(SensorPlacement("kinect 1", 0.0, 2.0),))) == "rig.sensors[0].name"
    cfg = SimConfig(seed=np.int64(7))
    assert type(cfg.seed) is int and cfg.seed == 7  # numpy integers become int (JSON, SeedSequence)


def test_cross_field_rules_name_the_field() -> None:
    two = (SensorPlacement("kinect1", 90.0, 2.0), SensorPlacement("kinect1", 270.0, 2.0))
    with pytest.raises(InvalidParameter, match=r"sensor names repeat: \['kinect1', 'kinect1'\]") as ei:
        RigConfig(sensors=two)
    assert ei.value.key == "rig.sensors"
    with pytest.raises(InvalidParameter, match="kinect9") as ei:
        RigConfig(reference="kinect9")
    assert ei.value.key == "rig.reference"
    assert RigConfig(reference="kinect2").reference_name == "kinect2"
    with pytest.raises(InvalidParameter, match="fewer than 2 frames|at least 2 frames") as ei:
        SimConfig(duration_s=0.05, rate_hz=20.0)  # 1 frame
    assert ei.value.key == "duration_s"


@pytest.mark.parametrize(("spec", "why"), [
    ("", "empty fault list"), ("spikes,teleport", "unknown fault 'teleport'"), ("all,-all", "unknown fault 'all'"),
])
def test_fault_lists_are_checked(spec, why) -> None:
    with pytest.raises(InvalidParameter, match=why) as ei:
        FaultConfig.from_names(spec)
    assert ei.value.key == "faults"


def test_cli_zero_seconds_is_one_error_line(tmp_path, monkeypatch, capsys) -> None:
    out = tmp_path / "s" / "raw.mcap"
    code, _, err = run_main(monkeypatch, capsys, "simulate", "-o", str(out), "--seconds", "0")
    assert code != 0
    assert err.count("\n") == 1 and err.startswith("error: --seconds = 0"), err
    assert "(0, 3600]" in err
    assert not out.exists()
