"""run_session: every stage runs once, re-runs skip what is up to date, --force redoes it."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from kinlog.errors import InputError, OutputError, StageError
from kinlog.io import Recording
from kinlog.pipeline.config import Pipeline
from kinlog.pipeline.runner import run_session
from tests.pipeline.fakes import TASKS, FakeParams, make_session

STEPS = ["clean", "align", "fuse", "report"]


def _pipeline(**fuse: object) -> Pipeline:
    return Pipeline(name="fake", clean=FakeParams(), align=FakeParams(k=2), fuse=FakeParams(**fuse))


def _status(run) -> dict[str, str]:
    return {s.stage: s.status for s in run.stages}


def test_first_run_then_everything_skipped_then_force(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s1", seed=1)
    events: list[tuple[str, str]] = []
    run = run_session(_pipeline(), sdir, tasks=TASKS, progress=lambda st, ev, d: events.append((st, ev)))
    assert _status(run) == dict.fromkeys(STEPS, "ran")
    assert [s.stage for s in run.stages] == STEPS
    assert events == [(s, e) for s in STEPS for e in ("start", "ran")]
    for name in ("clean.mcap", "aligned.mcap", "fused.mcap", "report.json", "clean.rrd", "run.json"):
        assert (sdir / name).exists(), name
    assert run.session_id == Recording(sdir / "raw.mcap").provenance.session_id
    assert run.report_json == str(sdir / "report.json")

    again = run_session(_pipeline(), sdir, tasks=TASKS)
    assert _status(again) == dict.fromkeys(STEPS, "skipped")
    assert {s.reason for s in again.stages[:3]} == {"inputs and parameters unchanged"}
    assert again.stages[3].reason == "inputs and options unchanged"

    forced = run_session(_pipeline(), sdir, tasks=TASKS, force=True)
    assert _status(forced) == dict.fromkeys(STEPS, "ran")
    assert {s.reason for s in forced.stages} == {"forced"}
    record = json.loads((sdir / "run.json").read_text())
    assert record["pipeline"] == "fake" and record["last_run"]["stages"][0]["status"] == "ran"


def test_changed_parameters_rerun_that_stage_and_what_depends_on_it(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=2)
    run_session(_pipeline(), sdir, tasks=TASKS)
    pl = _pipeline()
    pl = dataclasses.replace(pl, align=FakeParams(k=3))
    run = run_session(pl, sdir, tasks=TASKS)
    assert _status(run) == {"clean": "skipped", "align": "ran", "fuse": "ran", "report": "ran"}
    assert run.step("align").reason == "parameters changed"
    assert run.step("fuse").reason == "aligned.mcap changed"  # new bytes upstream, same params
    # a nested parameter counts too
    pl2 = dataclasses.replace(pl, fuse=FakeParams(inner=dataclasses.replace(FakeParams().inner, on=False)))
    run = run_session(pl2, sdir, tasks=TASKS)
    assert _status(run) == {"clean": "skipped", "align": "skipped", "fuse": "ran", "report": "ran"}


def test_changed_input_bytes_rerun(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=3)
    run_session(_pipeline(), sdir, tasks=TASKS)
    # a different raw recording under the same name (an archive re-imported)
    other = make_session(tmp_path / "other", seed=4)
    (sdir / "raw.mcap").unlink()
    shutil.copy(other / "raw.mcap", sdir / "raw.mcap")
    run = run_session(_pipeline(), sdir, tasks=TASKS)
    assert run.step("clean").status == "ran" and run.step("clean").reason == "raw.mcap changed"


def test_missing_rrd_or_report_reruns_only_that_step(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=5)
    run_session(_pipeline(), sdir, tasks=TASKS)
    (sdir / "aligned.rrd").unlink()
    run = run_session(_pipeline(), sdir, tasks=TASKS)
    assert run.step("align").status == "ran" and run.step("align").reason == "no aligned.rrd"
    run_session(_pipeline(), sdir, tasks=TASKS)
    (sdir / "report.json").unlink()
    run = run_session(_pipeline(), sdir, tasks=TASKS)
    assert _status(run) == {"clean": "skipped", "align": "skipped", "fuse": "skipped", "report": "ran"}
    # without rerun logs nothing needs redoing: the .rrd files are extra
    run = run_session(_pipeline(), sdir, tasks=TASKS, rrd=False)
    assert set(_status(run).values()) == {"skipped"}


def test_unreadable_output_is_not_skipped_and_not_clobbered(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=6)
    run_session(_pipeline(), sdir, tasks=TASKS)
    (sdir / "fused.mcap").write_bytes(b"not an mcap")
    reasons = []
    # kinlog.io will not overwrite a file it cannot identify: the run stops with OutputError
    with pytest.raises(OutputError, match="fused.mcap"):
        run_session(_pipeline(), sdir, tasks=TASKS, progress=lambda st, ev, d: reasons.append((st, ev, d)))
    assert reasons[-1][:2] == ("fuse", "start") and "unreadable" in reasons[-1][2]
    assert (sdir / "fused.mcap").read_bytes() == b"not an mcap"


def test_bad_session_folders(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        run_session(_pipeline(), tmp_path / "absent", tasks=TASKS)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no raw.mcap"):
        run_session(_pipeline(), tmp_path / "empty", tasks=TASKS)
    sdir = make_session(tmp_path / "bad", seed=7)
    (sdir / "FAIL").touch()
    with pytest.raises(StageError):
        run_session(_pipeline(), sdir, tasks=TASKS)
    assert not (sdir / "clean.mcap").exists()


@dataclasses.dataclass(frozen=True)
class _CrossView:
    enabled: bool = True


@dataclasses.dataclass(frozen=True)
class _CleanWithCrossView(FakeParams):
    cross_view: _CrossView = dataclasses.field(default_factory=_CrossView)


def test_cross_view_clean_is_two_passes_then_skipped(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=7)
    pl = dataclasses.replace(_pipeline(), clean=_CleanWithCrossView())
    run = run_session(pl, sdir, tasks=TASKS)
    two_pass = ["clean.pass1", "align.pass1", *STEPS]  # three ordinary steps (issue 13)
    assert [s.stage for s in run.stages] == two_pass and _status(run) == dict.fromkeys(two_pass, "ran")
    names = [i["name"] for i in Recording(sdir / "clean.mcap").provenance.inputs]
    assert names == ["raw.mcap", "aligned.pass1.mcap"]
    assert Recording(sdir / "aligned.pass1.mcap").provenance.inputs[0]["name"] == "clean.pass1.mcap"
    again = run_session(pl, sdir, tasks=TASKS)
    assert _status(again) == dict.fromkeys(two_pass, "skipped")
    # a changed first pass (its align) re-makes the cross-view clean and everything after it
    pl2 = dataclasses.replace(pl, align=FakeParams(k=5))
    third = run_session(pl2, sdir, tasks=TASKS)
    assert _status(third) == {**dict.fromkeys(two_pass, "ran"), "clean.pass1": "skipped"}
    assert third.step("clean").reason == "aligned.pass1.mcap changed"
