"""A streaming raw-recording writer: MCAP chunks written as frames arrive.

Unlike ``McapOut`` (atomic: the file appears when complete), this writes straight to its
target so that a crash or a kill leaves everything up to the last flush on disk. Chunks are
closed and flushed to the OS at least every ``flush_interval_s`` (default 1 s) of data (host
timestamps) and of wall time, and at 64 kB, so a ``SIGKILL`` loses at most the last second;
``kinlog recover`` turns the unfinished file into a valid one. Provenance is written at the
*start* (so a recovered file still knows its session); the summary metadata is added by
``close()``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

import numpy as np
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from kinlog.adapters.capture import BodySample
from kinlog.errors import OutputError
from kinlog.io import codec
from kinlog.io.provenance import PROVENANCE, SUMMARY, Provenance, _jsonable
from kinlog.schemas import kinlog_pb2 as pb
from kinlog.types import SensorInfo


class StreamingRawWriter:
    """Write one sensor's frames to ``path`` as they come; use as a context manager.

    Raises OutputError when ``path`` exists (a raw recording is never overwritten).
    """

    def __init__(self, path: str | Path, provenance: Provenance, info: SensorInfo, *,
                 flush_interval_s: float = 1.0, chunk_size: int = 64 * 1024, fsync: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise OutputError(f"{self.path}: exists; capture never overwrites a recording")
        self.provenance = provenance
        self.info = info
        self.flush_interval_s = flush_interval_s
        self.chunk_size = chunk_size
        self.fsync = fsync
        self.frames_written = 0
        self.flushes = 0
        self._writer: Writer | None = None
        self._fh: BinaryIO | None = None
        self._body_ch = self._info_ch = -1
        self._last_flush = 0.0
        self._first_t: int | None = None
        self._last_t: int | None = None
        self._flush_t = 0  # host time of the last flush, ns

    def __enter__(self) -> StreamingRawWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fh = open(self.path, "xb")
        except OSError as err:
            raise OutputError(f"{self.path}: cannot create ({err})") from err
        w = Writer(self._fh, chunk_size=self.chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile="", library="kinlog capture")
        w.add_metadata(PROVENANCE, self.provenance.to_metadata())
        body_schema = register_schema(w, pb.BodyFrame)
        info_schema = register_schema(w, pb.SensorInfo)
        s = self.info.sensor
        self._body_ch = w.register_channel(codec.raw_topic(s), MessageEncoding.Protobuf, body_schema)
        self._info_ch = w.register_channel(codec.info_topic(s), MessageEncoding.Protobuf, info_schema)
        self._writer = w
        self._last_flush = time.monotonic()
        self._flush()
        return self

    def write_frame(self, device_t_ns: int, host_t_ns: int, bodies: list[BodySample]) -> None:
        """Append one frame (positions (n_joints, 3) metres, state (n_joints,) per body)."""
        w = self._writer
        if w is None:
            raise OutputError(f"{self.path}: writer used outside its with block")
        if self._first_t is None:
            self._flush_t = host_t_ns
            _, m = codec.encode_info(self.info, host_t_ns)
            w.add_message(self._info_ch, host_t_ns, m.SerializeToString(), host_t_ns)
            self._first_t = host_t_ns
        if host_t_ns - self._flush_t >= self.flush_interval_s * 1e9:
            # a second of data (a replay runs faster than real time): the chunk closes before
            # this frame, so no chunk spans more than flush_interval_s
            self._flush()
            self._flush_t = host_t_ns
        msg = pb.BodyFrame(sensor=self.info.sensor, device_time_ns=int(device_t_ns), host_time_ns=int(host_t_ns),
                           joint_set=self.info.joint_set.name)
        for bid, p, st in bodies:
            msg.bodies.append(pb.Body(body_id=int(bid), position=np.asarray(p, dtype=np.float64).ravel(),
                                      tracking_state=np.asarray(st, dtype=np.uint8).tobytes()))
        w.add_message(self._body_ch, int(host_t_ns), msg.SerializeToString(), int(host_t_ns),
                      sequence=self.frames_written)
        self.frames_written += 1
        self._last_t = host_t_ns
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush()  # a second of wall time: what a slow device sent is on disk

    def _flush(self) -> None:
        assert self._writer is not None and self._fh is not None
        self._writer.flush()  # closes the open chunk and writes it with its message index
        if self.fsync:
            os.fsync(self._fh.fileno())
        self._last_flush = time.monotonic()
        self.flushes += 1

    def summary(self) -> dict[str, object]:
        span = (self._last_t - self._first_t) / 1e9 if self._first_t is not None and self._last_t is not None else 0.0
        return {"sensor": self.info.sensor, "frames": self.frames_written, "span_s": span,
                "flushes": self.flushes, "flush_interval_s": self.flush_interval_s, "source": self.info.source}

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        # finish even after an exception (Ctrl-C, device error): what was captured is kept
        if self._writer is not None:
            summ = {"capture": json.dumps(self.summary(), sort_keys=True, default=_jsonable)}
            self._writer.add_metadata(SUMMARY, summ)
            self._writer.finish()
            self._writer = None
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None
