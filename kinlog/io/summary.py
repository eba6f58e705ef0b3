"""The summary section and metadata records of an MCAP file, parsed with ``struct``.

mcap's ``SeekingReader.get_summary`` reads the summary record by record through its pure-Python
stream reader (about 20 us a chunk index: a 1-hour session's file has ~30,000 of them, and a run
opens each file several times). ``parse`` reads the section in one ``read`` and unpacks it into
the same ``mcap.summary.Summary`` of the same record dataclasses, and the metadata records the
metadata indexes point at. Anything it does not expect (no summary, an attachment index, an
unknown opcode, a record that does not parse) gives ``None``: the caller then asks mcap's reader,
which raises what it raises.
"""

from __future__ import annotations

import struct
from typing import IO

from mcap.records import Channel, ChunkIndex, MetadataIndex, Schema, Statistics
from mcap.summary import Summary

_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary_start, summary_offset_start, summary_crc
_RECORD = struct.Struct("<BQ")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_CHUNK_INDEX = struct.Struct("<QQQQI")  # start, end, offset, length, message index offsets' bytes
_ID_OFFSET = struct.Struct("<HQ")
_U64_U32, _U64X2 = struct.Struct("<QI"), struct.Struct("<QQ")
_STATS = struct.Struct("<QHIIIIQQI")
_MAGIC = b"\x89MCAP0\r\n"


class _Bad(Exception):
    """A record this parser does not read: mcap's reader is asked instead."""


def _str(b: bytes, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(b, pos)
    end = pos + 4 + n
    if end > len(b):
        raise _Bad
    return b[pos + 4:end].decode(), end


def _map(b: bytes, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(b, pos)
    end, pos, out = pos + 4 + n, pos + 4, {}
    while pos < end:
        k, pos = _str(b, pos)
        out[k], pos = _str(b, pos)
    if pos != end:
        raise _Bad
    return out, end


def _chunk_index(b: bytes, pos: int) -> ChunkIndex:
    start, end, offset, length, n = _CHUNK_INDEX.unpack_from(b, pos)
    pos += _CHUNK_INDEX.size
    if n == 10:  # one channel (kinlog's chunks)
        cid, off = _ID_OFFSET.unpack_from(b, pos)
        offsets = {cid: off}
    else:
        offsets = dict(_ID_OFFSET.iter_unpack(b[pos:pos + n])) if n else {}
    mi_len, c_len = _U64_U32.unpack_from(b, pos + n)
    pos += n + 12
    compression = b[pos:pos + c_len].decode()
    comp_size, size = _U64X2.unpack_from(b, pos + c_len)
    # ChunkIndex's fields in their (alphabetical) order
    return ChunkIndex(length, offset, compression, comp_size, end, mi_len, offsets, start, size)


def _schema(b: bytes, pos: int) -> Schema:
    (sid,) = _U16.unpack_from(b, pos)
    name, pos = _str(b, pos + 2)
    encoding, pos = _str(b, pos)
    (n,) = _U32.unpack_from(b, pos)
    return Schema(id=sid, name=name, encoding=encoding, data=b[pos + 4:pos + 4 + n])


def _channel(b: bytes, pos: int) -> Channel:
    cid, schema_id = struct.unpack_from("<HH", b, pos)
    topic, pos = _str(b, pos + 4)
    encoding, pos = _str(b, pos)
    meta, _ = _map(b, pos)
    return Channel(id=cid, schema_id=schema_id, topic=topic, message_encoding=encoding, metadata=meta)


def _statistics(b: bytes, pos: int) -> Statistics:
    n_msg, n_schema, n_chan, n_att, n_meta, n_chunk, t0, t1, n = _STATS.unpack_from(b, pos)
    pos += _STATS.size
    counts = dict(_ID_OFFSET.iter_unpack(b[pos:pos + n]))
    return Statistics(message_count=n_msg, schema_count=n_schema, channel_count=n_chan, attachment_count=n_att,
                      metadata_count=n_meta, chunk_count=n_chunk, message_start_time=t0, message_end_time=t1,
                      channel_message_counts=counts)


def _records(section: bytes, summary: Summary) -> None:
    pos, n = 0, len(section)
    while pos < n:
        op, length = _RECORD.unpack_from(section, pos)
        body, pos = pos + 9, pos + 9 + length
        if pos > n:
            raise _Bad
        if op == 0x08:
            summary.chunk_indexes.append(_chunk_index(section, body))
        elif op == 0x03:
            s = _schema(section, body)
            summary.schemas[s.id] = s
        elif op == 0x04:
            c = _channel(section, body)
            summary.channels[c.id] = c
        elif op == 0x0B:
            summary.statistics = _statistics(section, body)
        elif op == 0x0D:
            offset, mlen = struct.unpack_from("<QQ", section, body)
            name, _ = _str(section, body + 16)
            summary.metadata_indexes.append(MetadataIndex(offset=offset, length=mlen, name=name))
        elif op != 0x0E:  # summary offsets are not kept; anything else is mcap's to read
            raise _Bad


def parse(fh: IO[bytes]) -> tuple[Summary, dict[str, dict[str, str]]] | None:
    """(Summary, metadata name -> record) of the MCAP file open in ``fh``, as mcap's
    ``get_summary`` and ``iter_metadata`` give them; None when mcap's reader must answer."""
    try:
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(size - _FOOTER.size - 8)
        tail = fh.read(_FOOTER.size + 8)
        op, length, start, _, _ = _FOOTER.unpack_from(tail)
        if op != 0x02 or length != 20 or tail[-8:] != _MAGIC or not 0 < start <= size - len(tail):
            return None
        fh.seek(start)
        section = fh.read(size - len(tail) - start)
        summary = Summary()
        _records(section, summary)
        meta: dict[str, dict[str, str]] = {}
        for mi in summary.metadata_indexes:
            fh.seek(mi.offset)
            rec = fh.read(mi.length)
            op, length = _RECORD.unpack_from(rec)
            if op != 0x0C or length + 9 != len(rec):
                return None
            name, pos = _str(rec, 9)
            meta[name], _ = _map(rec, pos)
        return summary, meta
    except (_Bad, struct.error, UnicodeDecodeError, ValueError, OSError):
        return None

