"""Writing kinlog MCAP files: atomically, with provenance, in bulk."""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from mcap.well_known import MessageEncoding
from mcap_protobuf.schema import build_file_descriptor_set

from kinlog.errors import OutputError
from kinlog.io import codec
from kinlog.io.atomic import atomic_path
from kinlog.io.handoff import Handoff
from kinlog.io.mcap_bulk import BulkWriter, time_cuts
from kinlog.io.provenance import PROVENANCE, SUMMARY, Provenance, _jsonable
from kinlog.types import Calibration, FusionWeights, RawBodies, Reference, SensorInfo, Skeletons, Truth


def is_raw_recording(path: Path) -> bool:
    """True when ``path`` exists and its provenance says an adapter wrote it (an archive file)."""
    from kinlog.io.reader import Recording

    if not path.exists():
        return False
    try:
        prov = Recording(path, verify=False).provenance
    except Exception:  # an unreadable file at the target is not ours to judge; keep it safe
        return True
    return prov is None or prov.is_raw


CHUNK_BYTES = 1 << 20  # a chunk closes at 1 MB ...
CHUNK_NS = 1_000_000_000  # ... or after one second of log time, whichever comes first


class McapOut:
    """A kinlog MCAP file being written; use as a context manager.

    The file appears under its final name only when the ``with`` block completes; on an
    exception nothing is left behind and an existing file is untouched. Raises OutputError
    when the target is a raw recording (raw recordings are never overwritten), when it is one
    of the inputs, when it is another stage's output, or when ``overwrite`` is false and it
    exists.

    The bytes depend only on what is written: messages are serialized deterministically (map
    fields in key order), provenance paths are relative to the output's folder. Chunks hold
    at most one second of one channel (or 1 MB), so ``kinlog recover`` of a file cut anywhere
    gets back everything up to the last complete chunk. Data and chunk CRCs are written.

    Once the file is in place, the series its typed writers wrote are handed to the decoded-series
    cache (``kinlog.io.handoff``), so the next stage of a run reads them without reading the file.
    """

    def __init__(self, path: str | Path, provenance: Provenance, *, overwrite: bool | None = None) -> None:
        self.path = Path(path)
        self.provenance = provenance
        inputs = {Path(i.get("path", "")).resolve() for i in provenance.inputs if i.get("path")}
        if self.path.resolve() in inputs:
            raise OutputError(f"{self.path}: output would overwrite its own input")
        if overwrite is None:
            overwrite = not provenance.is_raw  # adapters never replace an archive file
        if self.path.exists() and (not overwrite or is_raw_recording(self.path)):
            raise OutputError(f"{self.path}: exists and is a raw recording or protected; refusing to overwrite")
        self._overwrite = overwrite
        self._summary: dict[str, str] = {}
        self._ctx = atomic_path(self.path, overwrite=overwrite, replaces=provenance.stage)
        self._writer: BulkWriter | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._handoff = Handoff()
        self._typed = ""  # the topic a typed writer is writing (its series goes to the handoff)

    def __enter__(self) -> McapOut:
        tmp = self._ctx.__enter__()
        self._fh = open(tmp, "wb")
        import kinlog

        self._writer = BulkWriter(self._fh, chunk_size=CHUNK_BYTES)  # mcap's Writer's bytes (zstd, data CRCs)
        self._writer.start(profile="", library=f"kinlog/{kinlog.__version__}")
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> bool:
        try:
            if et is None:
                assert self._writer is not None
                self._writer.add_metadata(PROVENANCE, self.provenance.to_metadata(relative_to=self.path.parent))
                if self._summary:
                    self._writer.add_metadata(SUMMARY, self._summary)
                self._writer.finish()
            self._fh.close()
        except BaseException as err:
            self._fh.close()
            self._ctx.__exit__(type(err), err, err.__traceback__)
            raise
        suppressed = bool(self._ctx.__exit__(et, ev, tb))
        if et is None:  # the file is in place under its name
            self._handoff.commit(self.path)
        return suppressed

    # -- low level ------------------------------------------------------------------

    def _channel(self, topic: str, msg_type: Any) -> int:
        name = msg_type.DESCRIPTOR.full_name
        if topic not in self._channels:
            assert self._writer is not None
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(  # as mcap_protobuf's register_schema
                    name=name, encoding="protobuf", data=build_file_descriptor_set(msg_type).SerializeToString())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=self._schemas[name])
        return self._channels[topic]

    def write(self, topic: str, items: Iterable[tuple[int, Any]], msg_type: Any = None) -> None:
        """Write (log_time_ns, protobuf message or its serialized bytes) pairs on one topic
        (a list, or an iterator: ``_in_blocks`` encodes a long series block by block).

        ``msg_type`` (the protobuf class) is needed for bytes; for messages it is their type.
        """
        if self._writer is None:
            raise OutputError(f"{self.path}: writer used outside its with block")
        if topic != self._typed:
            self._handoff.refuse(topic)
        it = iter(items)
        head = next(it, None)
        if head is None:
            return
        first = head[1]
        if msg_type is None:
            if isinstance(first, bytes):
                kind, _ = codec.topic_kind(topic)
                msg_type = codec.PB_BY_KIND[kind]
            else:
                msg_type = type(first)
        cid = self._channel(topic, msg_type)
        writer = self._writer
        writer.flush()  # a chunk holds one channel: a damaged chunk names one channel and time range
        chunk_t0 = head[0]
        pairs = itertools.chain((head,), it)
        while block := list(itertools.islice(pairs, BLOCK_FRAMES)):
            times = np.fromiter((p[0] for p in block), np.int64, len(block))
            datas = [m if isinstance(m, bytes) else m.SerializeToString(deterministic=True) for _, m in block]
            cuts, chunk_t0 = time_cuts(times, chunk_t0, CHUNK_NS)  # a chunk holds at most 1 s
            writer.add_messages(cid, times, datas, flush_before=cuts)

    def add_summary(self, key: str, value: Any) -> None:
        """A stage summary entry, stored JSON-encoded in the ``kinlog.summary`` metadata record."""
        self._summary[key] = json.dumps(value, sort_keys=True, default=_jsonable)

    # -- typed bulk writers -------------------------------------------------------------

    def write_raw(self, raw: RawBodies, info: SensorInfo | None = None) -> None:
        if info is not None:
            t0 = int(raw.t_ns[0]) if raw.n_frames else 0
            self.write(codec.info_topic(raw.sensor), [codec.encode_info(info, t0)])
        self.write(codec.raw_topic(raw.sensor), codec.encode_raw(raw))

    def _typed_write(self, topic: str, kind: str, value: Any, items: Iterable[tuple[int, Any]]) -> None:
        """``write`` a typed series and hand a copy of it over (``kinlog.io.handoff``)."""
        self._typed = topic
        try:
            self.write(topic, items)
        finally:
            self._typed = ""
        self._handoff.add(topic, kind, value)

    def write_skeletons(self, prefix: str, sk: Skeletons) -> None:
        self._typed_write(codec.stage_topic(prefix, sk.sensor), "skeletons", sk,
                          _in_blocks(sk.n_frames, lambda r: codec.encode_skeletons(sk.take(r))))

    def write_calibration(self, cal: Calibration, log_time: int) -> None:
        self.write(codec.calibration_topic(cal.sensor), [codec.encode_calibration(cal, log_time)])

    def write_fused(self, sk: Skeletons, method: str, n_sensors: Any) -> None:
        ns = np.asarray(n_sensors)
        blocks = _in_blocks(sk.n_frames, lambda r: codec.encode_fused(sk.take(r), method, ns[r]))
        self._typed_write(codec.FUSED_TOPIC, "fused", (sk, method, ns), blocks)

    def write_weights(self, w: FusionWeights) -> None:
        self._typed_write(codec.WEIGHTS_TOPIC, "weights", w, _in_blocks(w.t_ns.shape[0], lambda r: codec.encode_weights(
            replace(w, t_ns=w.t_ns[r], weights=w.weights[r], variances=w.variances[r]))))

    def write_truth(self, truth: Truth) -> None:
        for topic, items in codec.encode_truth(truth).items():
            self.write(topic, items)

    def write_reference(self, ref: Reference) -> None:
        """``/reference/info`` and ``/reference/body`` (mocap ground truth)."""
        for topic, items in codec.encode_reference(ref).items():
            self.write(topic, items)


BLOCK_FRAMES = 4096  # frames encoded at once: a long series' messages never all exist as bytes together


def _in_blocks(n: int, encode: Callable[[slice], list[tuple[int, Any]]]) -> Iterator[tuple[int, Any]]:
    """The (log time, bytes) pairs of ``n`` frames, ``encode``d ``BLOCK_FRAMES`` at a time (the
    bytes of a frame do not depend on the others, so the messages are those of one encoding)."""
    for a in range(0, n, BLOCK_FRAMES):
        yield from encode(slice(a, min(n, a + BLOCK_FRAMES)))

