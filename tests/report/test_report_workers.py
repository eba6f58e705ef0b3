"""The chunked report's chunks measured in two worker processes (kinlog.report.chunked_parts)
against today's one-process loop: the same report.json, decimated series and weight lines, bit
for bit (every statistic combines once per chunk, in chunk order, in both).

A 30 s simulated 5-sensor session through the default pipeline, reported with chunk_s = 8
(4 chunks); and the case a worker cannot know: a file that fails in one chunk is not read in
the later ones (the parent measures again a chunk a worker read without knowing).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kinlog.errors import KinlogError, ParameterError
from kinlog.report import build_report, chunked_parts
from kinlog.report import chunked as chunked_mod
from kinlog.report.workers import WORKERS_ENV, ordered_map, report_workers

CHUNK_S = 8.0


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from kinlog.adapters.simulate.config import SimConfig
    from kinlog.pipeline.config import ReportOptions, default_pipeline
    from kinlog.pipeline.runner import run_baselines, run_session
    from kinlog.tasks.simulate import run_simulate

    sdir = tmp_path_factory.mktemp("workers") / "s"
    sdir.mkdir()
    run_simulate(SimConfig(duration_s=30.0, seed=5), sdir / "raw.mcap")
    pl = default_pipeline()
    pl = type(pl)(pl.name, pl.clean, pl.align, pl.fuse, ReportOptions(enabled=False))
    run_session(pl, sdir, rrd=False)
    run_baselines(sdir)
    return sdir


def _same(a: Any, b: Any) -> None:
    """Two reports equal bit for bit: report.json's text, every decimated series, the weight lines."""
    assert json.dumps(a.data, sort_keys=True) == json.dumps(b.data, sort_keys=True)
    assert list(a.series) == list(b.series)
    for k, s in a.series.items():
        for f in ("t_ns", "knee_left_deg", "knee_right_deg", "step_width_m", "knee_flexion_left_deg",
                  "knee_flexion_right_deg"):
            assert np.array_equal(getattr(s, f), getattr(b.series[k], f), equal_nan=True), (k, f)
        assert list(s.bone_lengths_m) == list(b.series[k].bone_lengths_m)
        for bone, v in s.bone_lengths_m.items():
            assert np.array_equal(v, b.series[k].bone_lengths_m[bone], equal_nan=True), (k, bone)
    assert "weight_lines" in a.extra and "weight_lines" in b.extra
    wa, wb = a.extra["weight_lines"], b.extra["weight_lines"]
    assert wa[1] == wb[1]
    for x, y in zip((wa[0], wa[2], wa[3]), (wb[0], wb[2], wb[3]), strict=True):
        assert np.array_equal(x, y, equal_nan=True)


def test_two_workers_give_the_one_worker_report(session: Path) -> None:
    assert len(chunked_mod.plan(session, CHUNK_S)) == 4
    one = build_report(session, chunk_s=CHUNK_S, workers=1)
    two = build_report(session, chunk_s=CHUNK_S, workers=2)
    assert len(one.data["methods"]["kinlog"]["loo_per_sensor_m"]) == 5
    assert one.data["methods"]["kinlog"]["joint_rmse_m"] < 0.1  # a real report: the fusion near the truth (m)
    _same(one, two)


def _fresh_workers(fn: Any, n: int, workers: int) -> Any:
    """``ordered_map`` as if every chunk went to a new worker forked before any chunk was read."""
    forked = copy.deepcopy(fn)  # the parent's reader as it is before the first chunk
    for i in range(n):
        yield copy.deepcopy(forked)(i)


def _weights_fail_in(monkeypatch: pytest.MonkeyPatch, bad: tuple[int, int]) -> None:
    real = chunked_mod.read_weights

    def failing(path: Any, *, window: tuple[int, int]) -> Any:
        if window == bad:
            raise KinlogError("bad chunk in the weights")
        return real(path, window=window)

    monkeypatch.setattr(chunked_mod, "read_weights", failing)


def test_a_file_broken_in_one_chunk_is_not_read_in_the_next(session: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    chunks = chunked_mod.plan(session, CHUNK_S)
    _weights_fail_in(monkeypatch, chunks[1].window)  # fails in chunk 1 only: a fresh worker reads it in 2 and 3
    one = build_report(session, chunk_s=CHUNK_S, workers=1)
    assert sum("bad chunk" in m for m in one.data["missing"]) == 1
    again: list[int] = []
    real_part = chunked_parts.measure_part

    def spy(reader: Any, chunk: Any, *args: Any, **kwargs: Any) -> Any:
        again.append(chunk.index)
        return real_part(reader, chunk, *args, **kwargs)

    monkeypatch.setattr(chunked_parts, "ordered_map", _fresh_workers)
    fresh = build_report(session, chunk_s=CHUNK_S, workers=2)
    _same(one, fresh)
    monkeypatch.setattr(chunked_parts, "measure_part", spy)
    build_report(session, chunk_s=CHUNK_S, workers=2)
    assert again == [0, 1, 2, 2, 3, 3]  # chunks 2 and 3 measured again in the parent, knowing of the failure
    monkeypatch.setattr(chunked_parts, "ordered_map", ordered_map)
    _same(one, build_report(session, chunk_s=CHUNK_S, workers=2))  # real forked workers


def test_ordered_map_keeps_the_order_in_processes() -> None:
    assert list(ordered_map(lambda i: (i * i, __import__("os").getpid()), 1, 2))[0][0] == 0
    got = list(ordered_map(lambda i: (i * i, __import__("os").getpid()), 6, 2))
    assert [v for v, _ in got] == [0, 1, 4, 9, 16, 25]
    assert __import__("os").getpid() not in {p for _, p in got}  # computed in the workers


def test_report_workers_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(WORKERS_ENV, raising=False)
    assert report_workers(3) == 3
    assert report_workers() == min(2, __import__("os").cpu_count() or 1)
    monkeypatch.setenv(WORKERS_ENV, "1")
    assert report_workers() == 1
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(WORKERS_ENV, bad)
        with pytest.raises(ParameterError, match=WORKERS_ENV):
            report_workers()
    with pytest.raises(ParameterError, match="workers"):
        report_workers(0)
