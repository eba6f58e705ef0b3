"""The leave-one-out fusions that share their work (fuse_others, fuse_leave_one_out, the report's
leave_one_out with ``fuse_without``) against the path they replace, kept here as the reference:
``fuse`` of each subset of the sensors, one at a time. Bit for bit (np.array_equal), for every
registered method, with cross-view rejections, dropouts and a sensor that loses the body."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kinlog.errors import StageError
from kinlog.metrics.loo import leave_one_out, loo_distance
from kinlog.stages.fuse import FuseParams, fuse, fuse_leave_one_out, fuse_others, registry
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse.params import ConsensusParams
from kinlog.testing.aligned import default_mix, synth_session
from kinlog.types import Skeletons


def _session(n_sensors: int = 5, n_frames: int = 400, seed: int = 5) -> dict[str, Skeletons]:
    """default_mix (a mis-tracked arm the cross-view check rejects, an occluded leg, spikes,
    missing joints), and kinect2 losing the body for 60 frames."""
    al = dict(synth_session(default_mix(n_sensors), n_frames=n_frames, seed=seed).aligned)
    sk = al["kinect2"]
    pos, valid = sk.positions.copy(), sk.valid.copy()
    pos[150:210] = np.nan
    valid[150:210] = False
    al["kinect2"] = sk.with_(positions=pos, valid=valid)
    return al


def _reference(aligned: dict[str, Skeletons], p: FuseParams) -> dict[str, Skeletons]:
    """The path before the sharing: each subset fused on its own (what the report did)."""
    return {s: fuse({k: v for k, v in aligned.items() if k != s}, p).fused for s in aligned}


def _assert_identical(got: dict[str, Skeletons], want: dict[str, Skeletons]) -> None:
    assert list(got) == list(want)
    for s in want:
        g, w = got[s], want[s]
        assert np.array_equal(g.positions, w.positions, equal_nan=True), s
        for f in ("t_ns", "valid", "reason", "state", "correction", "body_id"):
            np.testing.assert_array_equal(getattr(g, f), getattr(w, f), err_msg=f"{s} {f}")
        assert (g.sensor, g.frame, g.joint_set) == (w.sensor, w.frame, w.joint_set)


def _params(name: str) -> FuseParams:
    return FuseParams(method=name, sensor="kinect3") if name == "single" else FuseParams(method=name)


@pytest.mark.parametrize("name", registry.names())
@pytest.mark.parametrize("n_sensors", [3, 5])
def test_fuse_others_is_fuse_of_each_subset(name: str, n_sensors: int) -> None:
    al = _session(n_sensors)
    p = _params(name)
    if name == "single":  # fuse of the subset without kinect3 fails: fuse_others raises as it does
        with pytest.raises(Exception, match="kinect3") as err:
            fuse(al, replace(p, sensor="nobody"))
        with pytest.raises(type(err.value), match="kinect3"):
            fuse_others(al, p)
        return
    _assert_identical(fuse_others(al, p), _reference(al, p))


@pytest.mark.parametrize("name", registry.names())
def test_fuse_leave_one_out_is_fuse_of_each_subset_with_the_methods_parameters(name: str) -> None:
    al = _session(4)
    p = _params(name)
    method = registry.get(name)
    want = {s: fuse({k: v for k, v in al.items() if k != s},
                    method.leave_one_out(p, s, tuple(k for k in al if k != s), al[s].frame)).fused for s in al}
    _assert_identical(fuse_leave_one_out(al, p), want)


def test_the_shared_terms_are_used_and_rejections_reach_them() -> None:
    # the cross-view check rejects kinect2's arm in most frames (default_mix): the pair moments
    # taken from all sensors' pairs must lose those samples, or the variances would differ
    al = _session(5)
    p = FuseParams()
    got = fuse_others(al, p)
    _assert_identical(got, _reference(al, p))
    # and the awf-paper sums must not be shared when the check runs before it (its valid differs)
    q = FuseParams(method="awf-paper", consensus=ConsensusParams(all_methods=True))
    _assert_identical(fuse_others(al, q), _reference(al, q))
    plain = fuse_others(al, FuseParams(method="awf-paper"))
    assert not np.array_equal(plain["kinect1"].positions, fuse_others(al, q)["kinect1"].positions, equal_nan=True)


def test_short_session_and_a_sensor_off_the_timeline() -> None:
    al = _session(4, n_frames=40)  # <= 64 frames: pair moments computed per subset
    _assert_identical(fuse_others(al, FuseParams()), _reference(al, FuseParams()))
    off = dict(al)
    sk = off["kinect4"]
    off["kinect4"] = sk.with_(t_ns=sk.t_ns + 1)
    with pytest.raises(StageError, match="kinect4 is not on the timeline"):
        fuse_others(off, FuseParams())
    # the report's measure: the failing subsets get their reason, the one without kinect4 a value
    def one(d: dict[str, Skeletons]) -> Skeletons:
        return fuse(d, FuseParams()).fused

    res = leave_one_out(off, one, al, fuse_without=lambda d: fuse_others(d, FuseParams()))
    ref = leave_one_out(off, one, al)
    assert res.reasons == ref.reasons and set(res.reasons) == {"kinect1", "kinect2", "kinect3"}
    assert res.per_sensor["kinect4"] == ref.per_sensor["kinect4"] and np.isfinite(res.per_sensor["kinect4"])


@pytest.mark.parametrize("name", ["awf-paper", "average", "pairwise-variance"])
def test_report_measure_with_shared_fusions_equals_the_old_one(name: str) -> None:
    al = _session(5)
    targets = _session(5, seed=6)  # other joints to compare against, as the report's cleaned ones
    p = FuseParams(method=name)
    new = leave_one_out(al, lambda d: fuse(d, p).fused, targets, fuse_without=lambda d: fuse_others(d, p))
    old = leave_one_out(al, lambda d: fuse(d, p).fused, targets)
    assert new.per_sensor == old.per_sensor and new.n_joint_frames == old.n_joint_frames
    assert new.reasons == old.reasons and all(np.isfinite(v) for v in new.per_sensor.values())


def _old_awf_paper_variances(x: np.ndarray, valid: np.ndarray, floor: float) -> tuple[np.ndarray, int]:
    """methods.awf_paper_variances before the rewrite (np.sum over the axes, np.cumsum, the loop
    over pairs), the reference of its floats."""
    f, s, j, _ = x.shape
    xz = np.where(valid[..., None], x, 0.0)
    a, b = m.pairs(s)
    both = valid[:, a] & valid[:, b]
    terms = (valid.astype(np.float64), np.sum(xz * xz, axis=-1), both.astype(np.float64),
             np.sum(xz[:, a] * xz[:, b], axis=-1))
    mm, rii, ll, rij = [np.cumsum(t, axis=0) for t in terms]
    with np.errstate(invalid="ignore", divide="ignore"):
        rii = rii / mm
        rij = rij / ll
    defined = ll > 0
    rsum = np.zeros((f, s, j))
    rcnt = np.zeros((f, s, j))
    rz = np.where(defined, rij, 0.0)
    for q in range(a.size):
        rsum[:, a[q]] += rz[:, q]
        rsum[:, b[q]] += rz[:, q]
        rcnt[:, a[q]] += defined[:, q]
        rcnt[:, b[q]] += defined[:, q]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = rii - rsum / rcnt
    var[(mm == 0) | (rcnt == 0)] = np.nan
    low = np.isfinite(var) & (var < floor)
    return np.where(low, floor, var), int(np.count_nonzero(low & valid))


@pytest.mark.parametrize("n_sensors", [1, 2, 3, 5])
def test_awf_paper_variances_equal_the_old_code(n_sensors: int) -> None:
    rng = np.random.default_rng(n_sensors)
    x = rng.normal(1.0, 0.5, (300, n_sensors, 7, 3))
    valid = rng.random((300, n_sensors, 7)) > 0.2
    valid[:40, 0, 0] = False  # a sensor's joint unseen at the start: undefined variances
    x[~valid] = np.nan
    var, nf = m.awf_paper_variances(x, valid, 2e-1)
    ref, nref = _old_awf_paper_variances(x, valid, 2e-1)
    assert np.array_equal(var, ref, equal_nan=True) and nf == nref and (nf > 0 or n_sensors == 1)
    # in two chunks, the running sums carried: the same floats as well
    state: dict = {}
    v1, _ = m.awf_paper_variances(x[:120], valid[:120], 2e-1, state=state)
    v2, _ = m.awf_paper_variances(x[120:], valid[120:], 2e-1, state=state)
    assert np.array_equal(np.concatenate([v1, v2]), ref, equal_nan=True)


def test_loo_distance_equals_numpy_norm() -> None:
    al = _session(3)
    fused, held = fuse(al, FuseParams()).fused, al["kinect3"]
    d, n = loo_distance(fused, held)
    ok = held.valid & (held.state == 2) & np.isfinite(held.positions).all(axis=2) & fused.valid
    ref = np.linalg.norm(fused.positions - held.positions, axis=2)[ok]
    assert n == int(ok.sum()) > 0 and d == float(np.sqrt(np.mean(ref**2)))
