"""run_batch: every session, one failure does not stop the others, same summary everywhere."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from kinlog.errors import InputError
from kinlog.pipeline.batch import (
    check_claims,
    compare_methods,
    find_sessions,
    run_batch,
    session_metrics,
)
from kinlog.pipeline.config import Pipeline
from tests.pipeline.fakes import TASKS, FakeParams, fake_report, make_session


def _pipeline() -> Pipeline:
    return Pipeline(name="fake", clean=FakeParams(), align=FakeParams(), fuse=FakeParams())


def _archive(root: Path, n: int) -> Path:
    for i in range(n):
        make_session(root / f"subject{i + 1}" / "walk", seed=100 + i)
    return root


def _stable(path: Path) -> dict:
    doc = json.loads(path.read_text())
    doc.pop("timing")
    return doc


def test_find_sessions_natural_order(tmp_path: Path) -> None:
    for name in ("s10", "s2", "s1"):
        make_session(tmp_path / name, seed=1)
    (tmp_path / "notes").mkdir()
    assert [p.name for p in find_sessions(tmp_path)] == ["s1", "s2", "s10"]
    with pytest.raises(InputError, match="no session folders"):
        run_batch(_pipeline(), tmp_path / "notes", tasks=TASKS)


def test_failing_sessions_are_reported_and_the_others_complete(tmp_path: Path) -> None:
    root = _archive(tmp_path / "archive", 4)
    (root / "subject2" / "walk" / "FAIL").touch()
    (root / "subject3" / "walk" / "BUG").touch()
    seen = []
    summary = run_batch(_pipeline(), root, workers=2, tasks=TASKS, progress=lambda d, n, r: seen.append((d, n)))
    assert sorted(seen) == [(1, 4), (2, 4), (3, 4), (4, 4)]
    status = {r["name"]: r["status"] for r in summary.sessions}
    assert status == {"subject1/walk": "ok", "subject2/walk": "failed", "subject3/walk": "failed",
                      "subject4/walk": "ok"}
    errors = {r["name"]: r["error"] for r in summary.sessions}
    assert errors["subject2/walk"].startswith("StageError: ") and "refuses" in errors["subject2/walk"]
    assert errors["subject3/walk"].startswith("RuntimeError: fake bug")
    assert summary.failed == ["subject2/walk", "subject3/walk"] and not summary.ok
    assert (root / "subject4" / "walk" / "fused.mcap").exists()
    doc = json.loads((root / "summary.json").read_text())
    assert doc["n_sessions"] == 4 and doc["n_failed"] == 2
    assert doc["sessions"]["subject2/walk"]["status"] == "failed"
    # only the sessions that completed enter the comparison
    assert set(doc["methods"]["joint_rmse_m"]["kinlog"]["values"]) == {"subject1/walk", "subject4/walk"}


@pytest.mark.slow
def test_processes_and_inline_give_the_same_summary(tmp_path: Path) -> None:
    root = _archive(tmp_path / "a", 3)
    run_batch(_pipeline(), root, workers=1, tasks=TASKS)
    one = _stable(root / "summary.json")
    run_batch(_pipeline(), root, workers=2, tasks=TASKS, force=True)
    assert _stable(root / "summary.json") == one
    timing = json.loads((root / "summary.json").read_text())["timing"]
    assert timing["executor"] == "processes:2"
    # a second, incremental batch skips everything and still summarises every session
    summary = run_batch(_pipeline(), root, workers=2, tasks=TASKS)
    assert all(r["ran"] == [] for r in summary.sessions)
    assert _stable(root / "summary.json") == one


def test_metrics_and_comparison_by_hand(tmp_path: Path) -> None:
    rep = tmp_path / "report.json"
    rep.write_text(json.dumps({"methods": {"RO+AF": {
        "bone_length_std_m": {"a": 0.03, "b": 0.01, "c": None, "d": 0.02},
        "knee_angle_std_deg": {"left": 14.0, "right": 20.0}, "step_width_std_m": 0.02,
        "joint_rmse_m": None, "loo_rmse_m": 0.04, "coverage": 0.95}},
        "truth": {"outliers": {"precision": 0.9, "recall": 0.8}}}))
    m = session_metrics(rep)
    assert m["methods"]["RO+AF"] == {"median_bone_length_std_m": 0.02, "knee_angle_std_deg": 14.0,
                                     "step_width_std_m": 0.02, "joint_rmse_m": None, "loo_rmse_m": 0.04,
                                     "coverage": 0.95}
    assert m["truth"] == {"outlier_precision": 0.9, "outlier_recall": 0.8}

    def res(name: str, **vals: float) -> dict:
        return {"name": name, "status": "ok", "metrics": {"methods": {
            k: {"joint_rmse_m": v} for k, v in vals.items()}}}

    results = [res("s1", **{"RO+AF": 0.03, "RO+AWF": 0.02, "kinlog": 0.01}),
               res("s2", **{"RO+AF": 0.02, "RO+AWF": 0.03, "kinlog": 0.01}),
               res("s3", **{"RO+AF": 0.01, "RO+AWF": 0.01, "kinlog": 0.02}),
               {"name": "s4", "status": "failed", "metrics": {}}]
    cmp = compare_methods(results)["joint_rmse_m"]
    # s3, a tie shared with RO+AF
    assert cmp["kinlog"]["wins"] == 2 and cmp["RO+AF"]["wins"] == 1 and cmp["RO+AWF"]["wins"] == 1
    assert cmp["kinlog"]["mean"] == pytest.approx(0.04 / 3) and cmp["kinlog"]["median"] == 0.01
    assert cmp["RO+AF"]["values"] == {"s1": 0.03, "s2": 0.02, "s3": 0.01}
    claims = {c["claim"]: c for c in check_claims({"joint_rmse_m": cmp})}
    assert claims["RO+AWF < RO+AF"]["holds_in"] == 1 and claims["RO+AWF < RO+AF"]["of"] == 3
    assert claims["kinlog < RO+AF"]["fails_in"] == ["s3"] and not claims["kinlog < RO+AF"]["all_sessions"]


def test_fake_report_is_deterministic(tmp_path: Path) -> None:
    s = make_session(tmp_path / "s", seed=9)
    fake_report(s, None, rrd=False)
    a = (s / "report.json").read_text()
    fake_report(s, None, rrd=False)
    assert (s / "report.json").read_text() == a
