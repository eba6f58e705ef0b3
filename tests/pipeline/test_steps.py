"""The pipeline as a list of steps (kinlog.pipeline.steps) and the paper's baselines as steps
that write their own fused files with provenance (kinlog.pipeline.runner.run_baselines)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from kinlog.io import Recording, read_fused, read_skeletons, sha256_file
from kinlog.pipeline.config import ReportOptions, canonical_json, load_pipeline, params_json
from kinlog.pipeline.runner import run_baselines, run_session
from kinlog.pipeline.steps import build_steps
from tests.pipeline.fakes import TASKS, make_session

REPO = Path(__file__).resolve().parents[2]
BASELINE_STEPS = [
    ("clean.initial", "clean", ("raw.mcap",), "clean.initial.mcap"),
    ("align.initial", "realign", ("clean.initial.mcap", "aligned.mcap"), "aligned.initial.mcap"),
    ("fuse.awf", "fuse", ("aligned.initial.mcap",), "fused.awf.mcap"),
    ("fuse.ro-af", "fuse", ("aligned.mcap",), "fused.ro-af.mcap"),
    ("fuse.ro-awf", "fuse", ("aligned.mcap",), "fused.ro-awf.mcap"),
]
REPORT_INPUTS = ("raw.mcap", "clean.mcap", "aligned.mcap", "fused.mcap", "reference.mcap", "clean.initial.mcap",
                 "aligned.initial.mcap", "fused.awf.mcap", "fused.ro-af.mcap", "fused.ro-awf.mcap")
ONE_PASS = [("clean", "clean", ("raw.mcap",), "clean.mcap")]
TWO_PASS = [("clean.pass1", "clean", ("raw.mcap",), "clean.pass1.mcap"),
            ("align.pass1", "align", ("clean.pass1.mcap",), "aligned.pass1.mcap"),
            ("clean", "clean", ("raw.mcap", "aligned.pass1.mcap"), "clean.mcap")]
STAGES = [("align", "align", ("clean.mcap",), "aligned.mcap"), ("fuse", "fuse", ("aligned.mcap",), "fused.mcap")]


def _rows(steps):
    return [(s.name, s.task, s.inputs, s.output) for s in steps]


@pytest.mark.parametrize(("name", "clean"), [("paper", ONE_PASS), ("default", TWO_PASS), ("ntu", TWO_PASS)])
def test_step_list_of_each_shipped_pipeline(name, clean):
    pl = load_pipeline(REPO / "pipelines" / f"{name}.toml")
    steps = build_steps(pl)
    report = [("report", "report", REPORT_INPUTS, "report.json")]
    assert _rows(steps) == clean + STAGES + BASELINE_STEPS + report
    by = {s.name: s for s in steps}
    # the stages' parameters are the pipeline's; the baselines' are the paper's settings
    assert by["clean"].params == pl.clean and by["align"].params == pl.align and by["fuse"].params == pl.fuse
    assert by["fuse.ro-af"].params.method == "average"
    paper = dataclasses.replace(type(pl.fuse).paper(), foxglove=False)  # the report reads no baseline scene
    assert by["fuse.awf"].params == by["fuse.ro-awf"].params == paper
    assert not by["fuse.ro-af"].params.foxglove
    assert by["clean.initial"].params == type(pl.clean).passthrough()
    assert by["align.initial"].params == dataclasses.replace(pl.align, foxglove=False)
    assert by["align.initial"].paths == (("calibrations_path", "aligned.mcap"),)
    # only the main stages write an .rrd
    assert {s.name for s in steps if s.rrd} == {"clean", "align", "fuse", "report"}
    # without the report there are no baselines either
    off = build_steps(dataclasses.replace(pl, report=ReportOptions(enabled=False)))
    assert _rows(off) == clean + STAGES


def test_no_baseline_steps_for_stand_in_parameter_classes(tmp_path):
    """A pipeline whose classes lack the paper's settings (the fakes) runs the stages and the report."""
    from tests.pipeline.test_runner import _pipeline

    assert [s.name for s in build_steps(_pipeline())] == ["clean", "align", "fuse", "report"]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from tests.report.conftest import write_session

    return write_session(tmp_path_factory.mktemp("steps") / "s", seed=3)


def test_baselines_are_files_with_provenance(session):
    def prov(name):
        return Recording(session / name).provenance

    def recorded(name):
        return [(i["name"], i["sha256"]) for i in prov(name).inputs]

    def h(name):
        return sha256_file(session / name)

    from kinlog.stages.clean import CleanParams
    from kinlog.stages.fuse import FuseParams

    assert prov("clean.initial.mcap").stage == "clean"
    assert canonical_json(prov("clean.initial.mcap").params) == params_json(CleanParams.passthrough())
    assert recorded("clean.initial.mcap") == [("raw.mcap", h("raw.mcap"))]
    assert prov("aligned.initial.mcap").stage == "align"
    assert recorded("aligned.initial.mcap") == [("clean.initial.mcap", h("clean.initial.mcap")),
                                                ("aligned.mcap", h("aligned.mcap"))]
    for name, method, aligned in (("fused.awf.mcap", "awf-paper", "aligned.initial.mcap"),
                                  ("fused.ro-af.mcap", "average", "aligned.mcap"),
                                  ("fused.ro-awf.mcap", "awf-paper", "aligned.mcap")):
        p = prov(name)
        assert p.stage == "fuse" and p.params["method"] == method, name
        assert recorded(name) == [(aligned, h(aligned))]
        assert read_fused(session / name)[1] == method
    paper = dataclasses.replace(FuseParams.paper(), foxglove=False)
    assert canonical_json(prov("fused.awf.mcap").params) == params_json(paper)
    assert not any(t.startswith("/foxglove") for t in Recording(session / "fused.awf.mcap").channels)


def test_baseline_files_hold_what_the_stages_compute(session):
    """fused.ro-af.mcap is the plain average of the aligned sensors' valid joints (computed here
    by hand), and the AWF chain keeps the session's own calibrations (transforms and clocks)."""
    from kinlog.io import read_calibrations

    aligned = read_skeletons(session / "aligned.mcap", "aligned")
    pos = np.stack([np.where(sk.valid[..., None], sk.positions, np.nan) for sk in aligned.values()])
    n = np.isfinite(pos[..., 0]).sum(axis=0)
    with np.errstate(invalid="ignore"):
        mean = np.nansum(pos, axis=0) / n[..., None]
    fused = read_fused(session / "fused.ro-af.mcap")[0]
    ok = fused.valid
    assert ok.sum() > 0.5 * ok.size and np.array_equal(ok, n > 0)
    np.testing.assert_allclose(fused.positions[ok], mean[ok], atol=1e-12)
    mine, theirs = read_calibrations(session / "aligned.initial.mcap"), read_calibrations(session / "aligned.mcap")
    assert set(mine) == set(theirs)
    for s, cal in theirs.items():
        np.testing.assert_allclose(mine[s].transform.matrix(), cal.transform.matrix(), atol=1e-12)
        assert mine[s].clock_offset_ns == cal.clock_offset_ns


def test_baselines_skipped_when_fresh_and_remade_when_stale(session):
    again = run_baselines(session)
    assert [(r.stage, r.status) for r in again] == [(n, "skipped") for n, *_ in BASELINE_STEPS]
    before = sha256_file(session / "fused.ro-awf.mcap")
    # a stale file: RO+AWF's in RO+AF's place (a kinlog output, so the writer may replace it)
    (session / "fused.ro-af.mcap").write_bytes((session / "fused.ro-awf.mcap").read_bytes())
    third = run_baselines(session)
    assert {r.stage: r.status for r in third} == {**{n: "skipped" for n, *_ in BASELINE_STEPS}, "fuse.ro-af": "ran"}
    assert next(r.reason for r in third if r.stage == "fuse.ro-af") == "parameters changed"
    assert read_fused(session / "fused.ro-af.mcap")[1] == "average"
    assert sha256_file(session / "fused.ro-awf.mcap") == before  # nothing else rewritten


def test_a_pipeline_without_report_makes_no_baselines(tmp_path):
    pl = load_pipeline(REPO / "pipelines" / "paper.toml")
    pl = dataclasses.replace(pl, report=ReportOptions(enabled=False))
    sdir = make_session(tmp_path / "s", seed=4)
    run = run_session(pl, sdir, tasks=TASKS)
    assert run.ran == ["clean", "align", "fuse"]
    assert not any((sdir / f).exists() for f in ("clean.initial.mcap", "fused.awf.mcap", "report.json"))
