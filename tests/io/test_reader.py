"""kinlog.io.reader: which decode failures become one SchemaError naming the file and channel,
and which propagate (a bug is not reported as a bad file)."""

from __future__ import annotations

import pytest

from kinlog.errors import SchemaError
from kinlog.io import McapOut, Provenance, Recording, codec, read_infos, read_raw, reader
from kinlog.joints import KINECT_V2
from kinlog.schemas import kinlog_pb2 as pb
from kinlog.types import SensorInfo
from tests.conftest import make_raw


class DecodeError(Exception):
    """Not protobuf's: another library's error that only shares the name."""


@pytest.fixture
def good(tmp_path, rng):
    p = tmp_path / "raw.mcap"
    info = SensorInfo(sensor="kinect1", model="kinect_v2", serial="S1", nominal_rate_hz=30.0, joint_set=KINECT_V2)
    with McapOut(p, Provenance("simulate", "s")) as out:
        out.write_raw(make_raw("kinect1", 30, rng), info)
    return p


def _info_file(path, data: bytes) -> None:
    """An MCAP file with one /kinect/kinect1/info channel (kinlog.SensorInfo) holding ``data``."""
    from mcap.writer import Writer
    from mcap_protobuf.schema import register_schema

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        cid = w.register_channel(topic=codec.info_topic("kinect1"), message_encoding="protobuf",
                                 schema_id=register_schema(w, pb.SensorInfo))
        w.add_message(cid, log_time=1, data=data, publish_time=1)
        w.finish()


def test_message_that_does_not_decode_names_file_channel_and_type(tmp_path):
    p = tmp_path / "bad-info.mcap"
    _info_file(p, b"\xff\xff\xff")
    with pytest.raises(SchemaError, match=r"bad-info.mcap: a message on /kinect/kinect1/info does not decode "
                                          r"as kinlog.SensorInfo") as exc:
        read_infos(p)
    assert type(exc.value.__cause__).__module__ == "google.protobuf.message"


def test_decodable_message_reads(tmp_path):
    p = tmp_path / "info.mcap"
    _info_file(p, pb.SensorInfo(sensor="kinect1", joint_set="kinect_v2", nominal_rate_hz=15.0).SerializeToString())
    info = read_infos(p)["kinect1"]
    assert info.sensor == "kinect1" and info.nominal_rate_hz == 15.0


@pytest.mark.parametrize("error", [DecodeError, RuntimeError])
def test_a_bug_in_a_decoder_is_not_a_format_error(good, monkeypatch, error):
    """Another library's DecodeError (only the name is protobuf's) or any other bug propagates."""
    def broken(*_args, **_kw):
        raise error("a bug in the decode path")

    monkeypatch.setattr(codec, "decode_raw", broken)
    with pytest.raises(error, match="a bug in the decode path"):
        read_raw(good)


def test_foreign_decode_error_in_message_parsing_is_not_a_format_error(good, monkeypatch):
    class Broken:
        DESCRIPTOR = pb.SensorInfo.DESCRIPTOR

        @staticmethod
        def FromString(_data: bytes):  # noqa: N802 (protobuf's name)
            raise DecodeError("a bug in the decode path")

    monkeypatch.setitem(reader._PB_TYPES, "kinlog.SensorInfo", Broken)
    with pytest.raises(DecodeError, match="a bug in the decode path"):
        read_infos(good)


def test_foreign_decode_error_reading_the_stored_schema_propagates(good, monkeypatch):
    from google.protobuf import descriptor_pb2

    class Broken:
        @staticmethod
        def FromString(_data: bytes):  # noqa: N802 (protobuf's name)
            raise DecodeError("a bug in the decode path")

    monkeypatch.setattr(descriptor_pb2, "FileDescriptorSet", Broken)
    with pytest.raises(DecodeError, match="a bug in the decode path"):
        Recording(good)


def test_schema_data_that_is_no_descriptor_set_leaves_the_judgement_to_the_messages(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "odd-schema.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("kinlog.SensorInfo", "protobuf", b"\xff\xff\xff")
        cid = w.register_channel(topic=codec.info_topic("kinect1"), message_encoding="protobuf", schema_id=sid)
        w.add_message(cid, log_time=1, data=pb.SensorInfo(sensor="kinect1", joint_set="kinect_v2").SerializeToString(),
                      publish_time=1)
        w.finish()
    assert reader.Recording(p)._field_types[codec.info_topic("kinect1")] is None
    assert read_infos(p)["kinect1"].sensor == "kinect1"
