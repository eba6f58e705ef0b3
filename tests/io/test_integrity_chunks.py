"""``kinlog.io.integrity.chunk_messages`` (the struct parser of a chunk's records) against
mcap's own ``breakup_chunk``, for every compression, and its errors on damaged chunks."""

from __future__ import annotations

import dataclasses
import io

import pytest
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import CRCValidationError, breakup_chunk
from mcap.writer import CompressionType, Writer

from kinlog.io.integrity import READ_ERRORS, chunk_messages


def _chunks(compression: CompressionType) -> list[Chunk]:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=400, compression=compression, enable_crcs=True)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    a = w.register_channel("/a", "json", sid)
    b = w.register_channel("/b", "json", sid)
    for i in range(60):  # several chunks, both channels in each, data of varying length
        w.add_message(a if i % 3 else b, log_time=1000 + 7 * i, data=b"x" * (i % 11), publish_time=2000 + i,
                      sequence=i)
    w.finish()
    data = buf.getvalue()
    summary = make_reader(io.BytesIO(data)).get_summary()
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        fh = io.BytesIO(data)
        fh.seek(ci.chunk_start_offset + 9)
        out.append(Chunk.read(ReadDataStream(fh)))
    return out


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
def test_same_messages_as_mcap(compression):
    chunks = _chunks(compression)
    assert len(chunks) > 3
    n = 0
    for chunk in chunks:
        want = [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        assert chunk_messages(chunk) == want
        assert chunk_messages(chunk, {1}) == [m for m in want if m.channel_id == 1]
        n += len(want)
    assert n == 60


def test_crc_mismatch_and_cut_records():
    chunk = _chunks(CompressionType.NONE)[1]
    flipped = bytearray(chunk.data)
    flipped[-1] ^= 0xFF
    with pytest.raises(CRCValidationError):
        chunk_messages(dataclasses.replace(chunk, data=bytes(flipped)))
    cut = dataclasses.replace(chunk, data=chunk.data[:-3], uncompressed_crc=0)  # no CRC to catch it
    with pytest.raises(EndOfFile):
        chunk_messages(cut)
    with pytest.raises(READ_ERRORS):
        chunk_messages(dataclasses.replace(_chunks(CompressionType.ZSTD)[0], data=b"\x00" * 20))


def test_summary_parsed_once_per_unchanged_file(tmp_path):
    import os

    from kinlog.io import integrity

    def write(path, n):
        with open(path, "wb") as fh:
            w = Writer(fh)
            w.start()
            sid = w.register_schema("s", "jsonschema", b"{}")
            c = w.register_channel("/a", "json", sid)
            for i in range(n):
                w.add_message(c, log_time=i, data=b"{}", publish_time=i)
            w.add_metadata("m", {"n": str(n)})
            w.finish()

    p = tmp_path / "a.mcap"
    write(p, 3)
    s1, m1 = integrity.read_summary(p)
    s2, m2 = integrity.read_summary(p)
    assert s1 is s2 and s1.statistics.message_count == 3 and m1 == m2 == {"m": {"n": "3"}}
    m2["m"]["n"] = "changed"  # the caller's copy: the cache keeps its own
    assert integrity.read_summary(p)[1] == {"m": {"n": "3"}}
    tmp = tmp_path / "b.mcap"
    write(tmp, 5)
    os.replace(tmp, p)  # replaced (as kinlog's atomic writes do): parsed again
    s3, m3 = integrity.read_summary(p)
    assert s3.statistics.message_count == 5 and m3 == {"m": {"n": "5"}}
