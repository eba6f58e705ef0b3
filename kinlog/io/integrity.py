"""Integrity checks of MCAP files: CRCs of the summary, the data section and every chunk.

An MCAP file carries three kinds of checksum: the footer's ``summary_crc`` (the summary
section: chunk indexes, statistics, channels), the DataEnd record's ``data_section_crc``
(every byte before it: chunks, schemas, channels, metadata) and each chunk's
``uncompressed_crc``. ``verify_file`` checks the first two (a zero CRC means "not written"
and is skipped, as the MCAP spec says); ``iter_chunk_messages`` checks each chunk's as it is
read. A failure is one InputError naming the file and, for a chunk, its channels and time
range, with ``kinlog recover`` as the way out (it keeps everything before the damage).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Chunk, ChunkIndex, Message
from mcap.stream_reader import breakup_chunk

from kinlog.errors import InputError

_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset_start, summary_crc
_DATA_END = struct.Struct("<BQI")  # opcode, record length, data_section_crc
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F
_BLOCK = 1 << 22

# (path, size, mtime, inode) of files already verified in this process: a run opens the same
# file several times (provenance, freshness, reading) and it does not change in between
_verified: set[tuple[str, int, int, int]] = set()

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


def recover_hint(path: Path) -> str:
    return f"`kinlog recover {path} FIXED.mcap` keeps every intact chunk"


def _crc_of_range(fh: Any, start: int, stop: int) -> int:
    fh.seek(start)
    crc, left = 0, stop - start
    while left > 0:
        block = fh.read(min(_BLOCK, left))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc


def verify_file(path: str | Path) -> None:
    """Check the footer, the summary CRC and the data-section CRC of an MCAP file.

    Raises InputError naming the file (and the damaged chunk's channels and time range when
    the data section is damaged inside a chunk). Files already verified unchanged in this
    process are not read again.
    """
    path = Path(path)
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
    if key in _verified:
        return
    size = st.st_size
    with open(path, "rb") as fh:
        if size < 8 + _FOOTER.size + 8:
            raise InputError(f"{path}: too short to be a complete MCAP file; {recover_hint(path)}")
        fh.seek(size - 8 - _FOOTER.size)
        op, length, summary_start, _offsets, summary_crc = _FOOTER.unpack(fh.read(_FOOTER.size))
        if op != _OP_FOOTER or length != 20 or summary_start > size:
            raise InputError(f"{path}: corrupt MCAP (the footer record is damaged); {recover_hint(path)}")
        if summary_start and summary_crc and _crc_of_range(fh, summary_start, size - 8 - 4) != summary_crc:
            raise InputError(f"{path}: corrupt MCAP (summary section CRC mismatch: the index of chunks and "
                             f"channels is damaged); `kinlog recover {path} FIXED.mcap` rebuilds it from the data")
        data_end = (summary_start or size - 8 - _FOOTER.size) - _DATA_END.size
        if data_end < 8:
            raise InputError(f"{path}: corrupt MCAP (the footer points outside the file); {recover_hint(path)}")
        fh.seek(data_end)
        op, length, data_crc = _DATA_END.unpack(fh.read(_DATA_END.size))
        if op != _OP_DATA_END or length != 4:
            raise InputError(f"{path}: corrupt MCAP (no data-end record where the footer says); {recover_hint(path)}")
        if data_crc and _crc_of_range(fh, 0, data_end) != data_crc:
            raise damaged_data_error(path, fh)
    _verified.add(key)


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


def _read_chunk(fh: Any, ci: ChunkIndex) -> list[Any]:
    fh.seek(ci.chunk_start_offset + 1 + 8)
    chunk = Chunk.read(ReadDataStream(fh))
    return breakup_chunk(chunk, validate_crc=True)


def iter_chunk_messages(path: Path, fh: Any, summary: Any, channel_ids: Iterable[int]) -> Iterator[Message]:
    """Messages of the given channels, chunk by chunk in file order, each chunk's CRC checked.

    A chunk that fails (CRC, decompression, a record cut short) is one InputError naming its
    channels and time range. Files without chunk indexes are read linearly, CRCs checked.
    """
    wanted = set(channel_ids)
    if not summary.chunk_indexes:
        from mcap.stream_reader import StreamReader

        fh.seek(0)
        try:
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, Message) and rec.channel_id in wanted:
                    yield rec
        except READ_ERRORS as err:
            raise InputError(f"{path}: corrupt MCAP data ({type(err).__name__}: {err}); {recover_hint(path)}") from err
        return
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if ci.message_index_offsets and not wanted.intersection(ci.message_index_offsets):
            continue
        try:
            records = _read_chunk(fh, ci)
        except READ_ERRORS as err:
            raise chunk_error(path, summary, ci, err) from err
        for rec in records:
            if isinstance(rec, Message) and rec.channel_id in wanted:
                yield rec
