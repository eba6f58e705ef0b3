"""kinlog.io.codec round trips on Hypothesis arrays: skeleton series with NaN (missing joints,
empty body slots), any float bit pattern, every tracking state, reason and correction, and
timestamps over the whole fixed64 range -> encode -> decode gives the arrays back bit for bit,
through kinlog's fixed layout and through messages protobuf itself serialized. A payload cut
short anywhere a field still follows is refused with one SchemaError naming the file."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from kinlog.errors import SchemaError
from kinlog.io import codec, read_skeletons
from kinlog.joints import AZURE_KINECT, KINECT_V2
from kinlog.schemas import kinlog_pb2 as pb
from kinlog.types import FusionWeights, RawBodies, Reason, Skeletons, TrackingState

SETTINGS = settings(max_examples=40, deadline=None)
T_MAX = 2**63 - 1  # fixed64 on the wire, int64 in the arrays: timestamps are never negative
names = st.text(st.characters(codec="utf-8", exclude_characters="/"), min_size=1, max_size=12)
frames_n = st.integers(1, 8)
joint_sets = st.sampled_from([KINECT_V2, AZURE_KINECT])
# every float64 bit pattern: NaN with any payload, +-inf, -0.0, subnormals
any_float = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True)
# a missing joint is NaN; the rest are any finite or infinite value
coord = st.one_of(st.just(np.nan), any_float)
states = st.sampled_from([int(s) for s in TrackingState])
reasons = st.sampled_from([int(r) for r in Reason])
corrections = st.integers(0, 255)  # Correction bit flags: the field carries any uint8


def _bits(a: np.ndarray) -> np.ndarray:
    """The array's bytes as unsigned integers: equality here is bit for bit (NaN payloads, -0.0)."""
    a = np.ascontiguousarray(a)
    return a.view({8: np.uint64, 4: np.uint32, 2: np.uint16, 1: np.uint8}[a.dtype.itemsize])


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(_bits(a), _bits(b))


def times(n: int) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.int64, n, elements=st.integers(0, T_MAX))


@st.composite
def skeletons(draw: st.DrawFn, sensor: str | None = None) -> Skeletons:
    """One Skeletons series, every field drawn independently (valid is not tied to finiteness:
    the codec carries what it is given)."""
    n, js = draw(frames_n), draw(joint_sets)
    nj = len(js)
    return Skeletons(
        sensor=sensor or draw(names), t_ns=draw(times(n)),
        positions=draw(hnp.arrays(np.float64, (n, nj, 3), elements=coord)),
        valid=draw(hnp.arrays(np.bool_, (n, nj))),
        reason=draw(hnp.arrays(np.uint8, (n, nj), elements=reasons)),
        state=draw(hnp.arrays(np.uint8, (n, nj), elements=states)),
        correction=draw(hnp.arrays(np.uint8, n, elements=corrections)),
        body_id=draw(hnp.arrays(np.uint64, n, elements=st.integers(0, 2**64 - 1))),
        frame=draw(names), joint_set=js,
    )


@st.composite
def raw_bodies(draw: st.DrawFn) -> RawBodies:
    """Padded multi-body frames: 0-3 bodies per frame, NaN and id 0 in the empty slots (as
    RawBodies documents), the widest frame fills every slot."""
    n, js = draw(frames_n), draw(joint_sets)
    nj = len(js)
    count = draw(hnp.arrays(np.int16, n, elements=st.integers(0, 3)))
    mb = int(count.max())
    pos = draw(hnp.arrays(np.float64, (n, mb, nj, 3), elements=coord))
    state = draw(hnp.arrays(np.uint8, (n, mb, nj), elements=states))
    bid = draw(hnp.arrays(np.uint64, (n, mb), elements=st.integers(0, 2**64 - 1)))
    empty = np.arange(mb)[None, :] >= count[:, None]
    pos[empty] = np.nan
    state[empty] = 0
    bid[empty] = 0
    return RawBodies(draw(names), draw(times(n)), draw(times(n)), count, bid, pos, state, js)


def _clean_body_pb(sk: Skeletons, f: int) -> pb.CleanBody:
    """Frame ``f`` as protobuf's own serializer writes it (zero fields omitted: another layout)."""
    return pb.CleanBody(
        sensor=sk.sensor, time_ns=int(sk.t_ns[f]), body_id=int(sk.body_id[f]), frame_id=sk.frame,
        joint_set=sk.joint_set.name, position=sk.positions[f].ravel(), valid=sk.valid[f].astype(np.uint8).tobytes(),
        reason=sk.reason[f].tobytes(), tracking_state=sk.state[f].tobytes(), correction=int(sk.correction[f]))


SKELETON_FIELDS = ("t_ns", "positions", "valid", "reason", "state", "correction", "body_id")


def _assert_skeletons_equal(got: Skeletons, want: Skeletons) -> None:
    for name in SKELETON_FIELDS:
        assert _same(getattr(got, name), getattr(want, name)), name
    assert (got.sensor, got.frame, got.joint_set) == (want.sensor, want.frame, want.joint_set)


@SETTINGS
@given(sk=skeletons())
def test_skeletons_round_trip_bit_for_bit(sk: Skeletons) -> None:
    enc = codec.encode_skeletons(sk)
    assert [t for t, _ in enc] == sk.t_ns.tolist()
    _assert_skeletons_equal(codec.decode_skeletons(sk.sensor, [d for _, d in enc]), sk)


@SETTINGS
@given(sk=skeletons())
def test_skeletons_from_another_protobuf_writer_decode_the_same(sk: Skeletons) -> None:
    foreign = [_clean_body_pb(sk, f).SerializeToString() for f in range(sk.n_frames)]
    _assert_skeletons_equal(codec.decode_skeletons(sk.sensor, foreign), sk)


@SETTINGS
@given(raw=raw_bodies())
def test_raw_round_trip_bit_for_bit(raw: RawBodies) -> None:
    enc = codec.encode_raw(raw)
    assert [t for t, _ in enc] == raw.t_ns.tolist()  # log time = host time
    got = codec.decode_raw(raw.sensor, [d for _, d in enc])
    for name in ("t_ns", "device_t_ns", "body_count", "body_id", "positions", "state"):
        assert _same(getattr(got, name), getattr(raw, name)), name
    assert got.joint_set == raw.joint_set


@SETTINGS
@given(sk=skeletons(sensor="fused"), method=names, data=st.data())
def test_fused_round_trip_bit_for_bit(sk: Skeletons, method: str, data: st.DataObject) -> None:
    ns = data.draw(hnp.arrays(np.uint8, sk.valid.shape))
    got, got_method, got_ns = codec.decode_fused([d for _, d in codec.encode_fused(sk, method, ns)])
    assert got_method == method and _same(got_ns, ns)
    for name in ("t_ns", "positions", "valid"):
        assert _same(getattr(got, name), getattr(sk, name)), name
    assert (got.frame, got.joint_set) == (sk.frame, sk.joint_set)


@SETTINGS
@given(sensors=st.lists(names, min_size=1, max_size=4, unique=True), n=frames_n,
       nj=st.sampled_from([len(KINECT_V2), len(AZURE_KINECT)]),
       data=st.data())
def test_weights_round_trip_bit_for_bit(sensors: list[str], n: int, nj: int, data: st.DataObject) -> None:
    shape = (n, len(sensors), nj)
    w = FusionWeights(tuple(sensors), data.draw(times(n)), data.draw(hnp.arrays(np.float64, shape, elements=any_float)),
                      data.draw(hnp.arrays(np.float64, shape, elements=coord)))
    got = codec.decode_weights([d for _, d in codec.encode_weights(w)])
    assert got.sensors == w.sensors
    for name in ("t_ns", "weights", "variances"):
        assert _same(getattr(got, name), getattr(w, name)), name


def _clean_file(path, datas: list[bytes]) -> None:
    """An MCAP with one /clean/kinect1/body channel (kinlog.CleanBody) holding ``datas`` as they are."""
    from mcap.writer import Writer as McapWriter
    from mcap_protobuf.schema import register_schema

    with open(path, "wb") as fh:
        w = McapWriter(fh)
        w.start()
        cid = w.register_channel(topic="/clean/kinect1/body", message_encoding="protobuf",
                                 schema_id=register_schema(w, pb.CleanBody))
        for i, d in enumerate(datas):
            w.add_message(cid, log_time=i + 1, data=d, publish_time=i + 1)
        w.finish()


@settings(max_examples=30, deadline=None)
@given(sk=skeletons(sensor="kinect1"), data=st.data())
def test_a_payload_cut_short_is_one_schema_error_naming_the_file(tmp_path_factory, sk: Skeletons,
                                                                 data: st.DataObject) -> None:
    """Cut one message anywhere before its last field (the 5-byte fixed32 correction, which
    protobuf may legally omit): a field is then missing or truncated, which the reader must
    refuse, never decode into shifted or zero-filled arrays."""
    # plausible values in time order, so only the cut can be what the reader refuses
    sk = dataclasses.replace(sk, t_ns=np.sort(sk.t_ns), positions=np.clip(np.nan_to_num(sk.positions), -1.0, 1.0))
    datas = [d for _, d in codec.encode_skeletons(sk)]
    f = data.draw(st.integers(0, sk.n_frames - 1), label="frame")
    cut = data.draw(st.integers(0, len(datas[f]) - 6), label="cut")
    datas[f] = datas[f][:cut]
    path = tmp_path_factory.mktemp("cut") / "cut.mcap"
    _clean_file(path, datas)
    with pytest.raises(SchemaError, match=r"cut\.mcap"):
        read_skeletons(path, "clean")


@SETTINGS
@given(sk=skeletons(sensor="kinect1"), data=st.data())
def test_wrong_joint_count_names_the_source_and_frame(sk: Skeletons, data: st.DataObject) -> None:
    f = data.draw(st.integers(0, sk.n_frames - 1), label="frame")
    k = data.draw(st.integers(0, 3 * sk.n_joints + 6).filter(lambda k: k != 3 * sk.n_joints), label="coordinates")
    msgs = [_clean_body_pb(sk, i) for i in range(sk.n_frames)]
    del msgs[f].position[:]
    msgs[f].position.extend([0.5] * k)
    expected = rf"^src\.mcap: kinect1 frame {f} has {k} coordinates, expected {3 * sk.n_joints}$"
    with pytest.raises(SchemaError, match=expected):
        codec.decode_skeletons("kinect1", [m.SerializeToString() for m in msgs], "src.mcap")
