"""arrays -> MCAP -> arrays: bit-exact, NaN preserved, for every message kind."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from kinlog.io import (
    McapOut,
    Provenance,
    read_calibrations,
    read_fused,
    read_infos,
    read_raw,
    read_skeletons,
    read_weights,
)
from kinlog.types import (
    Calibration,
    FusionWeights,
    RigidTransform,
    SensorInfo,
    Skeletons,
)
from tests.conftest import make_raw


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


def _prov() -> Provenance:
    return Provenance("simulate", "sess-1")


def test_raw_roundtrip_bit_exact(tmp_path, rng):
    raws = {s: make_raw(s, 40, rng, bodies=2) for s in ("kinect1", "kinect2")}
    path = tmp_path / "raw.mcap"
    with McapOut(path, _prov()) as out:
        for r in raws.values():
            out.write_raw(r, SensorInfo(r.sensor, serial="X1"))
    back = read_raw(path)
    assert sorted(back) == ["kinect1", "kinect2"]
    for s, r in raws.items():
        b = back[s]
        mb = b.max_bodies
        assert mb == int(r.body_count.max())
        for name in ("t_ns", "device_t_ns", "body_count"):
            assert _same(getattr(b, name), getattr(r, name)), name
        assert _same(b.positions, r.positions[:, :mb])
        assert _same(b.state, r.state[:, :mb])
        assert _same(b.body_id, r.body_id[:, :mb])
    infos = read_infos(path)
    assert infos["kinect2"].serial == "X1"


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 30),
    data=st.data(),
)
def test_skeletons_roundtrip_property(tmp_path_factory, n, data):
    seed = data.draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # within what a sensor can report (|x| <= 20 m; the reader refuses more, test_integrity.py)
    pos = np.clip(rng.normal(size=(n, 25, 3)) * 10.0 ** rng.integers(-3, 2), -20.0, 20.0)
    special = rng.random((n, 25, 3))
    pos[special < 0.05] = np.nan
    pos[(special > 0.05) & (special < 0.07)] = 0.0
    pos[(special > 0.07) & (special < 0.08)] = -0.0
    sk = Skeletons(
        sensor="kinect4", t_ns=np.sort(rng.integers(0, 2**62, n)).astype(np.int64), positions=pos,
        valid=(rng.random((n, 25)) < 0.8) & np.isfinite(pos).all(axis=2),
        reason=rng.integers(0, 12, (n, 25)).astype(np.uint8),
        state=rng.integers(0, 3, (n, 25)).astype(np.uint8), correction=rng.integers(0, 16, n).astype(np.uint8),
        body_id=rng.integers(0, 2**63, n, dtype=np.uint64), frame="kinect3",
    )
    path = tmp_path_factory.mktemp("rt") / "clean.mcap"
    with McapOut(path, Provenance("clean", "s")) as out:
        out.write_skeletons("clean", sk)
    b = read_skeletons(path, "clean")["kinect4"]
    for name in ("t_ns", "positions", "valid", "reason", "state", "correction", "body_id"):
        assert _same(getattr(b, name), getattr(sk, name)), name
    # signed zero survives too (bit-exact, not just ==)
    assert np.array_equal(np.signbit(b.positions), np.signbit(sk.positions))
    assert b.frame == "kinect3"


def test_fused_weights_calibration_roundtrip(tmp_path, rng):
    n = 20
    pos = rng.normal(size=(n, 25, 3))
    pos[3, 4] = np.nan
    fused = Skeletons.from_positions("fused", np.arange(n, dtype=np.int64) * 10, pos, "kinect3")
    ns = rng.integers(0, 6, (n, 25)).astype(np.uint8)
    w = FusionWeights(("kinect1", "kinect2"), fused.t_ns, rng.random((n, 2, 25)), rng.random((n, 2, 25)))
    w.variances[0, 0, 0] = np.nan
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_rotvec([0.1, -0.4, 0.2]).as_matrix()
    cal = Calibration("kinect1", "kinect3", RigidTransform(rot, np.array([1.0, 2.0, -0.5])),
                      rng.random(25), "tls-irls", clock_offset_ns=-12_345_678, clock_drift=4e-5,
                      clock_offset_std_ns=210.0, mirrored=True, n_pairs=999, extra={"iters": 7.0})
    path = tmp_path / "fused.mcap"
    with McapOut(path, Provenance("fuse", "s")) as out:
        out.write_fused(fused, "kinlog", ns)
        out.write_weights(w)
        out.write_calibration(cal, 0)
    f, method, ns2 = read_fused(path)
    assert method == "kinlog"
    assert _same(f.positions, fused.positions) and _same(f.valid, fused.valid) and _same(ns2, ns)
    w2 = read_weights(path)
    assert w2.sensors == w.sensors and _same(w2.weights, w.weights) and _same(w2.variances, w.variances)
    c2 = read_calibrations(path)["kinect1"]
    np.testing.assert_allclose(c2.transform.rotation, rot, atol=1e-12)
    np.testing.assert_array_equal(c2.transform.translation, [1.0, 2.0, -0.5])
    assert (c2.clock_offset_ns, c2.clock_drift, c2.mirrored, c2.n_pairs) == (-12_345_678, 4e-5, True, 999)
    assert c2.extra == {"iters": 7.0}
    assert _same(c2.rms_residual_m, cal.rms_residual_m)
