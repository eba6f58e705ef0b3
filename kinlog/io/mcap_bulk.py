"""A bulk MCAP writer: the bytes of ``mcap.writer.Writer`` (mcap 1.6, zstd chunks, all indexes,
data and chunk CRCs), with the Message records of a block of messages built at once.

``BulkWriter(stream, chunk_size)`` followed by the same calls writes the file that
``mcap.writer.Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD,
enable_data_crcs=True)`` writes, byte for byte (tests/io/test_mcap_bulk.py compares both):
``add_messages(channel_id, log_times, datas)`` is a loop of ``add_message(channel_id, t, d,
publish_time=t)`` (sequence 0), and the chunk builder keeps mcap's state machine: schema and
channel records go into the open chunk, a chunk closes after the message that takes it past
``chunk_size`` bytes or on ``flush()``, metadata records are written between chunks without
closing the open one. Attachments are not written (kinlog writes none).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from typing import IO

import numpy as np
import zstandard
from mcap.opcode import Opcode

from kinlog.errors import OutputError

MAGIC = b"\x89MCAP0\r\n"
_MSG_HEAD = np.dtype([("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("seq", "<u4"),
                      ("log_time", "<u8"), ("publish_time", "<u8")])  # packed: 31 bytes
_HEAD = _MSG_HEAD.itemsize


def _str(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _map(m: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def record(opcode: int, *body: bytes) -> bytes:
    """One MCAP record: opcode (uint8), body length (uint64 LE), body."""
    b = b"".join(body)
    return struct.pack("<BQ", opcode, len(b)) + b


class _Chunk:
    """The open chunk: its record bytes (schemas, channels, messages), message times and indexes."""

    def __init__(self) -> None:
        self.pieces: list[bytes] = []
        self.count = 0  # bytes so far (mcap's ChunkBuilder.count)
        self.n = 0
        self.t_min = 0
        self.t_max = 0
        self.index: dict[int, list[np.ndarray]] = {}  # channel -> message index rows (k, 2): time, offset

    def add(self, rec: bytes) -> None:
        self.pieces.append(rec)
        self.count += len(rec)


class _Block:
    """The messages of one ``add_messages`` call: log times (n,) uint64, record lengths (n,), the
    ends of the records (cumulative bytes), their 31-byte headers, the data, message index rows
    (n, 2) uint64 (log time, offset in the chunk: filled when placed)."""

    def __init__(self, t: np.ndarray, lens: np.ndarray, heads: list[bytes], datas: Sequence[bytes]) -> None:
        self.t, self.lens, self.heads, self.datas = t, lens, heads, datas
        self.ends = np.cumsum(lens)
        self.rows = np.empty((t.shape[0], 2), "<u8")
        self.rows[:, 0] = t
        self.sorted = bool(np.all(t[1:] >= t[:-1]))

    def lo(self, a: int, b: int) -> int:
        return int(self.t[a]) if self.sorted else int(self.t[a:b].min())

    def hi(self, a: int, b: int) -> int:
        return int(self.t[b - 1]) if self.sorted else int(self.t[a:b].max())


class BulkWriter:
    """Writes an MCAP file to ``stream`` (binary, positioned at the file's start); see the module."""

    def __init__(self, stream: IO[bytes], chunk_size: int = 1 << 20) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._pos = 0
        self._crc = 0  # data section CRC, over every byte before the DataEnd record
        self._chunk = _Chunk()
        # zstandard.compress(data), as mcap calls it, makes this compressor for each chunk: same bytes
        self._zstd = zstandard.ZstdCompressor(level=3)
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}  # messages per channel, in order of first message
        self._n_messages = 0
        self._n_metadata = 0
        self._t_min = 0
        self._t_max = 0

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def start(self, profile: str = "", library: str = "") -> None:
        self._pos = self._stream.tell()
        self._write(MAGIC)
        self._write(record(Opcode.HEADER, _str(profile), _str(library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema record (into the open chunk and the summary); returns its id (1, 2, ...)."""
        sid = len(self._schemas) + 1
        rec = record(Opcode.SCHEMA, struct.pack("<H", sid), _str(name), _str(encoding),
                     struct.pack("<I", len(data)), data)
        self._schemas.append(rec)
        self._chunk.add(rec)
        self._maybe_close()
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        """A channel record (into the open chunk and the summary); returns its id (1, 2, ...)."""
        cid = len(self._channels) + 1
        rec = record(Opcode.CHANNEL, struct.pack("<HH", cid, schema_id), _str(topic),
                     _str(message_encoding), _map(metadata or {}))
        self._channels.append(rec)
        self._chunk.add(rec)
        self._maybe_close()
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record, written now (the open chunk stays open), and its index."""
        rec = record(Opcode.METADATA, _str(name), _map(data))
        self._metadata_indexes.append(record(Opcode.METADATA_INDEX, struct.pack("<QQ", self._pos, len(rec)),
                                             _str(name)))
        self._n_metadata += 1
        self._write(rec)

    def _maybe_close(self) -> None:
        if self._chunk.count > self._chunk_size:
            self.flush()

    def add_messages(self, channel_id: int, log_times: Sequence[int] | np.ndarray, datas: Sequence[bytes],
                     flush_before: Sequence[int] = ()) -> None:
        """Messages on one channel: ``log_times`` (n,) integer nanoseconds (also the publish times),
        ``datas`` n serialized messages; the bytes of n ``add_message`` calls, with a ``flush()``
        before message i for each i in ``flush_before`` (ascending indexes, e.g. ``time_cuts``)."""
        n = len(datas)
        t = np.asarray(log_times)
        if t.shape != (n,) or (n and t.dtype.kind == "i" and int(t.min()) < 0):
            raise OutputError(f"log times of channel {channel_id}: {n} non-negative integers expected, got {t.shape}")
        if n == 0:
            return
        t = t.astype(np.uint64, copy=False)
        lens = np.fromiter(map(len, datas), np.int64, n) + _HEAD
        head = np.empty(n, _MSG_HEAD)
        head["op"] = Opcode.MESSAGE
        head["len"] = lens - 9
        head["channel"] = channel_id
        head["seq"] = 0
        head["log_time"] = t
        head["publish_time"] = t
        hb = head.tobytes()
        block = _Block(t, lens, [hb[i:i + _HEAD] for i in range(0, n * _HEAD, _HEAD)], datas)
        self._count_messages(channel_id, n, block.lo(0, n), block.hi(0, n))
        a = 0
        for stop in (*flush_before, n):
            while a < stop:
                a = self._fill(channel_id, block, a, stop)
            if stop < n:
                self.flush()

    def _fill(self, channel_id: int, block: _Block, a: int, stop: int) -> int:
        """Put messages a, a+1, ... (before ``stop``) of ``block`` into the open chunk, up to the one
        that takes it past ``chunk_size`` (then the chunk closes); returns the next message's index."""
        c = self._chunk
        base = c.count - (int(block.ends[a - 1]) if a else 0)  # chunk offset of the block's first byte
        # the chunk closes after the first message that takes it past chunk_size (an open chunk never is)
        b = min(stop, int(np.searchsorted(block.ends, self._chunk_size - base, side="right")) + 1)
        seg: list[bytes] = [b""] * (2 * (b - a))
        seg[0::2] = block.heads[a:b]
        seg[1::2] = block.datas[a:b]
        c.pieces.extend(seg)
        rows = block.rows[a:b]
        rows[:, 1] = base + block.ends[a:b] - block.lens[a:b]
        c.index.setdefault(channel_id, []).append(rows)
        lo, hi = block.lo(a, b), block.hi(a, b)
        c.t_min = lo if c.n == 0 else min(c.t_min, lo)
        c.t_max = max(c.t_max, hi)
        c.n += b - a
        c.count = base + int(block.ends[b - 1])
        self._maybe_close()
        return b

    def _count_messages(self, channel_id: int, n: int, lo: int, hi: int) -> None:
        self._t_min = lo if self._n_messages == 0 else min(self._t_min, lo)
        self._t_max = max(self._t_max, hi)
        self._counts[channel_id] = self._counts.get(channel_id, 0) + n
        self._n_messages += n

    def flush(self) -> None:
        """Close the open chunk, if it holds a message: the chunk record, then its message indexes."""
        c = self._chunk
        if c.n == 0:
            return  # mcap keeps schema and channel records for the next chunk
        data = b"".join(c.pieces)
        comp = self._zstd.compress(data)
        head = struct.pack("<BQQQQI", Opcode.CHUNK, 8 + 8 + 8 + 4 + 8 + 8 + len(comp), c.t_min, c.t_max,
                           len(data), zlib.crc32(data)) + _str("zstd") + struct.pack("<Q", len(comp))
        start = self._pos
        self._write(head)
        self._write(comp)
        offsets: list[bytes] = []
        indexes: list[bytes] = []
        pos = self._pos
        for ch, parts in c.index.items():
            rows = parts[0] if len(parts) == 1 else np.concatenate(parts)
            rec = record(Opcode.MESSAGE_INDEX, struct.pack("<HI", ch, rows.nbytes), rows.tobytes())
            offsets.append(struct.pack("<HQ", ch, pos))
            indexes.append(rec)
            pos += len(rec)
        self._write(b"".join(indexes))
        length = len(head) + len(comp)
        self._chunk_indexes.append(record(
            Opcode.CHUNK_INDEX, struct.pack("<QQQQI", c.t_min, c.t_max, start, length, 10 * len(offsets)),
            *offsets, struct.pack("<Q", pos - start - length), _str("zstd"), struct.pack("<QQ", len(comp), len(data))))
        self._chunk = _Chunk()

    def finish(self) -> None:
        """Close the open chunk, write DataEnd, the summary (schemas, channels, statistics, chunk,
        attachment and metadata indexes, summary offsets), the footer and the closing magic."""
        self.flush()
        self._write(record(Opcode.DATA_END, struct.pack("<I", self._crc)))
        stats = record(Opcode.STATISTICS, struct.pack(
            "<QHIIIIQQI", self._n_messages, len(self._schemas), len(self._channels), 0, self._n_metadata,
            len(self._chunk_indexes), self._t_min, self._t_max, 10 * len(self._counts)),
            *(struct.pack("<HQ", k, v) for k, v in self._counts.items()))
        groups = [(Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels), (Opcode.STATISTICS, [stats]),
                  (Opcode.CHUNK_INDEX, self._chunk_indexes), (Opcode.ATTACHMENT_INDEX, []),
                  (Opcode.METADATA_INDEX, self._metadata_indexes)]
        summary_start = pos = self._pos
        parts: list[bytes] = []
        offsets: list[bytes] = []
        for op, recs in groups:
            g = b"".join(recs)
            offsets.append(record(Opcode.SUMMARY_OFFSET, struct.pack("<BQQ", op, pos, len(g))))
            parts.append(g)
            pos += len(g)
        summary = b"".join(parts + offsets)
        footer = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, pos)
        crc = zlib.crc32(footer, zlib.crc32(summary))
        self._stream.write(summary + footer + struct.pack("<I", crc) + MAGIC)


def time_cuts(t: np.ndarray, t0: int, span_ns: int) -> tuple[list[int], int]:
    """Where a writer closing a chunk when a message's log time is ``span_ns`` or more past the
    chunk's first time ``t0`` closes: the indexes i (in order) before which it closes, and the last
    ``t0``. ``t`` (n,) int64 ns, in any order (sorted times are searched, not looped over)."""
    cuts: list[int] = []
    n = t.shape[0]
    if n and bool(np.all(t[1:] >= t[:-1])):
        i = int(np.searchsorted(t, t0 + span_ns, side="left"))
        while i < n:
            cuts.append(i)
            t0 = int(t[i])
            i = int(np.searchsorted(t, t0 + span_ns, side="left"))
        return cuts, t0
    for i, ti in enumerate(t.tolist()):
        if ti - t0 >= span_ns:
            cuts.append(i)
            t0 = ti
    return cuts, t0
