"""McapOut encodes long series block by block (``kinlog.io.writer.BLOCK_FRAMES``): the file is
byte for byte the one a single whole-series encoding writes."""

from __future__ import annotations

import numpy as np

from kinlog.io import McapOut, Provenance, read_fused, read_skeletons, read_weights
from kinlog.io import writer as writer_mod
from kinlog.types import FusionWeights, Skeletons


def _write(path, sk, fused, ns, w):
    with McapOut(path, Provenance("fuse", "session-1")) as out:
        out.write_skeletons("aligned", sk)
        out.write_fused(fused, "kinlog", ns)
        out.write_weights(w)


def test_blocks_write_the_same_bytes(tmp_path, monkeypatch):
    rng = np.random.default_rng(4)
    n, j = 250, 25
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 33_333_333
    pos = rng.normal(0.0, 1.0, size=(n, j, 3))
    pos[rng.random((n, j)) < 0.1] = np.nan
    sk = Skeletons.from_positions("kinect2", t, pos, frame="kinect3")
    fused = Skeletons.from_positions("fused", t, pos[:, ::-1].copy(), frame="kinect3")
    ns = rng.integers(0, 6, size=(n, j)).astype(np.uint8)
    w = FusionWeights(sensors=("kinect1", "kinect2"), t_ns=t, weights=rng.random((n, 2, j)),
                      variances=rng.random((n, 2, j)))
    _write(tmp_path / "whole.mcap", sk, fused, ns, w)
    monkeypatch.setattr(writer_mod, "BLOCK_FRAMES", 7)  # 250 frames: 35 full blocks and a part
    _write(tmp_path / "blocks.mcap", sk, fused, ns, w)
    assert (tmp_path / "blocks.mcap").read_bytes() == (tmp_path / "whole.mcap").read_bytes()
    back = read_skeletons(tmp_path / "blocks.mcap", "aligned")["kinect2"]
    np.testing.assert_array_equal(back.positions, sk.positions)
    f, _method, ns_back = read_fused(tmp_path / "blocks.mcap")
    np.testing.assert_array_equal(f.positions, fused.positions)
    np.testing.assert_array_equal(ns_back, ns)
    np.testing.assert_array_equal(read_weights(tmp_path / "blocks.mcap").weights, w.weights)
