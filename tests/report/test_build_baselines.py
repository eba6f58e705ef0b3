"""The report reads the paper's baselines from their files (fused.awf/ro-af/ro-awf.mcap, made by
the runner's baseline steps) and only measures: a missing file is reported, never recomputed."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from kinlog.report import build_report
from tests.report.conftest import write_session

BASELINE_FILES = {"AWF": "fused.awf.mcap", "RO+AF": "fused.ro-af.mcap", "RO+AWF": "fused.ro-awf.mcap"}


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return write_session(tmp_path_factory.mktemp("baselines") / "s", seed=6)


@pytest.fixture(scope="module")
def full(session):
    return build_report(session).data


def test_report_neither_cleans_aligns_nor_fuses_a_baseline(session, full, monkeypatch):
    import kinlog.stages.align as align_mod
    import kinlog.stages.clean as clean_mod

    def refuse(*a, **k):
        raise AssertionError("the report re-ran a stage")

    monkeypatch.setattr(clean_mod, "clean_session", refuse)
    monkeypatch.setattr(align_mod, "align_session", refuse)
    again = build_report(session).data
    assert json.dumps(again, sort_keys=True) == json.dumps(full, sort_keys=True)
    assert all(full["methods"][m]["joint_rmse_m"] > 0 for m in BASELINE_FILES)


@pytest.mark.parametrize("method", sorted(BASELINE_FILES))
def test_a_missing_baseline_file_is_reported_and_the_rest_kept(session, full, tmp_path, method):
    d = tmp_path / "s"
    shutil.copytree(session, d)
    (d / BASELINE_FILES[method]).unlink()
    rep = build_report(d).data
    assert f"{BASELINE_FILES[method]}: file not found" in rep["missing"]
    assert rep["methods"][method]["bone_length_std_m"] is None and rep["methods"][method]["loo_rmse_m"] is None
    assert BASELINE_FILES[method] in rep["null_reasons"][f"methods.{method}"]
    for other in {*BASELINE_FILES, "kinlog"} - {method}:
        assert rep["methods"][other] == full["methods"][other], other
    assert rep["sensors"] == full["sensors"]


def test_awf_file_is_the_paper_chain_computed_in_memory(session):
    """raw -> passthrough clean -> align with the session's calibrations and clocks -> awf-paper,
    done here with the stage functions, gives fused.awf.mcap's joints exactly (sensors in the
    file's order, as every fusion reads them)."""
    from kinlog.io import read_calibrations, read_fused, read_raw, read_skeletons
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import CleanParams, clean_session
    from kinlog.stages.fuse import FuseParams, fuse

    cleaned = clean_session(read_raw(session / "raw.mcap"), CleanParams.passthrough())
    initial = {s: r.skeletons for s, r in cleaned.items()}
    res = align_session(initial, AlignParams(), calibrations=read_calibrations(session / "aligned.mcap"),
                        use_calibration_clocks=True)
    order = list(read_skeletons(session / "aligned.initial.mcap", "aligned"))
    mine = fuse({s: res.aligned[s] for s in order}, FuseParams.paper()).fused
    got = read_fused(session / "fused.awf.mcap")[0]
    assert np.array_equal(got.valid, mine.valid) and got.valid.any()
    assert np.array_equal(got.positions[got.valid], mine.positions[mine.valid])


def test_report_command_remakes_a_missing_baseline(session, full, tmp_path):
    from typer.testing import CliRunner

    import kinlog.cli.report as cli
    from kinlog.io import Recording
    from tests.conftest import command_app

    d = tmp_path / "s"
    shutil.copytree(session, d)
    (d / "fused.ro-awf.mcap").unlink()
    res = CliRunner().invoke(command_app(cli), ["report", str(d), "--no-figures", "--no-rrd"], env={"COLUMNS": "160"})
    assert res.exit_code == 0, res.output
    prov = Recording(d / "fused.ro-awf.mcap").provenance
    assert prov.stage == "fuse" and prov.params["method"] == "awf-paper"
    rep = json.loads((d / "report.json").read_text())
    assert rep["missing"] == full["missing"] and rep["methods"]["RO+AWF"] == full["methods"]["RO+AWF"]
