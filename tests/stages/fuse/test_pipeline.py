"""Fuse after the real stages: simulator -> clean -> align -> fuse against the truth, and the
real NTU set (three Kinect v2 of one performance) through the whole pipeline."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinlog.errors import StageError
from kinlog.stages.fuse import FuseParams, fuse, fuse_leave_one_out

NTU = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "ntu"


def _simulated(seed: int, duration: float):  # noqa: ANN202
    from kinlog.adapters.simulate import SimConfig, simulate
    from kinlog.metrics.truth import truth_in_frame
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import CleanParams, clean_session

    sim = simulate(SimConfig(duration_s=duration, seed=seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cl = clean_session(sim.raws, CleanParams())
        al = align_session({s: r.skeletons for s, r in cl.items()}, AlignParams())
    ref = al.reference
    return al.aligned, truth_in_frame(sim.truth, ref, al.aligned[ref].t_ns, ref)


@pytest.fixture(scope="module")
def sim_sessions() -> list:
    out = []
    for seed in range(5):
        try:
            out.append(_simulated(seed, 20.0))
        except StageError:  # an upstream stage could not align this session; counted below
            continue
    if len(out) < 3:
        pytest.fail(f"only {len(out)} of 5 simulated sessions got through clean + align")
    return out


@pytest.mark.slow
def test_default_against_truth_on_simulated_sessions(sim_sessions: list) -> None:
    """Measured (docs/fuse.md, seeds 0-7 and 40-44): the default (weights, fixed-lag CV smoother,
    bone-length projection) is ~0.80x the average's RMSE (per seed 0.78-0.83) and ~0.47x the best
    single sensor's. The asserts pin what is achieved with a margin for upstream changes."""
    from kinlog.metrics.truth import coverage, joint_errors, rms

    r_avg, r_single, r_paper = [], [], []
    for aligned, tru in sim_sessions:
        e = {m: rms(joint_errors(fuse(aligned, FuseParams(method=m)).fused, tru))
             for m in ("kinlog", "average", "awf-paper")}
        singles = [rms(joint_errors(fuse(aligned, FuseParams(method="single", sensor=s)).fused, tru))
                   for s in aligned]
        r_avg.append(e["kinlog"] / e["average"])
        r_single.append(e["kinlog"] / min(singles))
        r_paper.append(e["awf-paper"] / e["average"])
        averaged = fuse(aligned, FuseParams(method="average")).fused
        assert coverage(fuse(aligned, FuseParams()).fused) >= coverage(averaged)
    assert np.mean(r_avg) < 0.84 and max(r_avg) < 0.88
    assert np.mean(r_single) <= 0.55
    assert np.mean(r_paper) > 1.0  # the paper's estimator is worse than the plain average here


@pytest.mark.slow  # simulates, cleans and aligns a session first
def test_leave_one_out_values_on_simulated_session(sim_sessions: list) -> None:
    """With the plain average, the leave-one-out prediction for sensor s is, joint-frame by
    joint-frame, the mean of the other sensors' valid positions (computed here by hand), and
    missing where none of them has the joint."""
    aligned, _ = sim_sessions[0]
    loo = fuse_leave_one_out(aligned, FuseParams(method="average"))
    assert set(loo) == set(aligned)
    for s, sk in loo.items():
        others = [o for o in aligned if o != s]
        x = np.stack([aligned[o].positions for o in others])  # (k, frames, joints, 3)
        ok = np.stack([aligned[o].valid & np.isfinite(aligned[o].positions).all(axis=-1) for o in others])
        count = ok.sum(axis=0)
        want = np.where(ok[..., None], x, 0.0).sum(axis=0) / np.maximum(count, 1)[..., None]
        assert (count > 0).mean() > 0.5  # the session has joints to compare
        np.testing.assert_array_equal(sk.t_ns, aligned[s].t_ns)
        np.testing.assert_array_equal(sk.valid, count > 0)
        np.testing.assert_allclose(sk.positions[count > 0], want[count > 0], rtol=0, atol=1e-12)
        assert np.isnan(sk.positions[count == 0]).all()


@pytest.mark.skipif(not NTU.is_dir(), reason=f"NTU sample not present at {NTU}")
def test_ntu_pipeline_and_leave_one_out() -> None:
    """The real set: the whole pipeline runs; C002's mis-tracked left hand (42-49 cm off) is
    rejected by the cross-view check; the default's leave-one-out error is below the average's."""
    from kinlog.adapters.ntu import read_ntu_session
    from kinlog.metrics.loo import leave_one_out
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import CleanParams, clean_session

    files = sorted(NTU.glob("*.skeleton"))
    if len(files) < 3:
        pytest.skip(f"NTU sample incomplete at {NTU}")
    ses = read_ntu_session(files)
    ap = AlignParams()
    # two seconds of a kick: no timestamps (index-aligned cameras) and little pose spread
    ap = replace(ap, timesync=replace(ap.timesync, enabled=False), rigid=replace(ap.rigid, max_rotation_std_deg=1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cl = clean_session(ses.raws, CleanParams())
        try:
            al = align_session({s: r.skeletons for s, r in cl.items()}, ap)
        except StageError as err:
            pytest.fail(f"align failed on NTU: {err}")
    res = fuse(al.aligned, FuseParams())
    assert res.fused.valid.mean() > 0.95
    c2 = list(al.aligned).index("kinect2")
    hand = [21, 22]  # HandTipLeft, ThumbLeft: what clean leaves of C002's mis-tracked arm
    seen = al.aligned["kinect2"].valid[:, hand]
    if seen.sum() >= 10:
        assert res.cross_view[:, c2, hand][seen].mean() > 0.5
    loo_k = leave_one_out(al.aligned, lambda rest: fuse(rest, FuseParams()).fused)
    loo_a = leave_one_out(al.aligned, lambda rest: fuse(rest, FuseParams(method="average")).fused)
    assert loo_k.rmse_m < loo_a.rmse_m
