"""``kinlog calibrate ARCHIVE -o rig.json`` and using its output (``--calibration``, ``[align]
calibration``): aligned.mcap files written from synthetic sessions of one rig."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.io import McapOut, Provenance, Recording, read_calibrations
from kinlog.stages.align import AlignParams
from kinlog.stages.align.calibfile import load_calibration_file
from kinlog.tasks.align import run_align
from kinlog.types import Calibration
from tests.pipeline.cli import run_main
from tests.stages.align.pool_toy import BUMP, REF, TRUE, toy_session

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

_kinlog = run_main


def _archive(root: Path, n: int, moved_from: int | None = None) -> Path:
    for i in range(n):
        al, used = toy_session(100 + i, n=900, moved={"kinect2": BUMP} if moved_from is not None and i >= moved_from
                               else None)
        d = root / f"session{i + 1}"
        d.mkdir(parents=True)
        with McapOut(d / "aligned.mcap", Provenance("align", f"toy-{i}")) as out:
            for sk in al.values():
                out.write_skeletons("aligned", sk)
            for s, tf in used.items():
                out.write_calibration(Calibration(s, REF, tf, np.zeros(25), "tls-irls-tukey"), 0)
    return root


def _rot_err(a, b) -> float:
    return float(np.degrees(Rotation.from_matrix(a.rotation @ b.rotation.T).magnitude()))


def test_calibrate_names_the_move_and_writes_a_usable_rig_file(tmp_path, monkeypatch, capsys) -> None:
    arch = _archive(tmp_path / "arch", 10, moved_from=7)
    rig = tmp_path / "rig.json"
    code, out, err = _kinlog(monkeypatch, capsys, "calibrate", str(arch), "-o", str(rig))
    assert code == 0, err
    # natural order: session10 comes after session9
    assert "kinect2 moved between sessions session7 and session8" in " ".join(out.split())
    cals = load_calibration_file(rig)
    assert set(cals) == {REF, *TRUE}
    for s, tf in TRUE.items():
        assert _rot_err(cals[s].transform, tf) < 0.3
        assert np.linalg.norm(cals[s].transform.translation - tf.translation) < 0.01
    doc = json.loads(rig.read_text())
    assert doc["sensors"]["kinect2"]["sessions_left_out"] == ["session8", "session9", "session10"]
    assert doc["sensors"]["kinect1"]["n_sessions"] == 10
    assert 0 < doc["sensors"]["kinect1"]["posterior_rotation_std_deg"] < 0.3
    assert "session_clock_offset_ns" not in doc["sensors"]["kinect1"]  # clocks are per session
    assert [s["name"] for s in doc["pooled"]["sessions"]] == [f"session{i}" for i in range(1, 11)]
    assert all(len(s["sha256"]) == 64 for s in doc["pooled"]["sessions"])


def test_calibrate_bad_input_is_one_error_line_and_keeps_the_old_file(tmp_path, monkeypatch, capsys) -> None:
    rig = tmp_path / "rig.json"
    rig.write_text("old")
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _out, err = _kinlog(monkeypatch, capsys, "calibrate", str(empty), "-o", str(rig))
    assert code == 1 and err.startswith("error: ") and err.count("\n") == 1 and "empty" in err
    arch = _archive(tmp_path / "arch", 1)
    code, _out, err = _kinlog(monkeypatch, capsys, "calibrate", str(arch), "-o", str(rig))
    assert code == 1 and "pooling needs >= 2" in err
    _archive(tmp_path / "arch2", 2)
    (tmp_path / "arch2" / "session2" / "aligned.mcap").write_bytes(b"not an mcap file")
    code, _out, err = _kinlog(monkeypatch, capsys, "calibrate", str(tmp_path / "arch2"), "-o", str(rig))
    assert code == 1 and err.startswith("error: ") and "session2" in err
    code, _out, err = _kinlog(monkeypatch, capsys, "calibrate", str(tmp_path / "missing"), "-o", str(rig))
    assert code == 1 and "missing" in err
    code, _out, err = _kinlog(monkeypatch, capsys, "calibrate", str(arch), "-o", str(rig), "--max-chi2", "-1")
    assert code == 1 and "--max-chi2" in err
    assert rig.read_text() == "old"


def _write_clean(path: Path) -> None:
    from tests.stages.align.test_align import session

    sk, _truth = session(0, duration=14.0)
    with McapOut(path, Provenance("clean", "sess-align", params={})) as out:
        for s in sk.values():
            out.write_skeletons("clean", s)


def test_align_takes_the_rig_file_from_its_params_and_records_it(tmp_path) -> None:
    clean = tmp_path / "clean.mcap"
    _write_clean(clean)
    rig = tmp_path / "rig.json"
    # the hand-built session scores against kinect3-relative truth: pin the reference (auto has its own tests)
    own = run_align(clean, tmp_path / "own.mcap", AlignParams(reference="kinect3"), save_calibration=rig)
    assert own["sensors"]["kinect1"]["method"] == "tls-irls-tukey"
    out = tmp_path / "aligned.mcap"
    summary = run_align(clean, out, AlignParams(reference="kinect3", calibration=str(rig)))
    assert summary["calibration_file"] == str(rig)
    cals = read_calibrations(out)
    given = load_calibration_file(rig)
    assert cals["kinect1"].method == "file:rig.json"
    assert np.allclose(cals["kinect1"].transform.matrix(), given["kinect1"].transform.matrix())
    # clocks still from the session itself
    assert summary["sensors"]["kinect1"]["clock_method"] != "calibration"
    prov = Recording(out).provenance
    assert prov.params["calibration"] == str(rig)
    assert [i["name"] for i in prov.inputs] == ["clean.mcap", "rig.json"]


def test_pipeline_calibration_is_relative_to_the_pipeline_file(tmp_path) -> None:
    from kinlog.pipeline.config import load_pipeline

    (tmp_path / "p").mkdir()
    f = tmp_path / "p" / "rig.toml"
    f.write_text('[pipeline]\nname = "rig"\n[align]\ncalibration = "rig.json"\n')
    pl = load_pipeline(f)
    assert pl.align.calibration == str((tmp_path / "p" / "rig.json").absolute())
    f.write_text('[pipeline]\nname = "rig"\n[align]\ncalibration = 3\n')
    with pytest.raises(Exception, match="align.calibration"):
        load_pipeline(f)


def test_run_with_a_missing_or_foreign_calibration_stops_before_any_work(tmp_path, monkeypatch, capsys) -> None:
    from tests.pipeline.fakes import TASKS, make_session

    monkeypatch.setattr("kinlog.pipeline.runner.default_tasks", lambda: dict(TASKS))
    repo = Path(__file__).resolve().parents[2]
    s = make_session(tmp_path / "s", seed=1)
    code, _out, err = _kinlog(monkeypatch, capsys, "run", str(repo / "pipelines" / "default.toml"), str(s),
                              "--calibration", str(tmp_path / "nope.json"))
    assert code == 1 and "nope.json" in err and not (s / "clean.mcap").exists()
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"reference": "kinect1", "sensors": {"kinect2": {
        "quaternion_xyzw": [0, 0, 0, 1], "translation": [1, 0, 0]}}}))
    # a file for another reference than the one named (with reference auto, the file's reference is used)
    code, _out, err = _kinlog(monkeypatch, capsys, "run", str(repo / "pipelines" / "default.toml"), str(s),
                              "--calibration", str(other), "--reference", "kinect3")
    assert code == 1 and "other.json" in err and "kinect3" in err and not (s / "clean.mcap").exists()
