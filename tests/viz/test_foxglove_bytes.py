"""The whole-series encoder of /foxglove/scene (``kinlog.viz.foxglove.scene_bytes``) gives the
bytes protobuf gives for ``scene_updates``' messages, in the cases where the encoder takes
another path: zero coordinates, missing joints, frames without joints, shared frame times."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.viz.level import IDENTITY, Level

fx = pytest.importorskip("kinlog.viz.foxglove")
pytest.importorskip("foxglove_schemas_protobuf")


def _skeleton(name, rng, n=40, j=6, t0=0, color=(255, 0, 128, 255)):
    pos = rng.normal(0.0, 1.0, size=(n, j, 3))
    valid = rng.random((n, j)) > 0.2
    valid[3] = False  # a frame with no valid joint: no entity
    valid[4, 1:] = False  # one joint: spheres, no bone
    pos[5, 2, 1] = 0.0  # a zero coordinate (protobuf omits it): the protobuf path
    pos[6, 0, 0] = -0.0  # a negative zero is written by protobuf
    pos[7, 1] = np.nan  # NaN where valid: dropped as in scene_updates
    valid[5, 2] = valid[6, 0] = valid[7, 1] = valid[7, 0] = True
    t = t0 + np.arange(n, dtype=np.int64) * 33_333_333 + 1_700_000_000_000_000_000
    return fx.SceneSkeleton(name, t, pos, valid, color)


@pytest.mark.parametrize("level", [IDENTITY, Level(np.eye(3)[[1, 2, 0]], np.array([0.0, 0.5, -1.0]), "test")])
def test_scene_bytes_equal_protobuf_serialization(level):
    rng = np.random.default_rng(3)
    bones = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [1, 5]])
    # two sensors on the same timeline (their entities share SceneUpdates), one shifted
    sks = [_skeleton("kinect1", rng), _skeleton("kinect2", rng, color=(0, 0, 0, 0)),
           _skeleton("fused", rng, t0=11)]
    want = [(t, m.SerializeToString(deterministic=True)) for t, m in fx.scene_updates(sks, bones, level)]
    got = fx.scene_bytes(sks, bones, level)
    assert [t for t, _ in got] == [t for t, _ in want]
    assert len(got) == 2 * 39  # 40 frames, one without joints, the fused skeleton at its own times
    for (t, a), (_, b) in zip(got, want, strict=True):
        assert a == b, t


def test_scene_bytes_decode_to_the_geometry():
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    pos = np.array([[[1.0, 2.0, 3.0], [1.0, 1.0, 3.0], [np.nan] * 3]])
    sk = fx.SceneSkeleton("kinect1", np.array([10]), pos, np.array([[True, True, False]]), (255, 0, 0, 255))
    ((t, data),) = fx.scene_bytes([sk], np.array([[0, 1], [1, 2]]), IDENTITY)
    ent = SceneUpdate.FromString(data).entities[0]
    assert t == 10 and ent.timestamp.ToNanoseconds() == 10 and ent.id == "kinect1"
    assert [(s.pose.position.x, s.pose.position.y, s.pose.position.z) for s in ent.spheres] == [(3.0, 1.0, 2.0),
                                                                                                   (3.0, 1.0, 1.0)]
    assert [(p.x, p.y, p.z) for p in ent.lines[0].points] == [(3.0, 1.0, 2.0), (3.0, 1.0, 1.0)]


def test_scene_bytes_varint_edges_equal_protobuf():
    """Times whose seconds or nanoseconds are zero (protobuf omits the field), a negative time,
    and entities long enough for 3-byte length varints give protobuf's bytes too."""
    rng = np.random.default_rng(8)
    j = 300  # 300 spheres and 598 line points: an entity of ~40 kB
    t = np.array([-3, 0, 5, 1_000_000_000, 2_000_000_005, 127, 128, 16_384], dtype=np.int64)
    pos = rng.normal(0.0, 1.0, size=(t.size, j, 3))
    valid = np.ones((t.size, j), dtype=bool)
    valid[6, 5:] = False  # a short entity among long ones
    bones = np.stack([np.arange(j - 1), np.arange(1, j)], axis=1)
    sks = [fx.SceneSkeleton("a", t, pos, valid, (1, 2, 3, 4)), fx.SceneSkeleton("b", t[::-1].copy(), pos, valid,
                                                                                 (9, 8, 7, 6))]
    want = [(tt, m.SerializeToString(deterministic=True)) for tt, m in fx.scene_updates(sks, bones, IDENTITY)]
    got = fx.scene_bytes(sks, bones, IDENTITY)
    assert len(got) == t.size and len(got[1][1]) > 2 * 16_384
    assert got == want
