"""run_align and ``kinlog align``: clean.mcap -> aligned.mcap (+ aligned.rrd, + calibration JSON)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import kinlog.cli.align as cli
from kinlog.errors import FormatError, ParameterError
from kinlog.io import McapOut, Provenance, Recording, read_calibrations, read_skeletons
from kinlog.stages.align import AlignParams
from kinlog.tasks.align import run_align
from kinlog.types import Correction
from tests.conftest import command_app, rerun_cli
from tests.stages.align.test_align import rel_truth, rot_err_deg, session


def _write_clean(path: Path, seed: int = 0, duration: float = 14.0) -> dict:
    sk, truth = session(seed, duration=duration)
    with McapOut(path, Provenance("clean", "sess-align", params={})) as out:
        for s in sk.values():
            out.write_skeletons("clean", s)
    return truth


@pytest.mark.slow
def test_run_align_round_trip(tmp_path: Path) -> None:
    clean = tmp_path / "clean.mcap"
    truth = _write_clean(clean)
    out, rrd, cal = tmp_path / "aligned.mcap", tmp_path / "aligned.rrd", tmp_path / "rig.json"
    # the truth is kinect3-relative: pin the reference (auto is tested in test_align_reference.py)
    summary = run_align(clean, out, AlignParams(reference="kinect3"), rrd_path=rrd, pipeline="default",
                        save_calibration=cal)
    al = read_skeletons(out, "aligned")
    cals = read_calibrations(out)
    assert set(al) == set(cals) == {f"kinect{i}" for i in range(1, 6)}
    ref_t = al["kinect3"].t_ns
    for s, a in al.items():
        assert a.frame == "kinect3" and np.array_equal(a.t_ns, ref_t)
        assert rot_err_deg(cals[s].transform, rel_truth(truth, s)) < 0.5
        assert cals[s].mirrored == truth["mirrored"][s]
        if s != "kinect3":
            assert cals[s].method == "tls-irls-tukey" and cals[s].n_pairs > 1000
            assert (a.correction[a.valid.any(1)] & Correction.INTERPOLATED).all()
            assert np.isfinite(cals[s].rms_residual_m).any()
    rec = Recording(out)
    prov = rec.provenance
    assert prov is not None and prov.stage == "align" and prov.session_id == "sess-align"
    assert prov.params["resample"]["max_gap_s"] == 0.1 and prov.inputs[0]["stage"] == "clean"
    assert rec.summary_record()["align"]["reference"] == "kinect3"
    assert summary["sensors"]["kinect2"]["mirrored"] is True
    doc = json.loads(cal.read_text())
    assert doc["reference"] == "kinect3" and np.allclose(doc["sensors"]["kinect3"]["camera_to_reference"], np.eye(4))
    exe = rerun_cli()
    if exe:
        for args in (["rrd", "verify", str(rrd)], ["mcap", "check", str(out)]):
            res = subprocess.run([exe, *args], capture_output=True, text=True, timeout=120)
            assert res.returncode == 0, res.stderr
    # the saved calibration drives a second run
    out2 = tmp_path / "aligned2.mcap"
    run_align(clean, out2, AlignParams(), calibration_path=cal)
    c2 = read_calibrations(out2)
    assert c2["kinect1"].method == "file:rig.json"
    assert np.allclose(c2["kinect1"].transform.matrix(), cals["kinect1"].transform.matrix(), atol=1e-9)
    assert Recording(out2).provenance.inputs[1]["name"] == "rig.json"


def test_bad_calibration_file(tmp_path: Path) -> None:
    clean = tmp_path / "clean.mcap"
    _write_clean(clean, seed=1, duration=8.0)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(FormatError, match="bad.json"):
        run_align(clean, tmp_path / "a.mcap", AlignParams(), calibration_path=bad)
    assert not (tmp_path / "a.mcap").exists()


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    return command_app(cli)


@pytest.mark.slow
def test_cli(app: typer.Typer, tmp_path: Path) -> None:
    clean = tmp_path / "clean.mcap"
    _write_clean(clean, seed=2, duration=10.0)
    pipe = tmp_path / "p.toml"
    pipe.write_text('[pipeline]\nname = "mine"\n[align.resample]\nmax_gap_s = 0.2\n')
    res = CliRunner().invoke(app, ["align", str(clean), "-o", str(tmp_path / "aligned.mcap"), "--pipeline", str(pipe),
                                   "--reference", "kinect1"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "kinect5" in res.output and "reference kinect1" in res.output
    prov = Recording(tmp_path / "aligned.mcap").provenance
    assert prov is not None and prov.pipeline == "mine" and prov.params["reference"] == "kinect1"
    assert prov.params["resample"]["max_gap_s"] == 0.2
    bad = tmp_path / "bad.toml"
    bad.write_text('[pipeline]\nname = "x"\n[align.rigid]\nbogus = 1\n')
    with pytest.raises(ParameterError, match="bogus"):
        from kinlog.pipeline.config import load_pipeline

        load_pipeline(bad)
