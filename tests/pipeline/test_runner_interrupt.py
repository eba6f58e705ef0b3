"""The interrupt race, made deterministic: a signal between a step's atomic rename of its output
and the runner reporting the step finished must not make the exit line call a complete file
"not finished" (tests/cli/test_interrupt.py::test_run_interrupted_during_align failed so about
once in 10 runs under load). The signal is injected at the exact point: the Interrupted that the
CLI's handler raises is raised right after ``os.replace`` put ``aligned.mcap`` in place, or right
after the align task returned (the sequential walk, ``--jobs 1``); with ``--jobs 2``, right after
the worker that ran align ended, before the runner reported it."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from kinlog.cli.interrupt import Interrupted
from tests.pipeline.cli import run_main
from tests.pipeline.sessions import copy_raw, simulated_session

pytestmark = pytest.mark.slow  # a real clean and align

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "pipelines" / "paper.toml"


@pytest.fixture(scope="module")
def session_template(tmp_path_factory) -> Path:
    return simulated_session(tmp_path_factory.mktemp("race") / "S", seed=31, seconds=8.0)


def _line(err: str) -> tuple[list[str], list[str]]:
    lines = [ln for ln in err.splitlines() if ln.startswith("error: interrupted by SIGINT")]
    assert len(lines) == 1, err
    finished = lines[0].split("finished ", 1)[1].split(";")[0].split(", ")
    pending = lines[0].split("not finished ", 1)[1].split(" (")[0].split(", ")
    return finished, pending


def _check(s: Path, finished: list[str], pending: list[str]) -> None:
    assert "clean" in finished and "align" in finished, (finished, pending)
    assert "align" not in pending and "fuse" in pending and "report" in pending
    assert (s / "aligned.mcap").exists() and not (s / "fused.mcap").exists()
    assert sorted(p.name for p in s.glob(".*.tmp-*")) == []


def test_signal_right_after_the_outputs_rename(session_template, tmp_path, monkeypatch, capsys) -> None:
    s = copy_raw(session_template, tmp_path / "S")
    real_replace = os.replace
    hit = []

    def replace_then_signal(src, dst, *args, **kwargs):
        real_replace(src, dst, *args, **kwargs)
        if Path(dst).name == "aligned.mcap":
            hit.append(dst)
            raise Interrupted(signal.SIGINT)  # what the handler raises at the next bytecode

    monkeypatch.setattr(os, "replace", replace_then_signal)
    code, _out, err = run_main(monkeypatch, capsys, "run", str(PAPER), str(s), "--no-rrd", "--jobs", "1")
    assert hit and code == 130
    _check(s, *_line(err))


def test_signal_after_the_task_returned(session_template, tmp_path, monkeypatch, capsys) -> None:
    from kinlog.pipeline import runner

    s = copy_raw(session_template, tmp_path / "S")
    real_align = runner.align_task

    def align_then_signal(*args, **kwargs):
        real_align(*args, **kwargs)
        raise Interrupted(signal.SIGINT)

    monkeypatch.setattr(runner, "align_task", align_then_signal)
    code, _out, err = run_main(monkeypatch, capsys, "run", str(PAPER), str(s), "--no-rrd", "--jobs", "1")
    assert code == 130
    _check(s, *_line(err))


def test_signal_before_the_rename_leaves_the_step_unfinished(session_template, tmp_path, monkeypatch,
                                                            capsys) -> None:
    s = copy_raw(session_template, tmp_path / "S")
    real_replace = os.replace

    def signal_instead(src, dst, *args, **kwargs):
        if Path(dst).name == "aligned.mcap":
            raise Interrupted(signal.SIGINT)
        real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", signal_instead)
    code, _out, err = run_main(monkeypatch, capsys, "run", str(PAPER), str(s), "--no-rrd", "--jobs", "1")
    finished, pending = _line(err)
    assert code == 130 and "clean" in finished and "align" in pending
    assert not (s / "aligned.mcap").exists() and (s / "clean.mcap").exists()
    assert sorted(p.name for p in s.glob(".*.tmp-*")) == []


def test_signal_after_a_workers_files_are_in_place(session_template, tmp_path, monkeypatch, capsys) -> None:
    """--jobs 2: the worker that ran align has ended (aligned.mcap renamed into place, its result
    read) when the runner is interrupted, before it reports align finished."""
    from kinlog.pipeline import runner

    s = copy_raw(session_template, tmp_path / "S")
    real_finish = runner._Walk.finish

    def signal_before_reporting(self, step, *args, **kwargs):
        if step.name == "align":
            raise Interrupted(signal.SIGINT)
        return real_finish(self, step, *args, **kwargs)

    monkeypatch.setattr(runner._Walk, "finish", signal_before_reporting)
    code, _out, err = run_main(monkeypatch, capsys, "run", str(PAPER), str(s), "--no-rrd", "--jobs", "2")
    assert code == 130
    _check(s, *_line(err))
