"""``run_steps(..., jobs=2)`` (kinlog.pipeline.parallel): the steps' dependencies, steps really
running at once in worker processes, the same statuses, order and files as ``jobs=1``, the
series handed from one worker to the next, errors, and a worker that dies.

The fake tasks (tests/pipeline/fakes.py) get the paper's baselines here: a clean class with
``passthrough()`` and a fuse class with ``method``, so the steps are the default pipeline's
(two-pass clean aside)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from kinlog.errors import KinlogError, OutputError, StageError
from kinlog.params import Params
from kinlog.pipeline.config import Pipeline
from kinlog.pipeline.parallel import default_jobs, dependencies, heights
from kinlog.pipeline.runner import run_session
from kinlog.pipeline.steps import Step, build_steps
from tests.pipeline import fakes
from tests.pipeline.fakes import FakeParams, make_session

STEPS = ["clean", "align", "fuse", "clean.initial", "align.initial", "fuse.awf", "fuse.ro-af", "fuse.ro-awf",
         "report"]


@dataclass(frozen=True)
class PassCleanParams(FakeParams):
    @classmethod
    def passthrough(cls) -> PassCleanParams:
        return cls(mode="b")


@dataclass(frozen=True)
class FakeFuseParams(Params):
    method: str = "awf"


def _pipeline(**fuse: object) -> Pipeline:
    return Pipeline(name="fake", clean=PassCleanParams(), align=FakeParams(k=2), fuse=FakeFuseParams(**fuse))


# --- the fake tasks: each records its process; markers in the session folder steer them ----------


def _marker(inp: Path, name: str) -> bool:
    return (Path(inp).parent / name).exists()


def _rendezvous(inp: Path, mine: str, other: str) -> bool:
    """Say this step started, and wait (at most the seconds the RENDEZVOUS file says) for the
    other one to say so too: True when both ran at the same time."""
    folder = Path(inp).parent
    (folder / f"{mine}.started").touch()
    patience = float((folder / "RENDEZVOUS").read_text())
    t0 = time.monotonic()
    while not (folder / f"{other}.started").exists():
        if time.monotonic() - t0 > patience:
            return False
        time.sleep(0.01)
    return True


def clean(inp, out, params, *, rrd_path=None, pipeline="", cross_view_path=None):
    met = None
    if _marker(inp, "RENDEZVOUS"):
        met = _rendezvous(inp, Path(out).stem, "clean.initial" if Path(out).name == "clean.mcap" else "clean")
    summary = fakes.fake_clean(inp, out, params, rrd_path=rrd_path, pipeline=pipeline, cross_view_path=cross_view_path)
    return {**summary, "pid": os.getpid(), "met": met}


def align(inp, out, params, *, rrd_path=None, pipeline=""):
    if _marker(inp, "FAIL_ALIGN"):
        raise StageError(f"{inp}: fake align refuses this session")
    return {**fakes.fake_align(inp, out, params, rrd_path=rrd_path, pipeline=pipeline), "pid": os.getpid()}


def realign(inp, out, params, *, calibrations_path, rrd_path=None, pipeline=""):
    summary = fakes.fake_realign(inp, out, params, calibrations_path=calibrations_path, rrd_path=rrd_path,
                                 pipeline=pipeline)
    return {**summary, "pid": os.getpid()}


def fuse(inp, out, params, *, rrd_path=None, pipeline=""):
    """Also counts the decoded-series cache's entries of its input (the series align handed on)."""
    from kinlog.io.cache import CACHE
    from kinlog.io.peek import file_key

    if _marker(inp, "KILL_FUSE") and Path(out).name == "fused.mcap":
        os.kill(os.getpid(), signal.SIGKILL)
    key = file_key(inp)
    cached = sum(1 for (k, _), _ in CACHE.entries() if k == key)
    return {**fakes.fake_fuse(inp, out, params, rrd_path=rrd_path, pipeline=pipeline), "pid": os.getpid(),
            "cached_input_series": cached}


def locked_report(session_dir, options, *, rrd=True, pipeline=""):
    """The fake report, after trying to take the session's lock itself (it must be refused)."""
    from kinlog.pipeline.lock import session_lock

    try:
        with session_lock(session_dir):
            refused = False
    except OutputError:
        refused = True
    return {**fakes.fake_report(session_dir, options, rrd=rrd, pipeline=pipeline), "lock_refused": refused,
            "pid": os.getpid()}


TASKS = {"clean": clean, "align": align, "realign": realign, "fuse": fuse, "report": locked_report}


def _run(sdir: Path, jobs: int, **kw: object):
    events: list[tuple[str, str]] = []
    run = run_session(_pipeline(), sdir, tasks=TASKS, jobs=jobs, progress=lambda s, e, d: events.append((s, e)),
                      **kw)
    return run, events


def _files(sdir: Path) -> dict[str, bytes]:
    """The session's files by name (not run.json, whose timings differ, nor the lock and markers)."""
    skip = {"run.json", ".kinlog.lock", "RENDEZVOUS"}
    return {p.name: p.read_bytes() for p in sorted(sdir.iterdir())
            if p.is_file() and p.name not in skip and not p.name.endswith(".started")}


def _two_sessions(tmp_path: Path, seed: int) -> tuple[Path, Path]:
    """Two session folders of the same name holding the same raw.mcap (outputs name the folder)."""
    from tests.pipeline.sessions import copy_raw

    one = make_session(tmp_path / "a" / "S", seed=seed)
    return one, copy_raw(one, tmp_path / "b" / "S")


# --- the dependencies ----------------------------------------------------------------------


def test_dependencies_of_the_default_steps() -> None:
    steps = build_steps(_pipeline())
    names = [s.name for s in steps]
    assert names == STEPS
    deps = {names[j]: {names[i] for i in d} for j, d in enumerate(dependencies(steps))}
    assert deps == {
        "clean": set(), "align": {"clean"}, "fuse": {"align"},
        "clean.initial": set(),  # the baselines' clean reads raw.mcap only: beside the main chain
        "align.initial": {"clean.initial", "align"},  # its calibrations are aligned.mcap's
        "fuse.awf": {"align.initial"}, "fuse.ro-af": {"align"}, "fuse.ro-awf": {"align"},
        "report": set(STEPS[:-1]),  # no provenance: stale whenever a step before it ran
    }
    h = dict(zip(names, heights(dependencies(steps)), strict=True))
    assert h == {"clean": 4, "align": 3, "fuse": 1, "clean.initial": 3, "align.initial": 2, "fuse.awf": 1,
                 "fuse.ro-af": 1, "fuse.ro-awf": 1, "report": 0}


def test_a_step_that_rewrites_an_earlier_steps_input_waits_for_it() -> None:
    p = FakeParams()
    steps = [Step("a", "clean", ("raw.mcap", "x.mcap"), "a.mcap", p), Step("b", "clean", ("raw.mcap",), "x.mcap", p),
             Step("c", "clean", ("raw.mcap",), "a.mcap", p), Step("d", "clean", ("raw.mcap",), "d.mcap", p,
                                                                   paths=(("cross_view_path", "c.mcap"),))]
    assert dependencies(steps) == [frozenset(), frozenset({0}), frozenset({0}), frozenset()]
    steps.append(Step("e", "clean", ("d.mcap",), "e.mcap", p, paths=(("cross_view_path", "a.mcap"),)))
    assert dependencies(steps)[4] == frozenset({0, 2, 3})  # both writers of a.mcap, and d's


# --- runs ----------------------------------------------------------------------------------


def test_two_steps_run_at_once_in_workers_and_the_files_equal_one_job(tmp_path: Path) -> None:
    one, two = _two_sessions(tmp_path, seed=3)
    (one / "RENDEZVOUS").write_text("0.5")  # one job: clean gives up on clean.initial, which comes later
    (two / "RENDEZVOUS").write_text("60")
    run1, ev1 = _run(one, jobs=1)
    run2, ev2 = _run(two, jobs=2)
    assert run1.step("clean").summary["met"] is False
    assert run2.step("clean").summary["met"] is True and run2.step("clean.initial").summary["met"] is True
    assert [s.stage for s in run2.stages] == STEPS == [s.stage for s in run1.stages]
    assert {s.status for s in run2.stages} == {"ran"}
    pids = {s.summary["pid"] for s in run2.stages}
    assert os.getpid() not in pids and len(pids) == len(STEPS)  # each step in a worker of its own
    assert {s.summary["pid"] for s in run1.stages} == {os.getpid()}
    assert run2.step("report").summary["lock_refused"] is True  # the session stays locked for the workers
    assert sorted(ev2) == sorted(ev1) and ev1 == [(s, e) for s in STEPS for e in ("start", "ran")]
    assert ev2.index(("clean.initial", "start")) < ev2.index(("clean", "ran"))
    f1, f2 = _files(one), _files(two)
    assert sorted(f1) == sorted(f2) and f1 == f2  # byte for byte, provenance included
    record = json.loads((two / "run.json").read_text())
    assert [s["stage"] for s in record["last_run"]["stages"]] == STEPS
    assert all(s["cpu_seconds"] >= 0 and s["seconds"] > 0 for s in record["last_run"]["stages"])


def test_the_series_a_worker_wrote_reach_the_next_worker(tmp_path: Path) -> None:
    fuses = ("fuse", "fuse.ro-af", "fuse.ro-awf", "fuse.awf")  # aligned.mcap's series (align's), align.initial's
    counts = {}
    for j, sdir in zip((1, 2), _two_sessions(tmp_path, seed=4), strict=True):
        run = _run(sdir, jobs=j)[0]
        counts[j] = {n: run.step(n).summary["cached_input_series"] for n in fuses}
    assert all(c >= 1 for c in counts[2].values()) and counts[2] == counts[1]


def test_skipping_and_reruns_as_with_one_job(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=5)
    _run(sdir, jobs=2)
    again, events = _run(sdir, jobs=2)
    assert {s.status for s in again.stages} == {"skipped"} and [s.stage for s in again.stages] == STEPS
    assert {e for _, e in events} == {"skipped"}
    pl = dataclasses.replace(_pipeline(), align=FakeParams(k=3))
    third = run_session(pl, sdir, tasks=TASKS, jobs=2)
    ran = {s.stage for s in third.stages if s.status == "ran"}
    assert ran == {"align", "fuse", "align.initial", "fuse.awf", "fuse.ro-af", "fuse.ro-awf", "report"}
    assert third.step("align").reason == "parameters changed"
    assert third.step("fuse").reason == "aligned.mcap changed"


def test_a_failing_step_stops_what_comes_after_it_not_what_runs_beside_it(tmp_path: Path) -> None:
    msgs = {}
    for j in (1, 2):
        sdir = make_session(tmp_path / f"j{j}" / "S", seed=6)
        (sdir / "FAIL_ALIGN").touch()
        with pytest.raises(StageError) as err:
            _run(sdir, jobs=j)
        msgs[j] = str(err.value).replace(f"j{j}", "J")
        assert not (sdir / "aligned.mcap").exists() and not (sdir / "fused.mcap").exists()
        assert not (sdir / "report.json").exists() and not list(sdir.glob(".*.tmp-*"))
        assert (sdir / "clean.mcap").exists()
        if j == 2:  # ran beside the main chain before align failed
            assert (sdir / "clean.initial.mcap").exists()
    assert msgs[1] == msgs[2] and "fake align refuses" in msgs[2]


def test_a_bug_in_a_worker_comes_back_with_its_traceback(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=7)
    (sdir / "BUG").touch()  # the fake clean raises RuntimeError("fake bug")
    with pytest.raises(RuntimeError, match="fake bug") as err:
        _run(sdir, jobs=2)
    notes = "\n".join(getattr(err.value, "__notes__", []))
    assert "in the worker process that ran the step" in notes and "fakes.py" in notes


def test_a_worker_that_dies_is_an_error_naming_the_step(tmp_path: Path) -> None:
    sdir = make_session(tmp_path / "s", seed=8)
    (sdir / "KILL_FUSE").touch()
    with pytest.raises(KinlogError, match=r"step fuse: its worker process \(pid \d+\) was killed by SIGKILL"):
        _run(sdir, jobs=2)
    assert not (sdir / "fused.mcap").exists() and not list(sdir.glob(".*.tmp-*"))
    assert (sdir / "aligned.mcap").exists()
    (sdir / "KILL_FUSE").unlink()
    run, _ = _run(sdir, jobs=2)  # the next run redoes what is missing only
    assert {s.stage for s in run.stages if s.status == "ran"} >= {"fuse", "report"}
    assert run.step("clean").status == "skipped" and run.step("align").status == "skipped"


def test_jobs_below_one_is_a_parameter_error(tmp_path: Path) -> None:
    from kinlog.errors import ParameterError

    sdir = make_session(tmp_path / "s", seed=9)
    with pytest.raises(ParameterError, match="jobs must be >= 1"):
        run_session(_pipeline(), sdir, tasks=TASKS, jobs=0)
    assert sorted(p.name for p in sdir.iterdir()) == ["raw.mcap"]


def test_default_jobs_is_one_inside_a_pool_worker() -> None:
    import multiprocessing

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert default_jobs() == min(2, cpus or 1)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        assert pool.apply(default_jobs) == 1
