"""Fuse in time chunks: every registered method (and the leave-one-out) gives the
whole-session result on a 40-45 s session cut into 10 s chunks (1e-9 m, flags equal); the
overlap and the carried state are what makes it so (without them the chunks differ); dropped
frames are read again; short sessions and methods without a declared overlap are one chunk."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kinlog.stages.fuse import FuseParams, fuse, fuse_leave_one_out, registry
from kinlog.stages.fuse.builtin.base import WeightedMethod
from kinlog.stages.fuse.builtin.pairwise import Pairwise
from kinlog.stages.fuse.chunked import SummarySum, fuse_chunks, fuse_plan
from kinlog.stages.fuse.core import FuseResult
from kinlog.stages.fuse.loo import leave_one_out_chunks
from kinlog.testing.aligned import default_mix, synth_session
from kinlog.types import Skeletons

RATE = 30.0
TOL_M = 1e-9


def _rows(sk: Skeletons, r: slice | np.ndarray) -> Skeletons:
    return sk.with_(t_ns=sk.t_ns[r], positions=sk.positions[r], valid=sk.valid[r], reason=sk.reason[r],
                    state=sk.state[r], correction=sk.correction[r], body_id=sk.body_id[r])


def _session(seconds: float = 45.0, seed: int = 4, drop: float = 0.0) -> dict[str, Skeletons]:
    """default_mix(5) (noise, spikes, a mis-tracked arm, an occluded leg, missing joints) plus a
    sensor that loses the body for 4 s across a chunk boundary (Kalman restarts, partial pairs);
    ``drop``: share of frames missing from the common timeline (dropped frames)."""
    n = int(seconds * RATE)
    ss = synth_session(default_mix(5), n_frames=n, seed=seed)
    al = dict(ss.aligned)
    gap = slice(int(18 * RATE), int(22 * RATE))
    sk = al["kinect2"]
    pos, valid = sk.positions.copy(), sk.valid.copy()
    pos[gap] = np.nan
    valid[gap] = False
    al["kinect2"] = sk.with_(positions=pos, valid=valid)
    if drop:
        keep = np.random.default_rng(seed).random(n) >= drop
        al = {s: _rows(v, keep) for s, v in al.items()}
    return al


def _reader(al: dict[str, Skeletons]):  # noqa: ANN202
    def read(window: tuple[int, int]) -> dict[str, Skeletons]:
        t = next(iter(al.values())).t_ns
        r = slice(int(np.searchsorted(t, window[0])), int(np.searchsorted(t, window[1])))
        return {s: _rows(sk, r) for s, sk in al.items()}
    return read


def _chunked(al: dict[str, Skeletons], p: FuseParams) -> tuple[list[FuseResult], int]:
    t = next(iter(al.values())).t_ns
    plan = fuse_plan(int(t[0]), int(t[-1]), p, RATE)
    parts = [res for _, res in fuse_chunks(_reader(al), plan, p, (int(t[0]), int(t[-1])))]
    return parts, len(plan)


def _cat(parts: list[FuseResult], get) -> np.ndarray:  # noqa: ANN001
    return np.concatenate([get(r) for r in parts])


def _max_diff(parts: list[FuseResult], whole: FuseResult) -> float:
    pos = _cat(parts, lambda r: r.fused.positions)
    both = np.isfinite(pos) & np.isfinite(whole.fused.positions)
    return float(np.max(np.abs(pos - whole.fused.positions)[both]))


def _assert_same(parts: list[FuseResult], whole: FuseResult) -> None:
    np.testing.assert_array_equal(_cat(parts, lambda r: r.fused.t_ns), whole.fused.t_ns)
    for attr in ("valid", "state", "reason"):
        np.testing.assert_array_equal(_cat(parts, lambda r, a=attr: getattr(r.fused, a)), getattr(whole.fused, attr))
    np.testing.assert_array_equal(np.isnan(_cat(parts, lambda r: r.fused.positions)), np.isnan(whole.fused.positions))
    assert _max_diff(parts, whole) <= TOL_M
    np.testing.assert_array_equal(_cat(parts, lambda r: r.n_sensors), whole.n_sensors)
    np.testing.assert_array_equal(_cat(parts, lambda r: r.cross_view), whole.cross_view)
    np.testing.assert_allclose(_cat(parts, lambda r: r.weights.weights), whole.weights.weights, rtol=0, atol=1e-9)
    np.testing.assert_allclose(_cat(parts, lambda r: r.weights.variances), whole.weights.variances, rtol=1e-9,
                               atol=1e-15)
    total = SummarySum()
    for r in parts:
        total.add(r.summary)
    s, w = total.result(), whole.summary
    for key in ("n_frames", "missing_joint_frames", "floored", "cross_view", "used_joint_frames", "sensors"):
        assert s[key] == w[key], key
    assert s["coverage"] == pytest.approx(w["coverage"], abs=1e-12)
    assert s["mean_weight"] == pytest.approx(w["mean_weight"], abs=1e-12)


def _params(name: str, **kw) -> FuseParams:  # noqa: ANN003
    p = FuseParams.paper() if name == "awf-paper" else FuseParams(method=name)
    return replace(p, chunk_s=10.0, **kw)


@pytest.mark.parametrize("name", registry.names())
def test_every_method_chunked_equals_whole(name: str) -> None:
    al = _session()
    p = _params(name)
    parts, n_chunks = _chunked(al, p)
    assert n_chunks == 4  # 45 s in 10 s cores, the 5 s remainder merged into the last
    _assert_same(parts, fuse(al, replace(p, chunk_s=0.0)))


PAIRWISE_VARIANTS = {
    "centred window": {"centered": True},
    "every frame": {"update_every": 1},
    "savgol": {"smoother": "savgol", "centered": True},
    "savgol causal": {"smoother": "savgol", "smooth_causal": True},
    "no smoother": {"smoother": "none"},
    "state weights": {"state_weights": True},
    "short window": {"window_frames": 90, "update_every": 7},
}


@pytest.mark.parametrize("variant", list(PAIRWISE_VARIANTS))
def test_pairwise_variants_chunked_equal_whole(variant: str) -> None:
    al = _session(seconds=40.0, seed=7)
    p = _params("pairwise-variance")
    p = replace(p, pairwise_variance=replace(p.pairwise_variance, **PAIRWISE_VARIANTS[variant]))
    parts, _ = _chunked(al, p)
    _assert_same(parts, fuse(al, replace(p, chunk_s=0.0)))


@pytest.mark.parametrize("cv", [{"r_source": "class"}, {"bones": False}, {"half_window": 3, "r_every_frames": 7}])
def test_cv_smoother_variants_chunked_equal_whole(cv: dict) -> None:
    al = _session(seconds=40.0, seed=8)
    p = _params("pairwise-variance")
    k = p.pairwise_variance
    p = replace(p, pairwise_variance=replace(k, cv=replace(k.cv, **cv)))
    parts, _ = _chunked(al, p)
    _assert_same(parts, fuse(al, replace(p, chunk_s=0.0)))


def test_baselines_with_the_cross_view_check_chunked_equal_whole() -> None:
    al = _session(seconds=40.0, seed=9)
    for name in ("average", "awf-paper", "kalman", "confidence"):
        p = _params(name)
        p = replace(p, consensus=replace(p.consensus, enabled=True, all_methods=True))
        parts, _ = _chunked(al, p)
        _assert_same(parts, fuse(al, replace(p, chunk_s=0.0)))


def test_dropped_frames_are_read_again_with_more_overlap() -> None:
    # 30 % of the frames missing: the overlap in seconds (planned at 30 Hz) holds too few frames
    al = _session(seconds=50.0, seed=5, drop=0.3)
    p = _params("pairwise-variance")
    parts, _ = _chunked(al, p)
    _assert_same(parts, fuse(al, replace(p, chunk_s=0.0)))


def test_without_the_overlap_the_chunks_differ(monkeypatch: pytest.MonkeyPatch) -> None:
    # the test above can fail: with no lead the windows restart at every chunk
    al = _session(seconds=40.0, seed=7)
    p = _params("pairwise-variance")
    whole = fuse(al, replace(p, chunk_s=0.0))
    monkeypatch.setattr(Pairwise, "overlap", lambda self, p: (0, 10))
    parts, _ = _chunked(al, p)
    assert _max_diff(parts, whole) > 1e-4


@pytest.mark.parametrize("name,key", [("awf-paper", "awf-paper"), ("kalman", "kalman")])
def test_without_the_carry_the_chunks_differ(name: str, key: str, monkeypatch: pytest.MonkeyPatch) -> None:
    al = _session(seconds=40.0, seed=7)
    p = _params(name)
    whole = fuse(al, replace(p, chunk_s=0.0))
    from kinlog.stages.fuse import carry

    class Forgetful(carry.Carry):  # hands nothing on
        def __init__(self, **kw) -> None:  # noqa: ANN003
            kw["prev"] = {}
            super().__init__(**kw)

    monkeypatch.setattr("kinlog.stages.fuse.chunked.Carry", Forgetful)
    parts, _ = _chunked(al, p)
    assert _max_diff(parts, whole) > 1e-5


def test_short_session_and_undeclared_overlap_are_one_chunk() -> None:
    p = FuseParams()
    t0 = 10**9
    assert len(fuse_plan(t0, t0 + int(119.9e9), p, RATE)) == 1  # no longer than chunk_s
    assert len(fuse_plan(t0, t0 + int(600e9), replace(p, chunk_s=0.0), RATE)) == 1
    assert len(fuse_plan(t0, t0 + int(600e9), p, RATE)) == 5
    registry.register("median-test", WeightedMethod())  # declares no overlap: fused whole
    try:
        assert len(fuse_plan(t0, t0 + int(600e9), replace(p, method="median-test"), RATE)) == 1
    finally:
        registry.unregister("median-test")


def test_overlap_of_the_default_covers_its_windows() -> None:
    # variance window 300 + block 10 + 2, then smoother H 10 + bone window 300 + two r blocks
    p = FuseParams()
    assert registry.overlap("pairwise-variance", p) == (300 + 10 + 2 + 2 * 10 + 10 + 300, 10)
    for name in ("single", "average", "awf-paper", "confidence", "kalman"):
        assert registry.overlap(name, p) == (0, 0)


@pytest.mark.parametrize("name", ["pairwise-variance", "single", "kalman"])
def test_leave_one_out_in_chunks_equals_whole(name: str) -> None:
    al = _session(seconds=40.0, seed=3)
    p = _params(name)
    whole = fuse_leave_one_out(al, replace(p, chunk_s=0.0))
    t = next(iter(al.values())).t_ns
    plan = fuse_plan(int(t[0]), int(t[-1]), p, RATE)
    parts = list(leave_one_out_chunks(_reader(al), plan, p, (int(t[0]), int(t[-1]))))
    assert len(parts) == len(plan) == 4
    for s, w in whole.items():
        pos = np.concatenate([c[s].positions for c in parts])
        np.testing.assert_array_equal(np.concatenate([c[s].valid for c in parts]), w.valid)
        np.testing.assert_array_equal(np.concatenate([c[s].state for c in parts]), w.state)
        assert np.max(np.abs(pos - w.positions)[w.valid]) <= TOL_M
