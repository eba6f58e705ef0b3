"""Whole-series protobuf encoding and decoding for fixed-layout messages.

The per-frame messages of ``schemas/kinlog.proto`` have a fixed wire layout once their
strings and array lengths are fixed: every timestamp and id is ``fixed64``, every array a
packed field of known length. A ``Layout`` describes one such message as a sequence of
segments (constant bytes, fixed-size scalars, fixed-length arrays) and turns whole numpy
series into message bytes, or message bytes back into arrays, without a Python object per
field. The bytes are ordinary protobuf: fields in number order, every field present, so any
protobuf reader decodes them. Decoding checks every constant byte (tags and lengths) and the
total size; messages that do not match (written by another tool, which may omit zero
fields) are left to the caller's protobuf fallback.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

WT_VARINT, WT_I64, WT_LEN, WT_I32 = 0, 1, 2, 5


def varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def tag(field: int, wire_type: int) -> bytes:
    return varint((field << 3) | wire_type)


@dataclass(frozen=True)
class Seg:
    """One segment: ``const`` bytes, or a named value of ``dtype`` and ``count`` elements."""

    name: str
    dtype: str = "u1"
    count: int = 1
    const: bytes = b""


def const(data: bytes) -> Seg:
    return Seg(name="", dtype="u1", count=len(data), const=data)


def string_field(field: int, value: str) -> list[Seg]:
    data = value.encode()
    return [const(tag(field, WT_LEN) + varint(len(data)) + data)]


def fixed64_field(field: int, name: str, signed: bool = False) -> list[Seg]:
    return [const(tag(field, WT_I64)), Seg(name, "<i8" if signed else "<u8")]


def fixed32_field(field: int, name: str) -> list[Seg]:
    return [const(tag(field, WT_I32)), Seg(name, "<u4")]


def doubles_field(field: int, name: str, count: int) -> list[Seg]:
    """A packed ``repeated double`` of exactly ``count`` values (omitted when count is 0)."""
    if count == 0:
        return []
    return [const(tag(field, WT_LEN) + varint(8 * count)), Seg(name, "<f8", count)]


def bytes_field(field: int, name: str, count: int, dtype: str = "u1") -> list[Seg]:
    size = np.dtype(dtype).itemsize * count
    if size == 0:
        return []
    return [const(tag(field, WT_LEN) + varint(size)), Seg(name, dtype, count)]


def message_field(field: int, inner: Sequence[Seg]) -> list[Seg]:
    size = sum(np.dtype(s.dtype).itemsize * s.count for s in inner)
    return [const(tag(field, WT_LEN) + varint(size)), *inner]


class Layout:
    """A fixed wire layout: encode/decode whole series of one message kind."""

    def __init__(self, segments: Sequence[Seg]) -> None:
        fields: list[tuple[Any, ...]] = []
        self._consts: list[tuple[str, bytes]] = []
        for i, s in enumerate(segments):
            if s.const:
                name = f"_c{i}"
                self._consts.append((name, s.const))
                fields.append((name, "u1", (len(s.const),)))
            else:
                fields.append((s.name, s.dtype, (s.count,)) if s.count != 1 else (s.name, s.dtype))
        self.dtype = np.dtype(fields)  # packed (no alignment), so itemsize is the message size
        self.size = self.dtype.itemsize

    def encode(self, n: int, **values: np.ndarray) -> list[bytes]:
        """Messages for ``n`` frames; each value has shape (n,) or (n, count)."""
        rec = np.empty(n, dtype=self.dtype)
        for name, data in self._consts:
            rec[name] = np.frombuffer(data, dtype=np.uint8)
        for name, v in values.items():
            rec[name] = v
        buf = rec.tobytes()
        k = self.size
        return [buf[i * k:(i + 1) * k] for i in range(n)]

    def decode(self, messages: Sequence[bytes]) -> np.ndarray | None:
        """Structured array of the messages, or None when any message does not match."""
        if not messages:
            return np.empty(0, dtype=self.dtype)
        if any(len(m) != self.size for m in messages):
            return None
        rec = np.frombuffer(b"".join(messages), dtype=self.dtype)
        for name, data in self._consts:
            if not (rec[name] == np.frombuffer(data, dtype=np.uint8)).all():
                return None
        return rec
