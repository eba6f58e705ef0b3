"""Each bad input gets one clear line naming the file, a non-zero exit, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest
from mcap_protobuf.writer import Writer

from kinlog.errors import EmptyInputError, InputError, SchemaError
from kinlog.io import McapOut, Provenance, Recording, read_raw
from kinlog.schemas import kinlog_pb2 as pb
from tests.conftest import make_raw


def _kinlog(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "kinlog.cli", *args], capture_output=True, text=True)


@pytest.fixture
def good(tmp_path, rng):
    p = tmp_path / "raw.mcap"
    with McapOut(p, Provenance("simulate", "s")) as out:
        out.write_raw(make_raw("kinect1", 30, rng))
    return p


def _one_channel_file(path, messages: list[bytes], schema_data: bytes | None = None) -> None:
    """An MCAP file with one /kinect/kinect1/body channel (kinlog.BodyFrame, or the given
    descriptor set) holding ``messages`` as they are."""
    from mcap.writer import Writer as McapWriter
    from mcap_protobuf.schema import register_schema

    with open(path, "wb") as fh:
        w = McapWriter(fh)
        w.start()
        if schema_data is None:
            sid = register_schema(w, pb.BodyFrame)
        else:
            sid = w.register_schema("kinlog.BodyFrame", "protobuf", schema_data)
        cid = w.register_channel(topic="/kinect/kinect1/body", message_encoding="protobuf", schema_id=sid)
        for i, data in enumerate(messages):
            w.add_message(cid, log_time=i + 1, data=data, publish_time=i + 1)
        w.finish()


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="nope.mcap: file not found"):
        Recording(tmp_path / "nope.mcap")


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_text("hello, world\n")
    with pytest.raises(InputError, match="x.mcap: not an MCAP file"):
        Recording(p)


def test_truncated(tmp_path, good):
    data = good.read_bytes()
    for cut in (len(data) // 2, len(data) - 3, 20):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        with pytest.raises(InputError, match=f"cut{cut}.mcap: truncated"):
            read_raw(p)


def test_unknown_schema_channel(tmp_path):
    p = tmp_path / "other.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.write_message("/kinect/kinect1/body", pb.TruthBody(time_ns=1), log_time=1, publish_time=1)
        w.finish()
    with pytest.raises(SchemaError, match=r"other.mcap: channel /kinect/kinect1/body has schema 'kinlog.TruthBody'"):
        read_raw(p)


def test_no_body_channels(tmp_path):
    p = tmp_path / "nothing.mcap"
    with McapOut(p, Provenance("simulate", "s")):
        pass
    with pytest.raises(EmptyInputError, match="nothing.mcap: no /kinect/<sensor>/body channels"):
        read_raw(p)


def test_empty_channel(tmp_path):
    p = tmp_path / "empty.mcap"
    _one_channel_file(p, [])
    with pytest.raises(EmptyInputError, match=r"empty.mcap: channel /kinect/kinect1/body is empty"):
        read_raw(p)


@pytest.mark.slow
def test_cli_bad_inputs_one_line_nonzero(tmp_path, good):
    (tmp_path / "bad.mcap").write_text("nope")
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(good.read_bytes()[:500])
    for path, needle in ((tmp_path / "missing.mcap", "file not found"), (tmp_path / "bad.mcap", "not an MCAP"),
                         (trunc, "truncated")):
        r = _kinlog("info", str(path))
        assert r.returncode != 0
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0] and needle in lines[0]
        assert "Traceback" not in r.stderr


def test_cli_info_good(good):
    r = _kinlog("info", str(good))
    assert r.returncode == 0, r.stderr
    assert "/kinect/kinect1/body" in r.stdout and "30" in r.stdout and "simulate" in r.stdout


def test_channel_of_another_schema_version(tmp_path, rng):
    """A file whose stored BodyFrame schema has other field types (an older kinlog) is refused,
    not decoded into zeros."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    pb.DESCRIPTOR.CopyToProto(fds.file.add())
    for m in fds.file[0].message_type:
        if m.name == "BodyFrame":
            for f in m.field:
                if f.name == "host_time_ns":
                    f.type = descriptor_pb2.FieldDescriptorProto.TYPE_UINT64
    p = tmp_path / "old.mcap"
    _one_channel_file(p, [pb.BodyFrame(sensor="kinect1").SerializeToString()], fds.SerializeToString())
    with pytest.raises(SchemaError, match=r"old.mcap: channel /kinect/kinect1/body was written with another version"):
        read_raw(p)


def test_message_that_is_not_protobuf(tmp_path):
    p = tmp_path / "corrupt.mcap"
    _one_channel_file(p, [b"\xff\xff\xff"])
    with pytest.raises(SchemaError, match=r"corrupt.mcap: a message on /kinect/kinect1/body does not decode"):
        read_raw(p)
