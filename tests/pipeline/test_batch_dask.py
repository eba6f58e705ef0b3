"""kinlog batch on a local Dask cluster gives the same summary.json as local processes."""

from __future__ import annotations

import json
from pathlib import Path

import dask.distributed as distributed  # the cluster extra, which make installs
import pytest

from kinlog.errors import KinlogError
from kinlog.pipeline.batch import run_batch
from kinlog.pipeline.config import Pipeline
from tests.pipeline.fakes import TASKS, FakeParams, make_session

pytestmark = pytest.mark.slow


def _stable(path: Path) -> dict:
    doc = json.loads(path.read_text())
    timing = doc.pop("timing")
    return doc, timing


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None, silence_logs=40) as c:
        yield c


def test_dask_matches_local_processes_with_a_failing_session(tmp_path: Path, cluster) -> None:
    pl = Pipeline(name="fake", clean=FakeParams(), align=FakeParams(), fuse=FakeParams())
    root = tmp_path / "archive"
    for i in range(3):
        make_session(root / f"s{i + 1}", seed=200 + i)
    (root / "s2" / "FAIL").touch()
    local = run_batch(pl, root, workers=2, tasks=TASKS)
    want, t_local = _stable(root / "summary.json")
    dask = run_batch(pl, root, scheduler=cluster.scheduler_address, tasks=TASKS, force=True)
    got, t_dask = _stable(root / "summary.json")
    assert got == want
    assert t_local["executor"] == "processes:2" and t_dask["executor"].startswith("dask:tcp://")
    assert dask.failed == local.failed == ["s2"]
    assert all(t_dask["sessions"][s]["ran"] == ["clean", "align", "fuse", "report"] for s in ("s1", "s3"))


def test_unreachable_scheduler_is_one_clear_error(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr("kinlog.pipeline.batch.DASK_CONNECT_TIMEOUT", "1s")
    pl = Pipeline(name="fake", clean=FakeParams(), align=FakeParams(), fuse=FakeParams())
    make_session(tmp_path / "s1", seed=1)
    with pytest.raises(KinlogError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_batch(pl, tmp_path, scheduler="tcp://127.0.0.1:9", tasks=TASKS)
