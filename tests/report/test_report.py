import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from kinlog.errors import InputError
from kinlog.report import build_report, write_report
from kinlog.report.markdown import render_markdown, table1
from tests.report.conftest import write_session

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

DOCS = Path(__file__).resolve().parents[2] / "docs" / "report.md"
METHODS = ("AWF", "RO+AF", "RO+AWF", "kinlog")

# key component after which a name follows, and the placeholder the docs use for it
_NAMED = {"sensors": "<sensor>", "methods": "<method>", "bone_length_std_m": "<bone>", "bone_length_mean_m": "<bone>",
          "outlier_share": "<joint>", "heel_strikes": "<side>", "knee_rom_deg": "<side>",
          "knee_periodicity": "<side>", "loo_per_sensor_m": "<sensor>", "files": "<file>",
          "per_sensor": "<sensor>", "calibration": "<sensor>", "clock_offset_error_s": "<sensor>",
          "parameters": "<parameter>", "cross_view_rules": "<rule>"}


def _patterns(d, prefix=()):
    out = set()
    for k, v in d.items():
        parts = (*prefix, k)
        if prefix and prefix[-1] in _NAMED:
            parts = (*prefix, _NAMED[prefix[-1]])
        if k == "null_reasons":
            out.add("null_reasons.<path>")
            continue
        if isinstance(v, dict) and v:
            out |= _patterns(v, parts)
        else:
            out.add(".".join(parts))
    return out


def _normalise(p: str) -> str:
    p = re.sub(r"^sensors\.<sensor>\.(initial|cleaned)\.", "<series>.", p)
    p = re.sub(r"^truth\.series\.", "<series>.", p)
    return re.sub(r"^methods\.<method>\.", "<series>.", p)


def _documented():
    text = DOCS.read_text()
    block = text.split("```keys", 1)[1].split("```", 1)[0]
    keys = {}
    for line in block.strip().splitlines():
        key = line.split()[0]
        keys[key] = "(truth)" in line
    return keys


@pytest.fixture(scope="module")
def report(session_dir):
    write_report(session_dir)
    return json.loads((session_dir / "report.json").read_text())


def test_report_json_has_exactly_the_documented_keys(report):
    doc = _documented()
    got = {_normalise(p) for p in _patterns(report)}
    # cleaned-only and method-only keys are documented under their full prefix
    allowed = set(doc) | {_normalise(k) for k in doc}
    assert got - allowed == set(), f"undocumented keys: {sorted(got - allowed)}"
    missing = {k for k in doc if k not in got and _normalise(k) not in got}
    assert missing == set(), f"documented but absent: {sorted(missing)}"


def test_issue_minimum_keys(report):
    for s, e in report["sensors"].items():
        assert "bone_length_std_m" in e["initial"]
        for k in ("bone_length_std_m", "outlier_share", "joint_rmse_m", "coverage"):
            assert k in e["cleaned"], (s, k)
    assert set(report["methods"]) == set(METHODS)
    for m, e in report["methods"].items():
        for k in ("bone_length_std_m", "knee_angle_std_deg", "step_width_std_m", "joint_rmse_m", "coverage",
                  "loo_rmse_m"):
            assert k in e, (m, k)
            assert e[k] is not None, (m, k, report["null_reasons"])
    t = report["truth"]
    assert set(t["outliers"]) >= {"precision", "recall", "usable_precision", "usable_recall"}
    assert set(t["calibration"]["kinect1"]) == {"rotation_deg", "translation_m"}
    assert set(t["clock_offset_error_s"]) == {"kinect1", "kinect2", "kinect3"}


def test_numbers_make_sense_against_truth(report):
    m = report["methods"]
    # kinect1 carries 5 % spikes on the left knee and elbow: fusing without removing them is worse
    assert m["AWF"]["joint_rmse_m"] > m["RO+AWF"]["joint_rmse_m"]
    assert m["AWF"]["bone_length_std_m"]["HipLeft-KneeLeft"] > 2 * m["RO+AF"]["bone_length_std_m"]["HipLeft-KneeLeft"]
    assert m["AWF"]["gait"]["knee_periodicity"]["left"] < m["RO+AF"]["gait"]["knee_periodicity"]["left"]
    assert report["sensors"]["kinect1"]["initial"]["bone_length_std_m"]["HipLeft-KneeLeft"] > 0.03
    for name in METHODS:
        e = m[name]
        assert e["joint_rmse_m"] < 0.03
        assert e["loo_rmse_m"] < 0.03
        assert e["coverage"] > 0.95
        # the walker: stride 1.1 s, hips 0.2 m apart, bones constant
        assert e["gait"]["stride_time_s"] == pytest.approx(1.1, abs=0.04)
        assert e["step_width_mean_m"] == pytest.approx(0.2, abs=0.01)
    assert report["truth"]["outliers"]["per_sensor"]["kinect1"]["recall"] > 0.9
    # no joint is unusable here, so the usable-joints scope is the same count
    k1 = report["truth"]["outliers"]["per_sensor"]["kinect1"]
    assert not report["sensors"]["kinect1"]["cleaned"]["unusable_joints"]
    assert k1["usable_recall"] == k1["recall"] and k1["usable_precision"] == k1["precision"]
    for s in ("kinect1", "kinect2"):
        assert report["truth"]["calibration"][s]["rotation_deg"] < 1.0
        assert report["truth"]["calibration"][s]["translation_m"] < 0.02
        assert abs(report["truth"]["clock_offset_error_s"][s]) < 0.017


def test_unusable_joint_gives_backslash_not_zero(report):
    k2 = report["sensors"]["kinect2"]
    assert "FootRight" in k2["cleaned"]["unusable_joints"]
    for kind in ("initial", "cleaned"):
        assert k2[kind]["bone_length_std_m"]["AnkleRight-FootRight"] is None
        assert report["null_reasons"][f"sensors.kinect2.{kind}.bone_length_std_m.AnkleRight-FootRight"] == "unusable"
    assert k2["cleaned"]["outlier_share"]["FootRight"] is None
    assert "never reported" in report["null_reasons"]["sensors.kinect2.cleaned.outlier_share.FootRight"]
    t = table1(report)
    row = next(r for r in t.rows if r[0] == "AnkleRight-FootRight")
    assert row[t.columns.index("kinect2 initial")] == "\\" and row[t.columns.index("kinect2 RO")] == "\\"


def test_files_written_and_rrd_verifies(session_dir, report):
    for f in ("report.json", "report.md", "report.rrd", "report_knee_angle.png", "report_bone_spread.png",
              "report_weights.png"):
        assert (session_dir / f).stat().st_size > 0, f
    md = (session_dir / "report.md").read_text()
    assert "Table I" in md and "Table II" in md and "report_knee_angle.png" in md and "\\" in md
    rerun = shutil.which("rerun") or str(Path(__import__("sys").executable).with_name("rerun"))
    res = subprocess.run([rerun, "rrd", "verify", str(session_dir / "report.rrd")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_session_without_truth(tmp_path):
    d = write_session(tmp_path / "nt", seed=1, truth=False)
    rep = build_report(d).data
    assert "truth" not in rep and rep["session"]["has_truth"] is False
    assert all("joint_rmse_m" not in e for e in rep["methods"].values())
    assert rep["methods"]["kinlog"]["loo_rmse_m"] is not None
    md = render_markdown(rep)
    assert "Joint RMSE" not in md


def test_session_missing_stage_files(tmp_path):
    d = write_session(tmp_path / "part", seed=2, stages=("clean",))
    rep = build_report(d).data
    assert any("aligned.mcap" in m for m in rep["missing"]) and any("fused.mcap" in m for m in rep["missing"])
    for m in METHODS:
        assert rep["methods"][m]["bone_length_std_m"] is None
        assert rep["methods"][m]["loo_rmse_m"] is None
        assert f"methods.{m}" in rep["null_reasons"]
    # the sensors' own entries are still there
    assert rep["sensors"]["kinect1"]["cleaned"]["bone_length_std_m"]["HipLeft-KneeLeft"] > 0
    assert rep["truth"]["outliers"]["recall"] is not None
    assert "calibration" in rep["null_reasons"]["truth.calibration"] or rep["null_reasons"]["truth.calibration"]
    md = render_markdown(rep)
    assert "n/a [" in md and "aligned.mcap missing" in md
    # JSON-serialisable without NaN
    json.dumps(rep, allow_nan=False)


def test_raw_only_and_empty_folder(tmp_path):
    d = write_session(tmp_path / "raw", seed=3, stages=())
    rep = build_report(d).data
    assert rep["sensors"]["kinect1"]["initial"]["bone_length_std_m"]["HipLeft-KneeLeft"] > 0
    assert rep["sensors"]["kinect1"]["cleaned"]["bone_length_std_m"] is None
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no raw.mcap"):
        build_report(tmp_path / "empty")
    with pytest.raises(InputError, match="not a session folder"):
        build_report(tmp_path / "nope")


def test_single_sensor_has_no_loo(tmp_path):
    d = write_session(tmp_path / "one", seed=4, stages=("clean",), n_sensors=1)
    rep = build_report(d).data
    assert rep["methods"]["RO+AF"]["loo_rmse_m"] is None


def test_figures_are_pngs(session_dir, report):
    for f in ("report_knee_angle.png", "report_bone_spread.png", "report_weights.png"):
        assert (session_dir / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_nan_never_in_json(report):
    def walk(v):
        if isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)
        elif isinstance(v, float):
            assert np.isfinite(v)

    walk(report)


NTU = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ntu"


def test_report_on_real_ntu_session_without_truth(tmp_path):
    """Real Kinect v2 data (3 cameras, 2 s, no truth): the stages that can run do; the report
    says what is missing and flags C002's (kinect2's) mis-tracked left arm as '\\'."""
    files = sorted(NTU.glob("*.skeleton")) if NTU.is_dir() else []
    if len(files) != 3:
        pytest.skip(f"NTU sample data not found in {NTU}")
    from kinlog.tasks.clean import run_clean
    from kinlog.tasks.importers import import_ntu

    d = tmp_path / "ntu"
    import_ntu(files, d / "raw.mcap")
    run_clean(d / "raw.mcap", d / "clean.mcap")
    from kinlog.pipeline.runner import run_baselines

    run_baselines(d)  # the initial data (clean.initial.mcap); no aligned.mcap, so no fused baselines
    rep = build_report(d).data
    assert rep["session"]["has_truth"] is False and "truth" not in rep
    assert any("aligned.mcap" in m for m in rep["missing"])
    k2 = rep["sensors"]["kinect2"]
    assert "ElbowLeft" in k2["cleaned"]["unusable_joints"]
    assert k2["initial"]["bone_length_std_m"]["ShoulderLeft-ElbowLeft"] is None
    assert rep["null_reasons"]["sensors.kinect2.initial.bone_length_std_m.ShoulderLeft-ElbowLeft"] == "unusable"
    # kinect3 tracks that arm: a real number, not '\', not 0
    assert rep["sensors"]["kinect3"]["cleaned"]["bone_length_std_m"]["ShoulderLeft-ElbowLeft"] > 0
    json.dumps(rep, allow_nan=False)
    md = render_markdown(rep)
    assert "\\" in md and "aligned.mcap" in md


@pytest.mark.parametrize("seed", [11, 12])
def test_loo_ranks_methods_as_the_truth_does(tmp_path, seed):
    """The truth-free leave-one-sensor-out error orders the methods like the true joint RMSE
    (pairs whose true RMSE differs by more than 20 %)."""
    d = write_session(tmp_path / f"s{seed}", seed=seed)
    m = build_report(d).data["methods"]
    pairs = 0
    for a in METHODS:
        for b in METHODS:
            ra, rb = m[a]["joint_rmse_m"], m[b]["joint_rmse_m"]
            if ra < rb / 1.2:
                pairs += 1
                assert m[a]["loo_rmse_m"] < m[b]["loo_rmse_m"], (a, b, m[a]["loo_rmse_m"], m[b]["loo_rmse_m"])
    assert pairs >= 3
