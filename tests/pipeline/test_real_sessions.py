"""The real stages end to end: incremental runs, and batch on local processes vs a Dask cluster."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import pytest

from kinlog.pipeline import load_pipeline, run_batch, run_session
from kinlog.pipeline.steps import build_steps
from tests.pipeline.sessions import simulated_session

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow
SEEDS = (11, 12)  # 20 s sessions; the aligner needs enough gait for a clear clock peak


def _pipeline(name: str = "default"):
    pl = load_pipeline(REPO / "pipelines" / f"{name}.toml")
    return dataclasses.replace(pl, report=dataclasses.replace(pl.report, figures=False))


@pytest.fixture(scope="module")
def raw_archive(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("raw-archive")
    for i, seed in enumerate(SEEDS):
        simulated_session(root / f"subject{i + 1}", seed)
    (root / "subject3").mkdir()
    (root / "subject3" / "raw.mcap").write_bytes(b"this is not an MCAP file")
    return root


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _close(a, b, path: str = "") -> None:
    """Equal JSON values, floats to 1e-9 relative (BLAS threads may differ between executors)."""
    if isinstance(a, float) or isinstance(b, float):
        assert isinstance(a, (int, float)) and isinstance(b, (int, float)), path
        assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12), f"{path}: {a} != {b}"
    elif isinstance(a, dict):
        assert set(a) == set(b), f"{path}: keys {sorted(set(a) ^ set(b))}"
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]")
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def test_incremental_rerun_with_the_real_stages(raw_archive: Path, tmp_path: Path) -> None:
    s = _copy(raw_archive / "subject1", tmp_path / "s")
    pl = _pipeline()
    first = run_session(pl, s, rrd=False)
    assert first.ran == [st.name for st in build_steps(pl)]
    rep = json.loads((s / "report.json").read_text())
    assert {"RO+AF", "RO+AWF", "kinlog"} <= set(rep["methods"])
    again = run_session(pl, s, rrd=False)
    assert again.ran == [] and again.step("fuse").reason == "inputs and parameters unchanged"
    # the paper pipeline shares nothing with the default's parameters: every stage reruns
    paper = run_session(_pipeline("paper"), s, rrd=False)
    # ... but the passthrough clean of the initial data, which is the same in both
    assert paper.ran == [st.name for st in build_steps(_pipeline("paper")) if st.name != "clean.initial"]
    assert paper.step("clean").reason == "parameters changed"


def test_batch_local_processes_and_dask_cluster_agree(raw_archive: Path, tmp_path: Path) -> None:
    import dask.distributed as distributed  # the cluster extra, which make installs
    pl = _pipeline()
    a = _copy(raw_archive, tmp_path / "local")
    b = _copy(raw_archive, tmp_path / "dask")
    local = run_batch(pl, a, workers=2, rrd=False)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None, silence_logs=40) as cluster:
        dask = run_batch(pl, b, scheduler=cluster.scheduler_address, rrd=False)
    assert local.failed == dask.failed == ["subject3"]
    err = {r["name"]: r["error"] for r in dask.sessions}["subject3"]
    assert err.startswith("InputError: ") and "not an MCAP file" in err
    da = json.loads((a / "summary.json").read_text())
    db = json.loads((b / "summary.json").read_text())
    assert db["timing"]["executor"].startswith("dask:")
    da.pop("timing"), db.pop("timing")
    _close(da, db)
    # the comparison is there for every metric and names the paper's methods
    methods = da["methods"]
    assert {"median_bone_length_std_m", "joint_rmse_m", "loo_rmse_m"} <= set(methods)
    assert methods["joint_rmse_m"]["kinlog"]["n"] == 2
    assert sum(m["wins"] for m in methods["joint_rmse_m"].values()) >= 2
