"""The report against a reference skeleton, checked on the simulator: its truth at 100 Hz with
2 mm noise, on another clock and in another frame, used as the reference."""

from __future__ import annotations

import dataclasses
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.errors import InputError
from kinlog.metrics import truth as tm
from kinlog.metrics.reference import ReferenceSeries
from kinlog.report import build_report, write_report
from kinlog.report.reference import ReferenceOptions, read_transform_file
from kinlog.types import RigidTransform

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

DOCS = Path(__file__).resolve().parents[2] / "docs" / "report.md"
LAB = RigidTransform(Rotation.from_euler("zyx", [35.0, -12.0, 4.0], degrees=True).as_matrix(),
                     np.array([1.4, -0.3, 2.9]))
CLOCK_NS = 2_500_000_000  # reference clock - true clock
START_S = 0.3  # the reference recording starts this late: the clock search is not centred on the answer


def _write_session(folder: Path, seed: int, seconds: float, gait: str = "normal"):
    from kinlog.adapters.simulate import SimConfig, simulate
    from kinlog.io import McapOut, Provenance, input_record
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import CleanParams, clean_session
    from kinlog.stages.fuse import FuseParams, fuse

    sid = f"test-reference-{seed}"
    from kinlog.adapters.simulate.config import subject_preset

    res = simulate(SimConfig(duration_s=seconds, seed=seed, subject=subject_preset(gait)))
    folder.mkdir(parents=True)
    raw_p = folder / "raw.mcap"
    with McapOut(raw_p, Provenance("simulate", sid)) as out:
        for s, raw in res.raws.items():
            out.write_raw(raw, res.infos.get(s))
        out.write_truth(res.truth)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cp, ap, fp = CleanParams(), AlignParams(), FuseParams()
        cl = clean_session(res.raws, cp)
        al = align_session({s: r.skeletons for s, r in cl.items()}, ap)
        fr = fuse(al.aligned, fp)
    clean_p, al_p = folder / "clean.mcap", folder / "aligned.mcap"
    prov = Provenance("clean", sid, dataclasses.asdict(cp), "test", (input_record(raw_p, "simulate"),))
    with McapOut(clean_p, prov) as out:
        for r in cl.values():
            out.write_skeletons("clean", r.skeletons)
    prov = Provenance("align", sid, dataclasses.asdict(ap), "test", (input_record(clean_p, "clean"),))
    with McapOut(al_p, prov) as out:
        for sk in al.aligned.values():
            out.write_skeletons("aligned", sk)
        for cal in al.calibrations.values():
            out.write_calibration(cal, int(al.aligned[al.reference].t_ns[0]))
    with McapOut(folder / "fused.mcap", Provenance("fuse", sid, dataclasses.asdict(fp), "test",
                                                   (input_record(al_p, "align"),))) as out:
        out.write_fused(fr.fused, fr.method, fr.n_sensors)
        out.write_weights(fr.weights)
    from kinlog.pipeline.runner import run_baselines

    run_baselines(folder)  # the paper's baselines as files, which the report reads
    return res, al.reference, fr.fused


def _reference(truth, rng) -> ReferenceSeries:
    t = np.arange(int(START_S * 1e9), int(truth.t_ns[-1]), 10_000_000, dtype=np.int64)  # 100 Hz, true clock
    world = tm.truth_at(truth, t)
    pos = LAB.apply(world) + rng.normal(0.0, 0.002, world.shape)
    return ReferenceSeries(t + CLOCK_NS, pos, np.isfinite(pos).all(axis=2), tuple(truth.joint_set.joints), "mocap.trc")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    res, ref, fused = _write_session(tmp_path_factory.mktemp("refsess") / "s", seed=3, seconds=30.0)
    return tmp_path_factory.getbasetemp(), res, ref, fused


@pytest.fixture(scope="module")
def reported(session):
    base, res, ref, fused = session
    folder = next(base.glob("refsess*/s"))
    write_report(folder, rrd=False, reference=_reference(res.truth, np.random.default_rng(0)))
    return folder, json.loads((folder / "report.json").read_text()), (folder / "report.md").read_text()


def test_joint_rmse_against_the_reference_matches_the_truth_metrics(reported):
    # with the transform ESTIMATED against the kinlog fusion, the fit takes up part of the
    # fusion's own systematic error (a common offset of the fused joints is indistinguishable
    # from a frame translation): measured 0.6-1.3 mm below the truth metric on this session;
    # with the transform given it matches to 1 mm (test_given_clock_and_transform_are_used)
    _, data, _ = reported
    for m, e in data["methods"].items():
        got = data["reference"]["methods"][m]["joint_rmse_m"]
        assert got == pytest.approx(e["joint_rmse_m"], abs=0.002), m
        assert got <= e["joint_rmse_m"] + 0.0005, m
    # the truth against its noisy copy: the 2 mm noise (3D: 3.5 mm) plus the estimated
    # transform's misplacement at the subject
    assert 0.003 < data["reference"]["truth"]["joint_rmse_m"] < 0.010


def test_the_reference_clock_and_transform_are_recovered(session, reported):
    _, res, ref, fused = session
    _, data, _ = reported
    al = data["reference"]["alignment"]
    assert al["clock_method"] == "estimated" and al["transform_method"] == "estimated"
    # true answer: reference time - fused time (the reference sensor's host clock) at one true instant
    h = res.truth.host_t_ns[ref]
    true_t = res.truth.true_t_ns[ref]
    expected = (int(true_t[0]) + CLOCK_NS) - int(h[0])
    # drift is not fitted below 30 s (TimeSyncParams.min_drift_span_s): one offset
    assert al["clock_drift"] == 0.0
    assert abs(al["clock_offset_ns"] - expected) < 5e6, (al["clock_offset_ns"] - expected) / 1e6
    true_tf = res.truth.poses[ref].inverse().compose(LAB.inverse())  # lab -> world -> reference sensor
    est = RigidTransform(np.array(al["rotation"]), np.array(al["translation_m"]))
    rot_err, _ = tm.transform_error(est, true_tf)
    assert rot_err < 1.5  # fitted to the fusion's biased joints: 0.8 deg here
    # where it matters, at the subject (pelvis, mid-session): within 2 cm
    pelvis = tm.truth_at(res.truth, np.array([res.truth.t_ns[len(res.truth.t_ns) // 2]]))[0, 0]
    lab_p = LAB.apply(pelvis[None])
    assert np.linalg.norm(est.apply(lab_p) - true_tf.apply(lab_p)) < 0.02


def test_gait_agreement_of_the_truth_is_near_perfect(reported):
    _, data, _ = reported
    g = data["reference"]["truth"]["gait_agreement"]
    for p in ("stride_time_s", "cadence_steps_per_min", "knee_flexion_curve_rmse_deg"):
        assert g[p]["icc_2_1"] > 0.95, (p, g[p])
    assert abs(g["step_width_m"]["mean_diff"]) < 0.002
    assert g["step_width_m"]["loa_high"] - g["step_width_m"]["loa_low"] < 0.02
    assert abs(g["step_length_m"]["mean_diff"]) < 0.005
    assert g["knee_flexion_curve_rmse_deg"]["rmse_mean"] < 1.5
    k = data["reference"]["methods"]["kinlog"]["gait_agreement"]
    assert k["stride_time_s"]["n"] >= 0.8 * g["stride_time_s"]["n"]
    for p, e in k.items():  # limits of agreement bracket the bias
        assert e["loa_low"] <= e["mean_diff"] <= e["loa_high"], p


def test_report_md_has_the_tables_and_the_bland_altman_figure(reported):
    folder, _, md = reported
    assert "![Bland-Altman against the reference](report_bland_altman.png)" in md
    assert (folder / "report_bland_altman.png").stat().st_size > 10_000
    assert "Agreement with the reference per stride" in md and "joint RMSE / bias" in md
    assert "Gait per stride: mean +- sd over strides" in md


def _documented_reference_keys() -> set[str]:
    text = DOCS.read_text()
    block = text.split("```keys-reference", 1)[1].split("```", 1)[0]
    return {line.split()[0] for line in block.strip().splitlines()}


def _patterns(d, prefix=()):
    named = {"methods": "<method>", "sensors": "<sensor>", "joint_rmse_per_joint_m": "<joint>",
             "joint_bias_per_joint_m": "<joint>", "gait_agreement": "<parameter>", "parameters": "<parameter>"}
    out = set()
    for k, v in d.items():
        parts = (*prefix, named[prefix[-1]] if prefix and prefix[-1] in named else k)
        if isinstance(v, dict) and v:
            out |= _patterns(v, parts)
        else:
            out.add(".".join(parts))
    return out


def test_reference_keys_are_documented(reported):
    _, data, _ = reported
    got = {re.sub(r"^reference\.(methods\.<method>|sensors\.<sensor>|truth)\.", "reference.<series>.", p)
           for p in _patterns({"reference": data["reference"]})}
    doc = _documented_reference_keys()
    assert got - doc == set(), f"undocumented: {sorted(got - doc)}"
    assert doc - got == set(), f"documented but absent: {sorted(doc - got)}"


def test_given_clock_and_transform_are_used(session):
    base, res, ref, fused = session
    folder = next(base.glob("refsess*/s"))
    h, true_t = res.truth.host_t_ns[ref], res.truth.true_t_ns[ref]
    offset = (int(true_t[0]) + CLOCK_NS) - int(h[0])
    opts = ReferenceOptions(clock_offset_ns=offset, transform=res.truth.poses[ref].inverse().compose(LAB.inverse()))
    rep = build_report(folder, reference=_reference(res.truth, np.random.default_rng(1)), reference_options=opts)
    r = rep.data["reference"]
    assert r["alignment"]["clock_method"] == "given" and r["alignment"]["transform_method"] == "given"
    for m, e in rep.data["methods"].items():
        assert r["methods"][m]["joint_rmse_m"] == pytest.approx(e["joint_rmse_m"], abs=0.001), m


def test_a_reference_without_common_joints_is_reported_not_fatal(session):
    base, res, _, _ = session
    folder = next(base.glob("refsess*/s"))
    bad = _reference(res.truth, np.random.default_rng(2))
    bad = dataclasses.replace(bad, joints=tuple(f"M{i}" for i in range(len(bad.joints))))
    rep = build_report(folder, reference=bad)
    assert "no joint of the reference" in rep.data["reference"]["error"]


def test_transform_file(tmp_path):
    p = tmp_path / "tf.json"
    p.write_text(json.dumps({"rotation": LAB.rotation.tolist(), "translation_m": LAB.translation.tolist()}))
    tf = read_transform_file(p)
    np.testing.assert_allclose(tf.rotation, LAB.rotation)
    p.write_text(json.dumps({"rotation": (2 * np.eye(3)).tolist(), "translation_m": [0, 0, 0]}))
    with pytest.raises(InputError, match="proper rotation"):
        read_transform_file(p)
    p.write_text("{")
    with pytest.raises(InputError, match="not a transform file"):
        read_transform_file(p)


def test_an_unreadable_reference_file_is_listed_as_missing(session_dir, tmp_path):
    import shutil

    folder = tmp_path / "s"
    shutil.copytree(session_dir, folder)
    (folder / "reference.mcap").write_bytes(b"not an mcap")
    rep = build_report(folder)
    assert any("reference.mcap" in m for m in rep.data["missing"]), rep.data["missing"]
    assert "reference" not in rep.data


def test_the_hook_reads_reference_mcap_through_kinlog_io(session, monkeypatch):
    """load_reference -> kinlog.io.read_reference (issue 15a's reader, faked here with the
    shape of its kinlog.types.Reference: t_ns, positions, valid, joint_set, source)."""
    import types

    import kinlog.io

    base, res, _, _ = session
    folder = next(base.glob("refsess*/s"))
    ref = _reference(res.truth, np.random.default_rng(3))
    calls = []

    def fake_read_reference(path):
        calls.append(Path(path))
        return types.SimpleNamespace(t_ns=ref.t_ns, positions=ref.positions, valid=ref.valid,
                                     joint_set=res.truth.joint_set, source="walk01.c3d")

    monkeypatch.setattr(kinlog.io, "read_reference", fake_read_reference, raising=False)
    (folder / "reference.mcap").write_bytes(b"")
    try:
        rep = build_report(folder)
    finally:
        (folder / "reference.mcap").unlink()
    assert calls == [folder / "reference.mcap"]
    assert rep.data["reference"]["source"] == "walk01.c3d"
    assert rep.data["reference"]["methods"]["kinlog"]["joint_rmse_m"] == pytest.approx(
        rep.data["methods"]["kinlog"]["joint_rmse_m"], abs=0.002)


@pytest.mark.parametrize("args, err, match", [
    (["--reference-offset-ms", "nan"], "ParameterError", "finite"),
    (["--reference-transform", "BAD"], "InputError", "not a transform file"),
])
def test_cli_reference_options_bad_input(tmp_path, args, err, match):
    from typer.testing import CliRunner

    import kinlog.cli.report as cli
    from tests.conftest import command_app

    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "raw.mcap").write_bytes(b"")
    (folder / "reference.mcap").write_bytes(b"")
    (tmp_path / "BAD").write_text("{")
    args = [a.replace("BAD", str(tmp_path / "BAD")) for a in args]
    res = CliRunner().invoke(command_app(cli), ["report", str(folder), *args])
    assert type(res.exception).__name__ == err and match in str(res.exception)
    assert sorted(p.name for p in folder.iterdir()) == ["raw.mcap", "reference.mcap"]  # nothing written


def test_cli_reference_options_without_a_reference(tmp_path):
    from typer.testing import CliRunner

    import kinlog.cli.report as cli
    from tests.conftest import command_app

    (tmp_path / "s").mkdir()
    res = CliRunner().invoke(command_app(cli), ["report", str(tmp_path / "s"), "--reference-offset-ms", "5"])
    assert isinstance(res.exception, InputError) and "no reference.mcap" in str(res.exception)
