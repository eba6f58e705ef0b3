"""run_clean over a session longer than ``chunk_s``: chunked against whole-session, and memory.

What is exact and what is within a tolerance (kinlog.stages.clean.chunked):
- the chunk plumbing (cores, the session's Table I rule from per-chunk counts, the spill, the
  writes, the cross-view pass's windows): exact. Shown by reading every chunk with an overlap
  that covers the whole session, so each window's fits are the session's: outputs equal the
  whole-session run to 1e-9 m, flags and summary counts equal.
- with the real overlap the fits (subject, lateral axis, bone medians, phase templates, K-means
  centres and 3-sigma thresholds, the cross-view scales) are per chunk, so flags differ a
  little. Tolerances (measured 0.4-1.5 % of joint-frames at chunk_s 15 on 90 s sessions of four
  rigs, docs/clean.md "Chunks"): valid flags differ in <= 2 % of joint-frames (<= 5 % per
  sensor; a joint near the 1/3 line of the Table I rule can flip), leg-swap relabelling in
  <= 1 % of frames, the chosen body ids never; positions agree to 1e-9 m wherever both runs
  accept a joint and relabelled the frame alike; headline precision and recall against the
  simulator's fault labels within 0.03.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import kinlog.tasks.clean_chunks as cc
from kinlog.adapters.simulate import SimConfig, simulate
from kinlog.io import Recording, read_skeletons
from kinlog.metrics.truth import OutlierScore, headline_outlier_score, reasons_in_raw_labels
from kinlog.stages.clean import CleanParams
from kinlog.tasks.align import run_align
from kinlog.tasks.clean import run_clean
from kinlog.tasks.simulate import run_simulate
from kinlog.types import Reason

pytestmark = pytest.mark.slow  # simulated sessions through clean and align

SECONDS, SEED = 50.0, 7


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp("chunked")
    cfg = SimConfig(duration_s=SECONDS, seed=SEED)
    run_simulate(cfg, d / "raw.mcap")
    whole = run_clean(d / "raw.mcap", d / "clean.mcap", CleanParams(chunk_s=0.0))
    run_align(d / "clean.mcap", d / "aligned.mcap")
    cv = run_clean(d / "raw.mcap", d / "clean.cv.mcap", CleanParams(chunk_s=0.0), cross_view_path=d / "aligned.mcap")
    return {"dir": d, "sim": simulate(cfg), "whole": whole, "cv": cv}


def _same(a: Path, b: Path) -> None:
    x, y = read_skeletons(a, "clean"), read_skeletons(b, "clean")
    assert list(x) == list(y)
    for s in x:
        np.testing.assert_array_equal(x[s].t_ns, y[s].t_ns)
        for f in ("valid", "reason", "state", "correction", "body_id"):
            np.testing.assert_array_equal(getattr(x[s], f), getattr(y[s], f), err_msg=f"{s} {f}")
        np.testing.assert_allclose(x[s].positions, y[s].positions, atol=1e-9, rtol=0, equal_nan=True)


# window counts a chunked run scales by the core's share of the window (not kept per frame)
SCALED = ("phase_reinstated", "phase_mirror_samples", "phase_mirror_calls")


def _unchunked(summary: dict) -> dict:
    """The summary without what only a chunked run has (``chunks``, the subject's ``chunk_ids``)
    and without the SCALED counts (and the cross-view pass's leg-swap count, scaled too)."""
    out = {}
    for s, d in summary["sensors"].items():
        d = {k: v for k, v in d.items() if k not in ("chunks", *SCALED)}
        if "cross_view" in d:
            d["cross_view"] = {k: v for k, v in d["cross_view"].items() if k != "leg_swap_frames"}
        d["subject"] = {k: v for k, v in d["subject"].items() if k != "chunk_ids"}
        out[s] = d
    return {**summary, "sensors": out}


@pytest.mark.parametrize("cross_view", [False, True])
def test_chunk_plumbing_is_exact_when_windows_hold_the_session(session: dict, cross_view: bool,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    d = session["dir"]
    monkeypatch.setattr(cc, "CLEAN_OVERLAP_S", 10 * SECONDS)  # every window = the whole session
    out = d / f"clean.exact{int(cross_view)}.mcap"
    kw = {"cross_view_path": d / "aligned.mcap"} if cross_view else {}
    # each cross-view window (its core and the cores its overlap touches) is the session too
    summary = run_clean(d / "raw.mcap", out, CleanParams(chunk_s=SECONDS / 4), rrd_path=out.with_suffix(".rrd"), **kw)
    assert {s["chunks"] for s in summary["sensors"].values()} == {4}
    ref = session["cv" if cross_view else "whole"]
    _same(d / ("clean.cv.mcap" if cross_view else "clean.mcap"), out)
    assert _unchunked(summary) == _unchunked(ref)
    for s, got in summary["sensors"].items():  # each chunk's rounding: at most 1 off
        for k in SCALED:
            assert abs(got[k] - ref["sensors"][s][k]) <= 2, (s, k)
    assert all(s["subject"]["chunk_ids"] == [s["subject"]["chosen_id"]] * 4 for s in summary["sensors"].values())
    if cross_view:
        assert summary["cross_view"]["calls"] > 0
    assert Recording(out).summary_record()["clean"] == summary
    assert out.with_suffix(".rrd").stat().st_size > 0
    assert not list(d.glob(".clean-chunks-*"))  # the spill is removed


def _score(sks: dict, faults: dict) -> tuple[float, float]:
    h = OutlierScore(0, 0, 0, 0)
    for s, sk in sks.items():
        rs = reasons_in_raw_labels(sk)
        h = h + headline_outlier_score(rs, faults[s], rs != Reason.MISSING)
    return h.precision, h.recall


@pytest.mark.parametrize("cross_view", [False, True])
def test_chunked_within_tolerance_of_whole(session: dict, cross_view: bool) -> None:
    d = session["dir"]
    out = d / f"clean.chunk{int(cross_view)}.mcap"
    kw = {"cross_view_path": d / "aligned.mcap"} if cross_view else {}
    summary = run_clean(d / "raw.mcap", out, CleanParams(chunk_s=12.5), **kw)
    assert {s["chunks"] for s in summary["sensors"].values()} == {4}
    a = read_skeletons(d / ("clean.cv.mcap" if cross_view else "clean.mcap"), "clean")
    b = read_skeletons(out, "clean")
    n_diff = n_all = 0
    for s in a:
        x, y = a[s], b[s]
        np.testing.assert_array_equal(x.t_ns, y.t_ns)
        np.testing.assert_array_equal(x.body_id, y.body_id)
        diff = int((x.valid != y.valid).sum())
        assert diff <= 0.05 * x.valid.size, s
        n_diff, n_all = n_diff + diff, n_all + x.valid.size
        same_label = x.correction == y.correction
        assert (~same_label).mean() <= 0.01, s
        both = x.valid & y.valid & same_label[:, None]
        np.testing.assert_allclose(x.positions[both], y.positions[both], atol=1e-9, rtol=0)
    assert n_diff <= 0.02 * n_all
    pa, ra = _score(a, session["sim"].truth.faults)
    pb, rb = _score(b, session["sim"].truth.faults)
    assert abs(pa - pb) <= 0.03 and abs(ra - rb) <= 0.03, (pa, pb, ra, rb)


def test_memory_is_bounded_by_the_chunk(session: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """No array handled holds more frames than one window (chunk_s + both overlaps) of a sensor,
    counted on every read, every clean_session call and every write."""
    d = session["dir"]
    seen: dict[str, list[int]] = {"read": [], "clean": [], "write": []}
    read, clean = cc.read_raw, cc.clean_session

    def counting_read(*a, **k):  # type: ignore[no-untyped-def]
        out = read(*a, **k)
        seen["read"] += [r.n_frames for r in out.values()]
        return out

    def counting_clean(raws, params):  # type: ignore[no-untyped-def]
        seen["clean"] += [r.n_frames for r in raws.values()]
        return clean(raws, params)

    from kinlog.io import McapOut

    write = McapOut.write_skeletons

    def counting_write(self, prefix, sk):  # type: ignore[no-untyped-def]
        seen["write"].append(sk.n_frames)
        return write(self, prefix, sk)

    monkeypatch.setattr(cc, "read_raw", counting_read)
    monkeypatch.setattr(cc, "clean_session", counting_clean)
    monkeypatch.setattr(McapOut, "write_skeletons", counting_write)
    chunk_s = 10.0
    run_clean(d / "raw.mcap", d / "clean.mem.mcap", CleanParams(chunk_s=chunk_s))
    session_frames = int(SECONDS * 30)
    window_frames = int((chunk_s + 2 * cc.CLEAN_OVERLAP_S) * 30) + 2
    # 5 chunks x 5 sensors, plus each sensor's first frame (its joint set)
    reads = sorted(seen["read"])
    assert len(reads) == 5 * 5 + 5 and reads[:5] == [1] * 5 and reads[5] > 1
    assert len(seen["write"]) == 5 * 5
    assert max(seen["read"]) <= window_frames < session_frames / 3
    assert max(seen["clean"]) <= window_frames
    assert max(seen["write"]) <= int(chunk_s * 30) + 2
    assert sum(seen["write"]) == sum(r["frames"] for r in session["whole"]["sensors"].values())


def test_a_session_within_one_chunk_takes_the_whole_path(session: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*a, **k):  # type: ignore[no-untyped-def]
        raise AssertionError("chunked path taken")

    import kinlog.tasks.clean as task

    monkeypatch.setattr(task, "run_chunks", refuse)
    d = session["dir"]
    run_clean(d / "raw.mcap", d / "clean.one.mcap", CleanParams(chunk_s=SECONDS + 1))
    _same(d / "clean.mcap", d / "clean.one.mcap")


def test_sensors_apart_in_log_time_and_azure_joints(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Windows where a sensor has no frames (its data lies elsewhere in log time) and a joint
    set of 32 joints: the plumbing stays exact (windows holding the whole session)."""
    import dataclasses

    from kinlog.io import McapOut, Provenance
    from tests.stages.clean.clean_toy import as_raw, walker

    a = as_raw("kinect1", walker(900, seed=1))
    b = as_raw("kinect2", walker(900, seed=2, yaw_deg=60.0))
    b = dataclasses.replace(b, t_ns=b.t_ns + 60_000_000_000, device_t_ns=b.device_t_ns + 60_000_000_000)
    raw = tmp_path / "raw.mcap"
    with McapOut(raw, Provenance("simulate", "apart")) as out:
        out.write_raw(a)
        out.write_raw(b)
    run_clean(raw, tmp_path / "whole.mcap", CleanParams(chunk_s=0.0))
    monkeypatch.setattr(cc, "CLEAN_OVERLAP_S", 1000.0)
    summary = run_clean(raw, tmp_path / "chunked.mcap", CleanParams(chunk_s=10.0), rrd_path=tmp_path / "c.rrd")
    assert summary["sensors"]["kinect1"]["chunks"] == 9  # 1 .. 91 s in 10 s cores
    _same(tmp_path / "whole.mcap", tmp_path / "chunked.mcap")

    az = tmp_path / "az"
    az.mkdir()
    run_simulate(SimConfig(duration_s=24.0, seed=5), az / "raw.mcap", joint_set="azure_kinect")
    run_clean(az / "raw.mcap", az / "whole.mcap", CleanParams(chunk_s=0.0))
    s = run_clean(az / "raw.mcap", az / "chunked.mcap", CleanParams(chunk_s=8.0), rrd_path=az / "c.rrd")
    assert {d["chunks"] for d in s["sensors"].values()} == {3}
    assert len(s["sensors"]["kinect1"]["joints"]) == 32
    _same(az / "whole.mcap", az / "chunked.mcap")
