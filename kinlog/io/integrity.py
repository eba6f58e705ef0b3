"""Integrity checks of MCAP files: CRCs of the summary, the data section and every chunk.

An MCAP file carries three kinds of checksum: the footer's ``summary_crc`` (the summary
section: chunk indexes, statistics, channels), the DataEnd record's ``data_section_crc``
(every byte before it: chunks, schemas, channels, metadata) and each chunk's
``uncompressed_crc``. ``verify_file`` (in ``kinlog.io.peek``: no mcap import) checks the first
two (a zero CRC means "not written" and is skipped, as the MCAP spec says);
``iter_chunk_messages`` checks each chunk's as it is read. A failure is one InputError naming
the file and, for a chunk, its channels and time range, with ``kinlog recover``
as the way out (it keeps everything before the damage).
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Chunk, ChunkIndex, Message

from kinlog.errors import InputError
from kinlog.io.peek import file_key, recover_hint, verify_file
from kinlog.io.summary import parse as parse_summary

__all__ = ["READ_ERRORS", "file_key", "iter_chunk_messages", "read_summary", "recover_hint", "verify_file"]

# errors a damaged chunk can raise inside the mcap reader or its decompressors
try:
    import zstandard

    _DECOMPRESS_ERRORS: tuple[type[BaseException], ...] = (zstandard.ZstdError,)
except ImportError:  # pragma: no cover - mcap depends on zstandard
    _DECOMPRESS_ERRORS = ()
try:
    import lz4.frame  # noqa: F401 - only to know whether mcap can meet lz4 chunks

    _DECOMPRESS_ERRORS += (RuntimeError,)  # lz4.frame raises RuntimeError on bad data
except ImportError:  # pragma: no cover
    pass
READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError, ValueError, EOFError, OSError, struct.error, MemoryError, KeyError, UnicodeDecodeError,
    *_DECOMPRESS_ERRORS)


# (path, size, mtime, inode) -> (summary, metadata records) of files opened in this process,
# the most recent last; a run opens each file several times (provenance, freshness, reading)
_summaries: dict[tuple[str, int, int, int], tuple[Any, dict[str, dict[str, str]]]] = {}
_SUMMARIES_KEPT = 16


def read_summary(path: Path) -> tuple[Any, dict[str, dict[str, str]]]:
    """(mcap Summary or None, metadata name -> record) of an MCAP file, parsed once per
    unchanged file in this process (``file_key``). Raises what mcap's reader raises."""
    key = file_key(path)
    hit = _summaries.pop(key, None)
    if hit is None:
        with open(path, "rb") as fh:
            hit = parse_summary(fh)  # struct-parsed; None: a file it does not read, mcap's reader answers
            if hit is None:
                from mcap.reader import make_reader

                reader = make_reader(fh)
                summary = reader.get_summary()
                hit = (summary, {m.name: dict(m.metadata) for m in reader.iter_metadata()})
    _summaries[key] = hit
    while len(_summaries) > _SUMMARIES_KEPT:
        _summaries.pop(next(iter(_summaries)))
    return hit[0], {k: dict(v) for k, v in hit[1].items()}


def damaged_data_error(path: Path, fh: Any) -> InputError:
    """The error for a data section whose CRC does not match: the first chunk that fails its
    own check is named; otherwise the damage is outside the chunks."""
    from mcap.reader import make_reader

    try:
        fh.seek(0)
        summary = make_reader(fh).get_summary()
    except READ_ERRORS:
        summary = None
    if summary is not None:
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            try:
                _read_chunk(fh, ci)
            except InputError:
                raise
            except READ_ERRORS as err:
                return chunk_error(path, summary, ci, err)
    return InputError(f"{path}: corrupt MCAP (data section CRC mismatch outside the message chunks: a schema, "
                      f"channel, metadata or index record is damaged); {recover_hint(path)}")


def chunk_error(path: Path, summary: Any, ci: ChunkIndex, err: BaseException) -> InputError:
    topics = sorted(summary.channels[c].topic for c in ci.message_index_offsets if c in summary.channels)
    t0 = summary.statistics.message_start_time if summary.statistics else ci.message_start_time
    a, b = (ci.message_start_time - t0) / 1e9, (ci.message_end_time - t0) / 1e9
    what = type(err).__name__
    return InputError(f"{path}: corrupt chunk at byte {ci.chunk_start_offset} ({what}): channel "
                      f"{', '.join(topics) or '<none>'} from {a:.3f} s to {b:.3f} s of the recording "
                      f"(log time {ci.message_start_time}..{ci.message_end_time} ns); {recover_hint(path)}")


# (resolved path, chunk offset) -> times ``iter_chunk_messages`` decompressed and parsed that chunk
# in this process (what "each file is read once per run" counts; benchmarks and tests read it)
CHUNK_READS: Counter[tuple[str, int]] = Counter()


def _read_chunk(fh: Any, ci: ChunkIndex, wanted: set[int] | None = None) -> list[Message]:
    """The Message records of the chunk ``ci`` points at (of the channels in ``wanted``; all when
    None), its CRC checked."""
    from mcap.exceptions import EndOfFile

    fh.seek(ci.chunk_start_offset + 1 + 8)  # the record in one read (mcap's Chunk.read makes eight)
    rec = fh.read(max(0, ci.chunk_length - 9))
    if len(rec) < _CHUNK_HEAD.size:
        raise EndOfFile()
    start, end, size, crc, n = _CHUNK_HEAD.unpack_from(rec)
    pos = _CHUNK_HEAD.size + n
    if len(rec) < pos + 8:
        raise EndOfFile()
    (data_len,) = struct.unpack_from("<Q", rec, pos)
    if len(rec) < pos + 8 + data_len:
        raise EndOfFile()
    chunk = Chunk(compression=rec[_CHUNK_HEAD.size:pos].decode(), data=rec[pos + 8:pos + 8 + data_len],
                  message_start_time=start, message_end_time=end, uncompressed_crc=crc, uncompressed_size=size)
    return chunk_messages(chunk, wanted)


_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size and CRC, compression name length


_RECORD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_OP_MESSAGE = 0x05


def chunk_messages(chunk: Chunk, wanted: set[int] | None = None) -> list[Message]:
    """The Message records of a chunk, in their order, as ``mcap.stream_reader.breakup_chunk``
    with ``validate_crc=True`` reads them, but parsed with ``struct`` over the decompressed
    bytes (mcap's record-by-record stream reader was a seventh of a run's time) and only for
    the channels in ``wanted`` (all when None). Schema and channel records inside a chunk are
    skipped (the summary has them). Raises mcap's CRCValidationError, EndOfFile for a record
    cut short, UnsupportedCompressionError, or the decompressor's error."""
    from mcap.exceptions import EndOfFile

    data = _decompressed(chunk)
    out: list[Message] = []
    pos, n = 0, len(data)
    head, msg = _RECORD.size, _MESSAGE.size
    while pos < n:
        if pos + head > n:
            raise EndOfFile()
        op, length = _RECORD.unpack_from(data, pos)
        body, pos = pos + head, pos + head + length
        if pos > n:
            raise EndOfFile()
        if op != _OP_MESSAGE:
            continue
        if length < msg:
            raise EndOfFile()
        cid, seq, log_time, pub_time = _MESSAGE.unpack_from(data, body)
        if wanted is None or cid in wanted:
            out.append(Message(channel_id=cid, log_time=log_time, data=data[body + msg:pos], publish_time=pub_time,
                               sequence=seq))
    return out


def _decompressed(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed and CRC-checked as mcap's ``get_chunk_data_stream`` does
    (which is used for lz4 and raises UnsupportedCompressionError for an unknown compression)."""
    from mcap.stream_reader import CRCValidationError, get_chunk_data_stream

    if chunk.compression == "zstd":
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        stream, _ = get_chunk_data_stream(chunk, validate_crc=True)
        return bytes(stream.read(-1))
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return data


def iter_chunk_messages(path: Path, fh: Any, summary: Any, channel_ids: Iterable[int],
                        window: tuple[int, int] | None = None) -> Iterator[Message]:
    """Messages of the given channels, chunk by chunk in file order, each chunk's CRC checked.

    ``window`` = (start_ns, stop_ns): only messages with ``start_ns <= log_time < stop_ns``;
    chunks whose indexed time range lies outside it are not read. A chunk that fails (CRC,
    decompression, a record cut short) is one InputError naming its channels and time range.
    Files without chunk indexes are read linearly, CRCs checked.
    """
    wanted = set(channel_ids)
    lo, hi = window if window is not None else (-(1 << 63), 1 << 64)
    if not summary.chunk_indexes:
        from mcap.stream_reader import StreamReader

        fh.seek(0)
        try:
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, Message) and rec.channel_id in wanted and lo <= rec.log_time < hi:
                    yield rec
        except READ_ERRORS as err:
            raise InputError(f"{path}: corrupt MCAP data ({type(err).__name__}: {err}); {recover_hint(path)}") from err
        return
    counted = str(Path(path).resolve())
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if ci.message_index_offsets and not wanted.intersection(ci.message_index_offsets):
            continue
        if ci.message_end_time < lo or ci.message_start_time >= hi:
            continue
        CHUNK_READS[counted, ci.chunk_start_offset] += 1
        try:
            records = _read_chunk(fh, ci, wanted)
        except READ_ERRORS as err:
            raise chunk_error(path, summary, ci, err) from err
        if window is None:
            yield from records
        else:
            yield from (m for m in records if lo <= m.log_time < hi)
