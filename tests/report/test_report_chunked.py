"""The chunked report (kinlog.report.chunked) against the whole-session report of one session.

A 45 s simulated 5-sensor session through the default pipeline; its report with chunk_s = 12
(4 chunks, read with 12 s lead and 5 s trail) vs chunk_s = 0 (whole). Exact statistics (sums,
counts, moments) agree to 1e-9; the approximate ones (per-chunk walking axes and heel strikes,
per-chunk fusions for leave-one-out, the truth clock fit per window) within the tolerances
asserted below, which docs/report.md states.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kinlog.report import build_report
from kinlog.report import chunked as chunked_mod

CHUNK_S = 12.0
DURATION_S = 45.0


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from kinlog.adapters.simulate.config import SimConfig
    from kinlog.pipeline.config import ReportOptions, default_pipeline
    from kinlog.pipeline.runner import run_baselines, run_session
    from kinlog.tasks.simulate import run_simulate

    sdir = tmp_path_factory.mktemp("chunked") / "s"
    sdir.mkdir()
    run_simulate(SimConfig(duration_s=DURATION_S, seed=3), sdir / "raw.mcap")
    pl = default_pipeline()
    pl = type(pl)(pl.name, pl.clean, pl.align, pl.fuse, ReportOptions(enabled=False))
    run_session(pl, sdir, rrd=False)
    run_baselines(sdir)
    return sdir


@pytest.fixture(scope="module")
def reports(session: Path) -> tuple[Any, Any]:
    return build_report(session, chunk_s=0.0), build_report(session, chunk_s=CHUNK_S)


def _get(d: dict[str, Any], path: str) -> Any:
    for k in path.split("."):
        d = d[k]
    return d


def _series_paths(data: dict[str, Any]) -> list[str]:
    out = [f"methods.{m}" for m, v in data["methods"].items() if v.get("coverage") is not None]
    for s, v in data["sensors"].items():
        out += [f"sensors.{s}.{k}" for k in ("initial", "cleaned") if v[k].get("bone_length_std_m")]
    return out + (["truth.series"] if "series" in data.get("truth", {}) else [])


def _close(a: Any, b: Any, rel: float, abs_: float = 0.0) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return bool(abs(a - b) <= abs_ + rel * abs(a))


def test_plan_has_several_chunks(session: Path) -> None:
    assert len(chunked_mod.plan(session, CHUNK_S)) == 4  # 0-45 s (raw.mcap's truth starts at 0)
    assert len(chunked_mod.plan(session, 120.0)) == 1


def test_short_session_is_the_whole_session_report(session: Path, reports: tuple[Any, Any]) -> None:
    whole, _ = reports
    assert build_report(session, chunk_s=120.0).data == whole.data


def test_exact_statistics_agree(reports: tuple[Any, Any]) -> None:
    whole, ch = reports
    w, c = whole.data, ch.data
    paths = _series_paths(w)
    assert len(paths) >= 10 and paths == _series_paths(c)
    n = 0
    for p in paths:
        # the truth series is resampled on each window's own fit of the clocks: approximate, below
        tol = 1e-6 if p == "truth.series" else 1e-9
        for key in ("bone_length_std_m", "bone_length_mean_m"):
            for bone, v in _get(w, p)[key].items():
                assert _close(v, _get(c, p)[key][bone], tol, tol), (p, key, bone)  # m
                n += 1
    for p in paths:
        if p == "truth.series":
            continue  # the truth resampled on each window's clock fit: approximate, below
        for key in ("knee_angle_std_deg", "knee_angle_right_std_deg", "coverage"):
            assert _close(_get(w, p)[key], _get(c, p)[key], 1e-9, 1e-12), (p, key)
    for s, v in w["sensors"].items():
        for j, x in v["cleaned"]["outlier_share"].items():
            assert _close(x, c["sensors"][s]["cleaned"]["outlier_share"][j], 1e-12), (s, j)
        assert v["cleaned"]["unusable_joints"] == c["sensors"][s]["cleaned"]["unusable_joints"]
    to_w, to_c = w["truth"]["outliers"], c["truth"]["outliers"]
    assert {k: to_w[k] for k in ("tp", "fp", "fn")} == {k: to_c[k] for k in ("tp", "fp", "fn")}
    for k in ("precision", "recall", "strict_precision", "strict_recall", "usable_precision", "usable_recall"):
        assert _close(to_w[k], to_c[k], 1e-12), k
    assert w["session"]["n_frames"] == c["session"]["n_frames"]
    assert n > 300


def test_approximate_statistics_within_tolerance(reports: tuple[Any, Any]) -> None:
    """The tolerances docs/report.md states for the cleaned and fused series."""
    w, c = reports[0].data, reports[1].data
    paths = [p for p in _series_paths(w) if not p.endswith(".initial") and "AWF" not in p]
    for p in paths:
        a, b = _get(w, p), _get(c, p)
        assert _close(a["step_width_mean_m"], b["step_width_mean_m"], 0.01), p
        assert _close(a["step_width_std_m"], b["step_width_std_m"], 0.05), p
        for side in ("left", "right"):
            assert _close(a["gait"]["knee_periodicity"][side], b["gait"]["knee_periodicity"][side], 0.0, 0.01), p
        assert _close(a["gait"]["cadence_steps_per_min"], b["gait"]["cadence_steps_per_min"], 0.01), p
    for m in ("RO+AF", "kinlog"):
        assert _close(w["methods"][m]["loo_rmse_m"], c["methods"][m]["loo_rmse_m"], 0.02), m
        assert _close(w["methods"][m]["joint_rmse_m"], c["methods"][m]["joint_rmse_m"], 1e-4), m
    for s, v in w["sensors"].items():
        assert _close(v["cleaned"]["joint_rmse_m"], c["sensors"][s]["cleaned"]["joint_rmse_m"], 1e-4), s


def test_reads_are_bounded_by_the_chunk(session: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every array the chunked report reads holds at most one chunk's window of frames."""
    largest: list[int] = []

    def spy(fn: Any) -> Any:
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            assert kwargs.get("window") is not None  # never a whole-file read
            out = fn(*args, **kwargs)
            sks = out.values() if isinstance(out, dict) else [out[0] if isinstance(out, tuple) else out]
            largest.extend(int(getattr(x, "n_frames", len(getattr(x, "t_ns", [])))) for x in sks if x is not None)
            return out
        return wrapped

    for name in ("read_skeletons", "read_fused", "read_weights", "read_truth"):
        monkeypatch.setattr(chunked_mod, name, spy(getattr(chunked_mod, name)))
    build_report(session, chunk_s=CHUNK_S, workers=1)  # the spies see this process's reads
    window_s = CHUNK_S * 1.5 + chunked_mod.LEAD_S + chunked_mod.TRAIL_S  # the last core absorbs < half a chunk
    assert largest and max(largest) <= window_s * 30 * 1.05 + 2
    assert max(largest) < DURATION_S * 30 * 0.95


def test_figures_and_rrd_series_are_decimated(reports: tuple[Any, Any]) -> None:
    whole, ch = reports
    for k, s in ch.series.items():
        assert len(s.t_ns) <= 4000
        assert len(s.t_ns) == len(s.knee_flexion_left_deg) == len(s.step_width_m)
        if k != "truth" and len(whole.series[k].t_ns) <= 4000:  # a short series keeps every sample
            assert np.array_equal(s.t_ns, whole.series[k].t_ns)
            np.testing.assert_allclose(s.knee_left_deg, whole.series[k].knee_left_deg, rtol=1e-12)
            # the flexion's sign comes from the chunk's walking axes; its size from the angle alone
            np.testing.assert_allclose(np.abs(s.knee_flexion_left_deg), np.abs(whole.series[k].knee_flexion_left_deg),
                                       rtol=1e-12)
    assert "weight_lines" in ch.extra
