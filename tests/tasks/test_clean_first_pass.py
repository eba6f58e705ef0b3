"""The two-pass clean's second run reuses the first's per-sensor pass (kinlog.tasks.clean._FIRST_PASS):
the same output as computing it again, and only for the same raw file and parameters."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import kinlog.tasks.clean as task
from kinlog.io import read_skeletons
from kinlog.stages.clean import CleanParams
from kinlog.tasks.align import run_align
from kinlog.tasks.clean import run_clean
from tests.tasks.test_clean import _write_raw


@pytest.fixture
def two_pass(tmp_path: Path) -> Path:
    _write_raw(tmp_path / "raw.mcap", n=200)
    run_clean(tmp_path / "raw.mcap", tmp_path / "clean.pass1.mcap", CleanParams())
    run_align(tmp_path / "clean.pass1.mcap", tmp_path / "aligned.pass1.mcap")
    return tmp_path


@pytest.fixture
def calls(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """One entry per clean_session call the task makes."""
    seen: list[int] = []
    real = task.clean_session

    def counting(*a, **k):  # type: ignore[no-untyped-def]
        seen.append(1)
        return real(*a, **k)

    monkeypatch.setattr(task, "clean_session", counting)
    return seen


def _equal(a: Path, b: Path) -> None:
    x, y = read_skeletons(a, "clean"), read_skeletons(b, "clean")
    for s in x:
        for f in ("t_ns", "valid", "reason", "correction", "body_id"):
            np.testing.assert_array_equal(getattr(x[s], f), getattr(y[s], f))
        np.testing.assert_array_equal(x[s].positions, y[s].positions)


def test_second_run_reuses_the_first_pass_and_matches_a_fresh_one(two_pass: Path, calls: list[int]) -> None:
    d = two_pass
    run_clean(d / "raw.mcap", d / "first.mcap", CleanParams())  # fills the cache
    assert len(task._FIRST_PASS) == 1 and calls == [1]
    calls.clear()
    s1 = run_clean(d / "raw.mcap", d / "cached.mcap", CleanParams(), cross_view_path=d / "aligned.pass1.mcap")
    assert calls == []  # taken from the first run
    s2 = run_clean(d / "raw.mcap", d / "fresh.mcap", CleanParams(), cross_view_path=d / "aligned.pass1.mcap")
    assert calls == [1]  # the entry was used up: computed again
    _equal(d / "cached.mcap", d / "fresh.mcap")
    assert s1 == s2


def test_other_parameters_or_another_file_do_not_take_it(two_pass: Path, calls: list[int]) -> None:
    d = two_pass
    run_clean(d / "raw.mcap", d / "a.mcap", CleanParams())
    other = dataclasses.replace(CleanParams(), unusable_fraction=0.5)
    run_clean(d / "raw.mcap", d / "b.mcap", other, cross_view_path=d / "aligned.pass1.mcap")
    assert len(calls) == 2
    run_clean(d / "raw.mcap", d / "c.mcap", CleanParams())
    (d / "raw2.mcap").write_bytes((d / "raw.mcap").read_bytes())
    run_clean(d / "raw2.mcap", d / "e.mcap", CleanParams(), cross_view_path=d / "aligned.pass1.mcap")
    assert len(calls) == 4  # a copy is another file
