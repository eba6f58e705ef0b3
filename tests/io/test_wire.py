"""Whole-series encoding: bytes are ordinary protobuf, and messages from any protobuf writer
(which omits zero-valued fields, so the fixed layout does not match) decode the same way."""

from __future__ import annotations

import numpy as np

from kinlog.io import codec, wire
from kinlog.schemas import kinlog_pb2 as pb
from kinlog.types import Skeletons
from tests.conftest import make_raw


def test_varint_matches_protobuf():
    for n in (1, 127, 128, 300, 2**21, 2**32 - 1):
        data = pb.Calibration(n_pairs=n).SerializeToString()  # uint32 field 10: tag 0x50, varint
        assert data == wire.tag(10, wire.WT_VARINT) + wire.varint(n)
    assert wire.varint(300) == b"\xac\x02"


def test_layout_bytes_are_what_protobuf_parses(rng):
    raw = make_raw("kinect2", 12, rng, bodies=2)
    for (t, data), f in zip(codec.encode_raw(raw), range(raw.n_frames), strict=True):
        m = pb.BodyFrame.FromString(data)
        assert m.host_time_ns == t == raw.t_ns[f] and m.device_time_ns == raw.device_t_ns[f]
        assert len(m.bodies) == raw.body_count[f]
        for b, body in enumerate(m.bodies):
            np.testing.assert_array_equal(np.array(body.position), raw.positions[f, b].ravel())
            assert body.body_id == raw.body_id[f, b]
            assert body.tracking_state == raw.state[f, b].tobytes()


def test_fallback_for_messages_of_another_writer(rng):
    n = 15
    pos = rng.normal(size=(n, 25, 3))
    pos[2, 3] = np.nan
    sk = Skeletons.from_positions("kinect1", np.arange(n, dtype=np.int64) * 7, pos, "kinect1")
    # protobuf's own serializer omits the zero body_id / correction fields: another layout
    foreign = [pb.CleanBody(sensor="kinect1", time_ns=int(sk.t_ns[f]), frame_id="kinect1", joint_set="kinect_v2",
                            position=sk.positions[f].ravel(), valid=sk.valid[f].astype(np.uint8).tobytes(),
                            reason=sk.reason[f].tobytes(), tracking_state=sk.state[f].tobytes()).SerializeToString()
               for f in range(n)]
    ours = [d for _, d in codec.encode_skeletons(sk)]
    assert len(foreign[0]) != len(ours[0])
    a = codec.decode_skeletons("kinect1", foreign)
    b = codec.decode_skeletons("kinect1", ours)
    for name in ("t_ns", "valid", "reason", "state", "correction", "body_id"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.positions, b.positions)


def test_layout_rejects_a_changed_constant():
    lay = wire.Layout([*wire.string_field(1, "kinect1"), *wire.fixed64_field(2, "t")])
    msgs = lay.encode(3, t=np.array([1, 2, 3], dtype=np.uint64))
    assert lay.decode(msgs)["t"].tolist() == [1, 2, 3]
    other = wire.Layout([*wire.string_field(1, "kinect2"), *wire.fixed64_field(2, "t")])
    assert other.decode(msgs) is None
    assert lay.decode([msgs[0][:-1]]) is None
