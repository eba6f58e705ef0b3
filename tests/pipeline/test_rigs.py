"""Any rig through the shipped pipelines, by name: 2, 3, 4 and 8 sensors not called kinectN, and
an Azure Kinect (32-joint) session. The reference is ``auto``; the tests recount the rule's
score from clean.mcap, check that every output names the chosen sensor, and score the
calibration and the fusion against the simulator's truth."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinlog.adapters.simulate import RigConfig, SimConfig
from kinlog.io import Recording, read_calibrations, read_fused, read_skeletons
from kinlog.tasks.simulate import run_simulate
from kinlog.types import TrackingState
from tests.pipeline.cli import run_main

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

NAMES = ("front_left", "cam_b", "rear", "Sensor_4", "x5", "lab_pc6", "k7", "side_r")
# (sensors, seconds, joint set): short sessions. Two sensors face each other across the subject
# (90 and 270 deg); their clock search needs more gait than a rig with a sensor behind (on 12 s
# sessions it finds no clear peak for 4 of 8 seeds with the paper's cleaning, 1 of 8 with
# kinlog's; on 30 s sessions for none of the four seeds that failed).
RIGS = {
    "2": (2, 30.0, "kinect_v2"),
    "3": (3, 12.0, "kinect_v2"),
    "4": (4, 10.0, "kinect_v2"),
    "8": (8, 8.0, "kinect_v2"),
    "3-azure": (3, 12.0, "azure_kinect"),
}


_kinlog = run_main


def named_rig(n: int) -> RigConfig:
    """The simulator's n-sensor layout with the sensors renamed (no kinectN)."""
    rig = RigConfig.paper(n)
    return replace(rig, sensors=tuple(replace(p, name=nm) for p, nm in zip(rig.sensors, NAMES, strict=False)))


@pytest.fixture(scope="module")
def raws(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("rigs")
    out = {}
    for key, (n, secs, js) in RIGS.items():
        path = root / key / "raw.mcap"
        path.parent.mkdir()
        run_simulate(SimConfig(duration_s=secs, seed=0, rig=named_rig(n)), path, joint_set=js)
        out[key] = path
    return out


def _session(raws: dict[str, Path], key: str, tmp_path: Path) -> Path:
    s = tmp_path / key
    s.mkdir(parents=True)
    shutil.copyfile(raws[key], s / "raw.mcap")
    return s


def _most_tracked(session: Path) -> str:
    """The rule's score recounted here: valid and TRACKED joint-frames in clean.mcap."""
    clean = read_skeletons(Recording(session / "clean.mcap"), "clean")
    score = {s: int((sk.valid & (sk.state == TrackingState.TRACKED)).sum()) for s, sk in clean.items()}
    return min(score, key=lambda s: (-score[s], s))


@pytest.mark.parametrize("pipeline", ["default", "paper"])
@pytest.mark.parametrize("key", list(RIGS))
def test_any_rig_through_the_shipped_pipelines(raws, key, pipeline, tmp_path, monkeypatch, capsys) -> None:
    n, _secs, js = RIGS[key]
    s = _session(raws, key, tmp_path)
    code, out, err = _kinlog(monkeypatch, capsys, "run", pipeline, str(s), "--no-rrd")
    assert code == 0, err
    ref = _most_tracked(s)
    assert ref in NAMES[:n]
    assert f"reference sensor: {ref} (auto: most TRACKED joint-frames" in " ".join(out.split())
    prov = Recording(s / "aligned.mcap").provenance
    assert prov.params["reference"] == "auto" and prov.resolved["reference"] == ref
    cals = read_calibrations(s / "aligned.mcap")
    assert set(cals) == set(NAMES[:n]) and {c.reference for c in cals.values()} == {ref}
    aligned = read_skeletons(Recording(s / "aligned.mcap"), "aligned")
    assert {sk.frame for sk in aligned.values()} == {ref} and {sk.joint_set.name for sk in aligned.values()} == {js}
    fused, _method, _ = read_fused(s / "fused.mcap")
    assert fused.frame == ref and fused.joint_set.name == js
    rep = json.loads((s / "report.json").read_text())
    assert rep["session"]["reference"] == ref and rep["session"]["joint_set"] == js
    # against the truth: every sensor's transform into the chosen reference, and the fusion.
    # The paper's unweighted, non-robust fit after Algorithm 1 alone is the looser one (two
    # sensors facing each other: 3.0 deg, 11 cm; kinlog's 0.4 deg, 1.1 cm on the same session).
    # Measured worst sensor per rig, seed 0: default 0.4-1.3 deg, 1.1-5.4 cm; paper 0.8-3.2 deg,
    # 2.9-12.5 cm. The fusion must beat every single cleaned sensor (default: kinlog 1.7-3.8 cm
    # vs 4.2-6.6 cm; paper: RO+AF 5.5-10.6 cm vs 7.2-15.1 cm).
    rot, tr, fused_max = (2.5, 0.07, 0.05) if pipeline == "default" else (4.0, 0.15, 0.12)
    for sensor, e in rep["truth"]["calibration"].items():
        assert e["rotation_deg"] < rot and e["translation_m"] < tr, (sensor, e)
    best = rep["methods"]["kinlog" if pipeline == "default" else "RO+AF"]["joint_rmse_m"]
    single = min(v["cleaned"]["joint_rmse_m"] for v in rep["sensors"].values())
    assert best < min(single, fused_max), (best, single)


def test_reference_option_overrides_the_pipeline(raws, tmp_path, monkeypatch, capsys) -> None:
    s = _session(raws, "3", tmp_path)
    code, out, err = _kinlog(monkeypatch, capsys, "run", "default", str(s), "--no-rrd", "--reference", "rear")
    assert code == 0, err
    assert "reference sensor: rear (given)" in out
    prov = Recording(s / "aligned.mcap").provenance
    assert prov.params["reference"] == "rear" and prov.resolved == {"reference": "rear", "reference_rule": "given"}
    assert {c.reference for c in read_calibrations(s / "aligned.mcap").values()} == {"rear"}
    # a name the session lacks: one error line naming the sensors and the way out, nothing written
    s2 = _session(raws, "3", tmp_path / "again")
    code, _out, err = _kinlog(monkeypatch, capsys, "run", "paper", str(s2), "--no-rrd", "--reference", "kinect3")
    assert code == 1 and err.count("\n") == 1
    # found before any stage runs (issue 17's preflight), naming every sensor the session has
    assert err.startswith("error: [align] reference = 'kinect3'") and "no such sensor with frames" in err
    assert all(f"{s} (" in err for s in ("cam_b", "front_left", "rear"))
    assert "--reference NAME" in err and "--reference auto" in err
    assert not (s2 / "aligned.mcap").exists() and not (s2 / "fused.mcap").exists()


def test_azure_session_keeps_its_32_joints_and_matches_v2_accuracy(raws, tmp_path, monkeypatch, capsys) -> None:
    """The same simulated session in either joint set: the 25 shared joints fuse to the same
    accuracy (within 1 cm RMS of each other), the fused set has all 32 Azure joints."""
    a, v = _session(raws, "3-azure", tmp_path), _session(raws, "3", tmp_path)
    for s in (a, v):
        code, _out, err = _kinlog(monkeypatch, capsys, "run", "default", str(s), "--no-rrd")
        assert code == 0, err
    fa, _m, _ = read_fused(a / "fused.mcap")
    assert fa.positions.shape[1] == 32 and np.isfinite(fa.positions).all(axis=2).mean() > 0.9
    ra = json.loads((a / "report.json").read_text())["methods"]["kinlog"]["joint_rmse_m"]
    rv = json.loads((v / "report.json").read_text())["methods"]["kinlog"]["joint_rmse_m"]
    assert abs(ra - rv) < 0.01, (ra, rv)
