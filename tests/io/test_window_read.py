"""Reading a time window of a recording (``window=(start_ns, stop_ns)``): exactly the frames
logged in [start_ns, stop_ns), the same values as slicing the whole read, and the chunks
outside the window are not read."""

from __future__ import annotations

import numpy as np

from kinlog.io import McapOut, Provenance, Recording, integrity, read_fused, read_raw, read_skeletons, read_weights
from kinlog.types import FusionWeights, Skeletons
from tests.conftest import make_raw

T0 = 1_700_000_000_000_000_000


def _session(tmp_path, rng):
    n, j = 900, 25  # 30 s at 30 Hz: 30 one-second chunks per channel
    t = T0 + np.arange(n, dtype=np.int64) * 33_333_333
    pos = rng.normal(0.0, 1.0, size=(n, j, 3))
    pos[rng.random((n, j)) < 0.1] = np.nan
    sk = {s: Skeletons.from_positions(s, t, pos + k, frame="kinect1") for k, s in enumerate(("kinect1", "kinect2"))}
    path = tmp_path / "aligned.mcap"
    with McapOut(path, Provenance("align", "session-1")) as out:
        for s in sk.values():
            out.write_skeletons("aligned", s)
        out.write_fused(sk["kinect1"], "median", np.ones((n, j), dtype=np.uint8))
        out.write_weights(FusionWeights(sensors=("kinect1", "kinect2"), t_ns=t, weights=rng.random((n, 2, j)),
                                        variances=rng.random((n, 2, j))))
    return path, t, sk


def test_window_is_the_slice_of_the_whole(tmp_path, rng):
    path, t, sk = _session(tmp_path, rng)
    lo, hi = int(t[100]) + 1, int(t[400])  # frame 100 is before the window, 400 is its first frame after
    part = read_skeletons(path, "aligned", window=(lo, hi))
    for s, whole in sk.items():
        got = part[s]
        assert got.n_frames == 299  # frames 101..399
        np.testing.assert_array_equal(got.t_ns, whole.t_ns[101:400])
        np.testing.assert_array_equal(got.positions, whole.positions[101:400])
        np.testing.assert_array_equal(got.valid, whole.valid[101:400])
    fused, _m, ns = read_fused(path, window=(lo, hi))
    np.testing.assert_array_equal(fused.t_ns, t[101:400])
    assert ns.shape == (299, 25)


def test_window_outside_the_recording_is_empty(tmp_path, rng):
    path, t, _sk = _session(tmp_path, rng)
    got = read_skeletons(path, "aligned", window=(int(t[-1]) + 1, int(t[-1]) + 10**9))
    assert {s: g.n_frames for s, g in got.items()} == {"kinect1": 0, "kinect2": 0}
    w = read_weights(path, window=(int(t[-1]) + 1, int(t[-1]) + 10**9))
    assert w.t_ns.shape == (0,) and w.weights.shape[0] == 0 and w.variances.shape[0] == 0
    inside = read_weights(path, window=(int(t[10]), int(t[20])))
    assert inside.weights.shape == (10, 2, 25) and inside.sensors == ("kinect1", "kinect2")


def test_window_reads_only_its_chunks(tmp_path, rng, monkeypatch):
    path, t, _sk = _session(tmp_path, rng)
    seen: list[int] = []
    real = integrity._read_chunk

    def counting(fh, ci, wanted=None):
        seen.append(ci.chunk_start_offset)
        return real(fh, ci, wanted)

    monkeypatch.setattr(integrity, "_read_chunk", counting)
    rec = Recording(path)
    rec.raw_messages(["/aligned/kinect1/body"], window=(int(t[0]), int(t[0]) + 2_500_000_000))
    few = len(seen)
    seen.clear()
    rec.raw_messages(["/aligned/kinect1/body"])
    assert few == 3  # seconds 0, 1 and 2 of one channel
    assert len(seen) == 30


def test_raw_window(tmp_path, rng):
    raw = make_raw("kinect1", 200, rng, bodies=2)
    path = tmp_path / "raw.mcap"
    with McapOut(path, Provenance("simulate", "session-1")) as out:
        out.write_raw(raw)
    lo, hi = int(raw.t_ns[50]), int(raw.t_ns[120])
    got = read_raw(path, window=(lo, hi))["kinect1"]
    np.testing.assert_array_equal(got.t_ns, raw.t_ns[50:120])
    np.testing.assert_array_equal(got.positions, raw.positions[50:120])
