"""A light look at an MCAP file: its checks, CRCs, SHA-256 and metadata, with ``struct`` alone.

What the runner's freshness check needs (is the file complete and intact, which stage made it
from which inputs) is the footer, the summary section's metadata index and a few metadata
records. This module reads them without importing numpy, protobuf, the codec or mcap's reader
(a no-op re-run starts at once), and it is where ``Recording`` gets the same answers from.

Each file is read through once per process and version (``file_key``): ``verify_file`` checks
the summary and data-section CRCs and computes the file's SHA-256 in the same pass, which
``kinlog.io.provenance.sha256_file`` then returns without reading the file again.
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import zlib
from pathlib import Path
from typing import Any

from kinlog.errors import InputError
from kinlog.io.provenance import PROVENANCE, Provenance

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset_start, summary_crc
_DATA_END = struct.Struct("<BQI")  # opcode, record length, data_section_crc
_RECORD = struct.Struct("<BQ")  # opcode, record length
_U32 = struct.Struct("<I")
_U64X2 = struct.Struct("<QQ")
_OP_FOOTER, _OP_METADATA, _OP_METADATA_INDEX, _OP_DATA_END = 0x02, 0x0C, 0x0D, 0x0F
_BLOCK = 1 << 22

FileKey = tuple[str, int, int, int]

# files already verified unchanged in this process, and the SHA-256 of files read through
_verified: set[FileKey] = set()
_sha256: dict[FileKey, str] = {}
_SHA_KEPT = 256


def file_key(path: str | Path) -> FileKey:
    """What identifies an unchanged file: resolved path, size, mtime (ns), inode (a file
    replaced by an atomic rename has a new inode)."""
    p = Path(path)
    st = p.stat()
    return str(p.resolve()), st.st_size, st.st_mtime_ns, st.st_ino


def known_sha256(key: FileKey) -> str | None:
    """The SHA-256 of this version of a file, when this process has read it through."""
    return _sha256.get(key)


def remember_sha256(key: FileKey, digest: str) -> None:
    _sha256[key] = digest
    while len(_sha256) > _SHA_KEPT:
        _sha256.pop(next(iter(_sha256)))


def recover_hint(path: Path) -> str:
    return f"`kinlog recover {path} FIXED.mcap` keeps every intact chunk"


def check_mcap_file(path: Path) -> None:
    """Raise InputError for a missing path, a folder, a non-MCAP file or one without its
    closing magic (truncated: the writer did not finish)."""
    if not path.exists():
        raise InputError(f"{path}: file not found")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected an .mcap file")
    with open(path, "rb") as fh:
        head = fh.read(8)
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(max(0, size - 8))
        tail = fh.read(8)
    if head != MAGIC:
        raise InputError(f"{path}: not an MCAP file (bad magic bytes)")
    if tail != MAGIC:
        msg = f"{path}: truncated MCAP (no footer; the writer did not finish) - try `kinlog recover`"
        raise InputError(msg)


def _scan(fh: Any, size: int, ranges: list[tuple[int, int]]) -> tuple[list[int], str]:
    """(CRC-32 of each [start, stop) range, SHA-256 of the whole file) in one pass."""
    crcs = [0] * len(ranges)
    h = hashlib.sha256()
    fh.seek(0)
    pos = 0
    while pos < size:
        block = fh.read(min(_BLOCK, size - pos))
        if not block:
            break
        h.update(block)
        end = pos + len(block)
        for i, (a, b) in enumerate(ranges):
            lo, hi = max(a, pos), min(b, end)
            if lo < hi:
                crcs[i] = zlib.crc32(block[lo - pos:hi - pos], crcs[i])
        pos = end
    return crcs, h.hexdigest()


def verify_file(path: str | Path) -> None:
    """Check the footer, the summary CRC and the data-section CRC of an MCAP file (a zero CRC
    means "not written" and is skipped, as the MCAP spec says), and remember its SHA-256.

    Raises InputError naming the file (and the damaged chunk's channels and time range when
    the data section is damaged inside a chunk). Files already verified unchanged in this
    process are not read again.
    """
    path = Path(path)
    key = file_key(path)
    if key in _verified:
        return
    size = key[1]
    with open(path, "rb") as fh:
        if size < 8 + _FOOTER.size + 8:
            raise InputError(f"{path}: too short to be a complete MCAP file; {recover_hint(path)}")
        fh.seek(size - 8 - _FOOTER.size)
        op, length, summary_start, _offsets, summary_crc = _FOOTER.unpack(fh.read(_FOOTER.size))
        if op != _OP_FOOTER or length != 20 or summary_start > size:
            raise InputError(f"{path}: corrupt MCAP (the footer record is damaged); {recover_hint(path)}")
        data_end = (summary_start or size - 8 - _FOOTER.size) - _DATA_END.size
        if data_end < 8:
            raise InputError(f"{path}: corrupt MCAP (the footer points outside the file); {recover_hint(path)}")
        fh.seek(data_end)
        op, length, data_crc = _DATA_END.unpack(fh.read(_DATA_END.size))
        summary_range = (summary_start, size - 8 - 4) if summary_start else (0, 0)
        (got_summary, got_data), digest = _scan(fh, size, [summary_range, (0, data_end)])
        if summary_start and summary_crc and got_summary != summary_crc:
            raise InputError(f"{path}: corrupt MCAP (summary section CRC mismatch: the index of chunks and "
                             f"channels is damaged); `kinlog recover {path} FIXED.mcap` rebuilds it from the data")
        if op != _OP_DATA_END or length != 4:
            raise InputError(f"{path}: corrupt MCAP (no data-end record where the footer says); {recover_hint(path)}")
        if data_crc and got_data != data_crc:
            from kinlog.io.integrity import damaged_data_error

            raise damaged_data_error(path, fh)
    remember_sha256(key, digest)
    _verified.add(key)


def _string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError("string runs past its record")
    return buf[pos + 4:end].decode("utf-8"), end


def _metadata_offsets(fh: Any, size: int) -> list[tuple[int, int]] | None:
    """(offset, length) of every Metadata record, from the summary's metadata index; None when
    the file has no summary section."""
    fh.seek(size - 8 - _FOOTER.size)
    _op, _len, summary_start, _offsets, _crc = _FOOTER.unpack(fh.read(_FOOTER.size))
    if summary_start == 0:
        return None
    fh.seek(summary_start)
    summary = fh.read(size - 8 - _FOOTER.size - summary_start)
    out, pos = [], 0
    while pos + _RECORD.size <= len(summary):
        op, length = _RECORD.unpack_from(summary, pos)
        body = pos + _RECORD.size
        if body + length > len(summary):
            raise ValueError("summary record runs past the summary section")
        if op == _OP_METADATA_INDEX:
            out.append(_U64X2.unpack_from(summary, body))
        pos = body + length
    return out


def _metadata_record(fh: Any, offset: int, length: int) -> tuple[str, dict[str, str]]:
    fh.seek(offset)
    op, body_len = _RECORD.unpack(fh.read(_RECORD.size))
    if op != _OP_METADATA or body_len + _RECORD.size != length:
        raise ValueError(f"no metadata record at byte {offset}")
    body = fh.read(body_len)
    name, pos = _string(body, 0)
    (map_len,) = _U32.unpack_from(body, pos)
    pos += 4
    end = pos + map_len
    if end > len(body):
        raise ValueError("metadata map runs past its record")
    meta: dict[str, str] = {}
    while pos < end:
        k, pos = _string(body, pos)
        v, pos = _string(body, pos)
        meta[k] = v
    return name, meta


def read_metadata(path: str | Path, *, verify: bool = True) -> dict[str, dict[str, str]]:
    """Metadata record name -> its key/value map, from the summary's metadata index.

    Raises InputError as ``Recording`` does for a missing, non-MCAP, truncated or corrupt
    file (``verify`` checks the CRCs first) and for one without a summary section.
    """
    path = Path(path)
    check_mcap_file(path)
    try:
        if verify:
            verify_file(path)
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            offsets = _metadata_offsets(fh, size)
            if offsets is None:
                raise InputError(f"{path}: MCAP has no summary section; try `kinlog recover`")
            return dict(_metadata_record(fh, o, n) for o, n in offsets)
    except (OSError, ValueError, struct.error, UnicodeDecodeError) as err:
        raise InputError(f"{path}: corrupt MCAP ({type(err).__name__}: {err}); {recover_hint(path)}") from err


def provenance_from(path: Path, records: dict[str, dict[str, str]]) -> Provenance | None:
    """The provenance in a file's metadata records, or None when it has none or it cannot be
    parsed (a file written by another tool: the data alone then identifies the session)."""
    rec = records.get(PROVENANCE)
    if not rec:
        return None
    try:
        return Provenance.from_metadata(rec)
    except (ValueError, TypeError) as err:
        log.warning("%s: provenance record unreadable (%s); treating the file as without provenance", path, err)
        return None


def read_provenance(path: str | Path, *, verify: bool = True) -> Provenance | None:
    """``Recording(path).provenance`` without numpy, protobuf or mcap's reader: the file's
    provenance or None. Raises InputError as ``read_metadata``."""
    return provenance_from(Path(path), read_metadata(path, verify=verify))
