"""Align in time chunks (kinlog.stages.align.chunked) against the whole-session align.

Apply-only parts (the session's own clocks and transforms given: the re-align) agree with the
whole session to 1e-9 m with equal flags; estimated parts within the tolerances stated in
docs/align.md ("Long sessions"), measured on simulated 48 s sessions with 12 s chunks and 15 s
clock chunks (the largest differences seen over six sessions of four rigs: clock offset 1.7 ms,
drift 39 ppm, rotation 0.037 deg, translation 2 mm); memory: what is read and kept is bounded by the chunk,
shown by counting frames.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import kinlog.adapters.simulate as sim_mod
import kinlog.stages.align.chunked_estimate as est_mod
import kinlog.stages.clean as clean_mod
from kinlog.stages.align import AlignParams, align_session
from kinlog.stages.align.chunked import ChunkedAlign, Source
from kinlog.stages.clean.params import CleanParams
from kinlog.types import Skeletons

pytestmark = pytest.mark.slow  # simulated sessions through clean and align

FIELDS = ("t_ns", "positions", "valid", "reason", "state", "correction", "body_id")
# tolerances of the estimated parts, chunked vs whole (48 s session, 12 s chunks, 15 s clock chunks)
CLOCK_MS = 3.0  # the two clock maps anywhere in the session
ROT_DEG = 0.1
TRANS_MM = 5.0
POS_MEDIAN_MM = 3.0  # median distance between the two aligned outputs' joints


def _session(rig: str, seed: int, seconds: float = 48.0) -> tuple[sim_mod.SimResult, dict[str, Skeletons]]:
    cfg = sim_mod.SimConfig(duration_s=seconds, seed=seed, rig=sim_mod.RigConfig.preset(rig))
    sim = sim_mod.simulate(cfg)
    return sim, {s: r.skeletons for s, r in clean_mod.clean_session(sim.raws, CleanParams()).items()}


def source(clean: dict[str, Skeletons], reads: list[int] | None = None) -> Source:
    """The in-memory session as a Source; ``reads`` collects the frames each read returns."""
    def read(w: tuple[int, int]) -> dict[str, Skeletons]:
        out = {s: sk.with_(**{k: getattr(sk, k)[(sk.t_ns >= w[0]) & (sk.t_ns < w[1])] for k in FIELDS})
               for s, sk in clean.items()}
        if reads is not None:
            reads.append(sum(sk.n_frames for sk in out.values()))
        return out

    return Source(read, min(int(sk.t_ns[0]) for sk in clean.values()), max(int(sk.t_ns[-1]) for sk in clean.values()),
                  {s: sk.n_frames for s, sk in clean.items()})


def run_chunked(clean: dict[str, Skeletons], params: AlignParams, **kw: object):
    ca = ChunkedAlign(source(clean), params, **kw)  # type: ignore[arg-type]
    parts: dict[str, list[Skeletons]] = {s: [] for s in ca.sensors}
    for co in ca.chunks():
        for s, sk in co.aligned.items():
            parts[s].append(sk)
    return ca, ca.result(), {s: Skeletons.concat(p) for s, p in parts.items()}


def assert_same_series(c: Skeletons, w: Skeletons) -> None:
    """The same frames, flags and missing joints, positions within 1e-9 m."""
    assert np.array_equal(c.t_ns, w.t_ns)
    for k in ("valid", "reason", "state", "correction", "body_id"):
        assert np.array_equal(getattr(c, k), getattr(w, k)), (c.sensor, k)
    assert np.array_equal(np.isnan(c.positions), np.isnan(w.positions))
    assert np.nanmax(np.abs(c.positions - w.positions)) <= 1e-9, c.sensor


@pytest.fixture(scope="module")
def paper() -> tuple[sim_mod.SimResult, dict[str, Skeletons]]:
    return _session("paper", 5)


def test_realign_in_chunks_equals_whole(paper) -> None:
    _sim, clean = paper
    p = AlignParams()
    cals = align_session(clean, p).calibrations
    whole = align_session(clean, p, calibrations=cals, use_calibration_clocks=True)
    ca, res, aligned = run_chunked(clean, dataclasses.replace(p, chunk_s=12.0), calibrations=cals,
                                   use_calibration_clocks=True)
    assert len(ca.plan) == 4
    assert res.reference == whole.reference
    for s, w in whole.aligned.items():
        assert_same_series(aligned[s], w)
        assert np.array_equal(res.leg_swaps[s], whole.leg_swaps[s])
        a, b = res.summary["sensors"][s], whole.summary["sensors"][s]
        for key in ("frames_in", "dropped_frames", "leg_swaps_align", "interpolated_frames", "gap_joint_frames",
                    "valid_joint_frames", "mirrored", "n_pairs"):
            assert a[key] == b[key], (s, key)
        if s != res.reference:
            assert a["rms_residual_mm"] == pytest.approx(b["rms_residual_mm"], rel=1e-9)
        np.testing.assert_allclose(res.calibrations[s].rms_residual_m, whole.calibrations[s].rms_residual_m,
                                   rtol=1e-9, atol=1e-12)


def _clock_gap_ms(a, b, t_ns: np.ndarray) -> float:
    """The largest difference of two calibrations' clock maps over a sensor's timestamps, ms."""
    def ref_time(c):
        t0 = c.extra["clock_t0_ns"]
        return t_ns - c.clock_offset_ns - c.clock_drift * (t_ns - t0)

    return float(np.max(np.abs(ref_time(a) - ref_time(b)))) / 1e6


@pytest.mark.parametrize(("rig", "seed"), [("paper", 5), ("far4", 7)])
def test_estimates_in_chunks_within_tolerance(rig: str, seed: int, paper) -> None:
    sim, clean = paper if (rig, seed) == ("paper", 5) else _session(rig, seed)
    p = AlignParams()
    p = dataclasses.replace(p, timesync=dataclasses.replace(p.timesync, global_span_s=15.0))
    whole = align_session(clean, p)
    ca, res, aligned = run_chunked(clean, dataclasses.replace(p, chunk_s=12.0))
    assert len(ca.plan) == 4 and res.reference == whole.reference
    tr = sim.truth
    for s, w in whole.calibrations.items():
        c = res.calibrations[s]
        assert c.mirrored == w.mirrored, s
        assert _clock_gap_ms(c, w, clean[s].t_ns.astype(np.float64)) <= CLOCK_MS, s
        rot = np.degrees(Rotation.from_matrix(w.transform.rotation.T @ c.transform.rotation).magnitude())
        assert rot <= ROT_DEG, s
        assert np.linalg.norm(w.transform.translation - c.transform.translation) * 1e3 <= TRANS_MM, s
        # and the chunked transform is as good as the whole session's against the truth
        true = tr.poses[res.reference].inverse().compose(tr.poses[s])
        err = np.degrees(Rotation.from_matrix(true.rotation.T @ c.transform.rotation).magnitude())
        err_w = np.degrees(Rotation.from_matrix(true.rotation.T @ w.transform.rotation).magnitude())
        assert err <= err_w + ROT_DEG, s
        a, b = aligned[s], whole.aligned[s]
        both = a.valid & b.valid
        assert both.sum() >= 0.98 * b.valid.sum()
        d = np.linalg.norm(a.positions - b.positions, axis=2)[both]
        assert np.median(d) * 1e3 <= POS_MEDIAN_MM, s


def test_reads_and_keeps_a_chunk_at_a_time(paper, monkeypatch) -> None:
    _sim, clean = paper
    budget = 200  # frames kept per sensor for the subsampled estimates
    monkeypatch.setattr(est_mod, "FIT_FRAMES", budget)
    reads: list[int] = []
    p = AlignParams()
    p = dataclasses.replace(p, chunk_s=12.0, timesync=dataclasses.replace(p.timesync, global_span_s=15.0))
    ca = ChunkedAlign(source(clean, reads), p)
    total = sum(sk.n_frames for sk in clean.values())
    n_sensors = len(clean)
    rate = 30.0
    # the largest read: a clock chunk (15 s + a window's length on each side), far less than the session
    clock_window_s = 15.0 + 2 * (p.timesync.window_s + p.timesync.half_window_s)
    assert max(reads) <= n_sensors * rate * (clock_window_s + 1)
    assert max(reads) < 0.9 * total
    # what is kept between the passes: at most ``budget`` frames per sensor
    assert all(x.shape[0] <= budget for x in ca.level_positions)
    reads.clear()
    sizes = [sum(sk.n_frames for sk in co.aligned.values()) for co in ca.chunks()]
    assert sum(sizes) == n_sensors * clean[ca.reference].n_frames  # the cores tile the reference timeline
    assert max(reads) <= n_sensors * rate * (12.0 * 1.5 + 2 * ca.lead_s() + 1)  # the last core takes a remainder
    assert max(sizes) <= n_sensors * rate * 12.0 * 1.5 + n_sensors
