"""Recover a truncated MCAP (a capture that was killed, a copy cut short).

The file is read front to back with the non-seeking stream reader (``mcap.stream_reader``),
which needs no summary section: every record up to the last complete one is kept; a chunk
cut short fails its length/CRC/decompression check and it and everything after it are
dropped, while a complete chunk whose payload is damaged (a flipped byte) is skipped alone.
Schemas, channels, messages and metadata are copied as stored (so foreign channels survive
too) into a new, valid file whose provenance has stage ``recover`` and carries the session id
of the broken file's provenance (a kinlog capture writes it first).
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from kinlog.errors import InputError, OutputError
from kinlog.io.atomic import atomic_path
from kinlog.io.provenance import PROVENANCE, Provenance, input_record, session_id_of
from kinlog.io.reader import MAGIC

log = logging.getLogger(__name__)


@dataclass
class Salvage:
    """What a stream read of a (possibly truncated) MCAP found."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    complete: bool = False  # the footer was reached
    stopped_because: str = ""
    damaged_chunks: list[str] = field(default_factory=list)  # skipped: "byte N: why"


def salvage(path: str | Path) -> Salvage:
    """Stream-read ``path`` up to its last complete record. Raises InputError if not MCAP."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file not found")
    with open(path, "rb") as fh:
        if fh.read(8) != MAGIC:
            raise InputError(f"{path}: not an MCAP file (bad magic bytes); nothing to recover")
        fh.seek(0)
        out = Salvage()
        # chunks come whole and are checked one by one: a chunk whose payload is damaged is
        # skipped and the records after it are still read (a damaged record length ends it)
        reader = StreamReader(fh, emit_chunks=True)
        try:
            for rec in reader.records:
                for r in _unpack(rec, fh.tell(), out):
                    if isinstance(r, Schema):
                        out.schemas[r.id] = r
                    elif isinstance(r, Channel):
                        out.channels[r.id] = r
                    elif isinstance(r, Message):
                        out.messages.append(r)
                    elif isinstance(r, Metadata):
                        out.metadata.append(r)
            out.complete = True
        except _ERRORS as err:
            out.stopped_because = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    # a message whose channel record was lost cannot be written
    out.messages = [m for m in out.messages if m.channel_id in out.channels]
    return out


_ERRORS = (McapError, struct.error, ValueError, EOFError, zstandard.ZstdError, UnicodeDecodeError, KeyError)


def _unpack(rec: object, end: int, out: Salvage) -> list[object]:
    """The records of one stream record: a chunk's inner records (CRC checked), else itself."""
    if not isinstance(rec, Chunk):
        return [rec]
    try:
        return list(breakup_chunk(rec, validate_crc=True))
    except _ERRORS as err:
        out.damaged_chunks.append(f"chunk ending near byte {end}: {type(err).__name__}")
        return []


def recover(broken: str | Path, fixed: str | Path) -> dict[str, object]:
    """Write the recoverable part of ``broken`` as a valid MCAP ``fixed``; returns a summary.

    Raises InputError (not MCAP, or nothing recoverable), OutputError (``fixed`` exists or is
    the input).
    """
    broken, fixed = Path(broken), Path(fixed)
    if fixed.resolve() == broken.resolve():
        raise OutputError(f"{fixed}: the output would overwrite the broken input; write elsewhere")
    if fixed.exists():
        raise OutputError(f"{fixed}: exists; refusing to overwrite")
    s = salvage(broken)
    if not s.messages:
        raise InputError(f"{broken}: no complete message to recover ({s.stopped_because or 'empty'})")
    old = next((Provenance.from_metadata(dict(m.metadata)) for m in s.metadata if m.name == PROVENANCE), None)
    session = session_id_of(old, broken)
    t = [m.log_time for m in s.messages]
    counts: dict[str, int] = {}
    for m in s.messages:
        topic = s.channels[m.channel_id].topic
        counts[topic] = counts.get(topic, 0) + 1
    summary = {
        "source": str(broken), "complete": s.complete, "stopped_because": s.stopped_because,
        "damaged_chunks": s.damaged_chunks,
        "messages": len(s.messages), "per_topic": counts,
        "first_ns": min(t), "last_ns": max(t), "original_stage": old.stage if old else "",
    }
    prov = Provenance(stage="recover", session_id=session, params={"original": old.to_metadata() if old else {}},
                      pipeline=old.pipeline if old else "", inputs=(input_record(broken, old.stage if old else ""),))
    with atomic_path(fixed, overwrite=False) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile="", library="kinlog recover")
        schema_ids = {sid: w.register_schema(sc.name, sc.encoding, sc.data) for sid, sc in s.schemas.items()}
        chan_ids = {}
        for cid, ch in s.channels.items():
            chan_ids[cid] = w.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                               dict(ch.metadata))
        for m in s.messages:
            w.add_message(chan_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        for md in s.metadata:
            if md.name != PROVENANCE:
                w.add_metadata(md.name, dict(md.metadata))
        w.add_metadata(PROVENANCE, prov.to_metadata())
        w.finish()
    log.info("%s: recovered %d messages into %s", broken, len(s.messages), fixed)
    return summary
