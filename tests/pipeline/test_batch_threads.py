"""Batch workers cap their BLAS/OpenMP thread pools at their share of the CPUs (issue 18), and
leave a limit the user set alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from kinlog.pipeline.batch import THREAD_ENV, run_batch, threads_per_worker
from kinlog.pipeline.config import Pipeline
from tests.pipeline.fakes import TASKS, FakeParams, make_session

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

REPO = Path(__file__).resolve().parents[2]

PROBE = """
import json, os, sys
import numpy  # loads OpenBLAS with its default pool, as a worker does while unpickling its job
from threadpoolctl import threadpool_info
from kinlog.pipeline.batch import THREAD_ENV, limit_threads
before = [p["num_threads"] for p in threadpool_info()]
changed = limit_threads(int(sys.argv[1]))
print(json.dumps({"changed": changed, "before": before, "after": [p["num_threads"] for p in threadpool_info()],
                  "env": {v: os.environ.get(v) for v in THREAD_ENV}}))
"""


def _probe(n: int, **env: str) -> dict:
    base = {k: v for k, v in os.environ.items() if k not in THREAD_ENV}
    res = subprocess.run([sys.executable, "-c", PROBE, str(n)], capture_output=True, text=True, check=True,
                         cwd=REPO, env={**base, **env})
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_threads_per_worker_shares_the_cpus() -> None:
    assert threads_per_worker(2, cpus=2) == 1
    assert threads_per_worker(2, cpus=8) == 4
    assert threads_per_worker(3, cpus=8) == 2
    assert threads_per_worker(4, cpus=2) == 1  # never 0
    assert threads_per_worker(1, cpus=6) == 6


def test_limit_threads_resizes_loaded_pools_and_sets_the_environment() -> None:
    out = _probe(1)
    assert out["changed"] is True
    assert out["after"] and all(n == 1 for n in out["after"])
    assert out["env"] == {v: "1" for v in THREAD_ENV}
    if (os.cpu_count() or 1) > 1:  # the probe can fail: the default pool was larger
        assert max(out["before"]) > 1


def test_limit_threads_leaves_a_user_limit_alone() -> None:
    out = _probe(1, OPENBLAS_NUM_THREADS="2")
    assert out["changed"] is False
    assert out["after"] == out["before"]
    assert out["env"]["OPENBLAS_NUM_THREADS"] == "2"
    assert out["env"]["OMP_NUM_THREADS"] is None


def record_threads(inp: Path, out: Path, params: object, **kw: object) -> dict:
    """The fake clean task, plus what its worker's thread pools and environment are."""
    from threadpoolctl import threadpool_info

    info = {"pools": [p["num_threads"] for p in threadpool_info()],
            "env": {v: os.environ.get(v) for v in THREAD_ENV}}
    (Path(out).parent / "threads.json").write_text(json.dumps(info))
    return TASKS["clean"](inp, out, params, **kw)


def test_two_workers_run_with_their_share_of_the_cpus(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for var in THREAD_ENV:  # the workers inherit this environment (Dask's nanny sets some of these)
        monkeypatch.delenv(var, raising=False)
    for i in range(2):
        make_session(tmp_path / f"s{i + 1}", seed=300 + i)
    pipeline = Pipeline(name="fake", clean=FakeParams(), align=FakeParams(), fuse=FakeParams())
    summary = run_batch(pipeline, tmp_path, workers=2, rrd=False, tasks={**TASKS, "clean": record_threads})
    assert summary.ok and summary.executor == "processes:2"
    want = threads_per_worker(2)
    for i in range(2):
        info = json.loads((tmp_path / f"s{i + 1}" / "threads.json").read_text())
        assert info["env"] == {v: str(want) for v in THREAD_ENV}
        assert info["pools"] and all(n == want for n in info["pools"])
    assert all(isinstance(r["cpu_seconds"], float) and r["cpu_seconds"] >= 0 for r in summary.sessions)
    assert len({r["worker"] for r in summary.sessions} - {os.getpid()}) >= 1  # ran in workers, not here
