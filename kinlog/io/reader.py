"""Reading kinlog MCAP recordings into numpy arrays, with one clear error per bad input."""

from __future__ import annotations

import functools
import json
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError
from mcap.records import Channel, Schema

from kinlog.errors import EmptyInputError, InputError, KinlogError, SchemaError
from kinlog.io import codec
from kinlog.io.cache import CACHE
from kinlog.io.integrity import READ_ERRORS, file_key, iter_chunk_messages, read_summary, recover_hint, verify_file
from kinlog.io.peek import check_mcap_file, provenance_from
from kinlog.io.provenance import SUMMARY, Provenance
from kinlog.layout import REFERENCE
from kinlog.schemas import kinlog_pb2 as pb
from kinlog.types import Calibration, FusionWeights, RawBodies, Reference, SensorInfo, Skeletons, Truth

log = logging.getLogger(__name__)

Window = tuple[int, int] | None  # [start_ns, stop_ns) of log time; None = the whole recording

MAGIC = b"\x89MCAP0\r\n"
MAX_ABS_POSITION_M = 20.0  # no Kinect sees a joint farther than this; beyond it the data is damaged

# schema name -> protobuf class, from the one topic-kind table in codec
_PB_TYPES = {cls.DESCRIPTOR.full_name: cls for cls in codec.PB_BY_KIND.values()}


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    schema: str
    encoding: str
    count: int
    start_ns: int
    end_ns: int


class Recording:
    """One MCAP file opened for reading, validated up front.

    Raises InputError for a missing, non-MCAP, truncated or corrupt file (summary and data
    section CRCs are checked on opening, each chunk's CRC when it is read; ``verify=False``
    skips the first, for a quick look at the metadata), EmptyInputError for a file with no
    messages.
    """

    def __init__(self, path: str | Path, *, verify: bool = True) -> None:
        self.path = Path(path)
        check_mcap_file(self.path)
        if verify:
            try:
                verify_file(self.path)
            except READ_ERRORS as err:
                raise InputError(f"{self.path}: corrupt MCAP ({type(err).__name__}: {err}); "
                                 f"{recover_hint(self.path)}") from err
        try:  # parsed once per unchanged file in a process (kinlog.io.integrity.read_summary)
            summary, self.metadata_records = read_summary(self.path)
        except READ_ERRORS as err:
            raise InputError(f"{self.path}: corrupt MCAP ({err}); {recover_hint(self.path)}") from err
        if summary is None:
            raise InputError(f"{self.path}: MCAP has no summary section; try `kinlog recover`")
        self._summary = summary
        self.key = file_key(self.path)  # what the decoded-series cache knows this version of the file by
        stats = summary.statistics
        counts = stats.channel_message_counts if stats else {}
        self.channels: dict[str, ChannelInfo] = {}
        self._chan_by_id: dict[int, Channel] = dict(summary.channels)
        starts, ends = _channel_spans((self.key, id(summary)), summary)
        for cid, ch in summary.channels.items():
            sc: Schema | None = summary.schemas.get(ch.schema_id)
            self.channels[ch.topic] = ChannelInfo(
                topic=ch.topic, schema=sc.name if sc else "", encoding=ch.message_encoding,
                count=int(counts.get(cid, 0)), start_ns=starts.get(cid, 0), end_ns=ends.get(cid, 0),
            )
        self._field_types: dict[str, dict[int, int] | None] = {
            ch.topic: _stored_field_types(summary.schemas.get(ch.schema_id)) for ch in summary.channels.values()
        }
        self.message_count = int(stats.message_count) if stats else 0
        self.start_ns = int(stats.message_start_time) if stats else 0
        self.end_ns = int(stats.message_end_time) if stats else 0

    def exact_spans(self) -> dict[str, tuple[int, int]]:
        """topic -> (first, last) log time, by reading every message record (not decoding)."""
        spans: dict[str, tuple[int, int]] = {}
        for topic, message in self._iter_messages(list(self.channels)):
            lo, hi = spans.get(topic, (message.log_time, message.log_time))
            spans[topic] = (min(lo, message.log_time), max(hi, message.log_time))
        return spans

    def _iter_messages(self, topics: list[str], window: Window = None) -> Iterable[tuple[str, Any]]:
        """(topic, mcap Message) of ``topics`` in storage order, every chunk's CRC checked
        (only log times in ``window`` = [start_ns, stop_ns) when it is given)."""
        ids = {cid: ch.topic for cid, ch in self._chan_by_id.items() if ch.topic in set(topics)}
        try:
            with open(self.path, "rb") as fh:
                for message in iter_chunk_messages(self.path, fh, self._summary, ids, window):
                    yield ids[message.channel_id], message
        except KinlogError:
            raise
        except READ_ERRORS as err:
            raise InputError(f"{self.path}: corrupt MCAP data ({err}); {recover_hint(self.path)}") from err

    # -- metadata -------------------------------------------------------------

    @property
    def provenance(self) -> Provenance | None:
        """The file's provenance, or None when it has none or it cannot be parsed (a file
        written by another tool: the data alone then identifies the session)."""
        return provenance_from(self.path, self.metadata_records)

    def summary_record(self) -> dict[str, Any]:
        """The stage's summary metadata, JSON-decoded values."""
        rec = self.metadata_records.get(SUMMARY, {})
        return {k: json.loads(v) for k, v in rec.items()}

    # -- topics -----------------------------------------------------------------

    def sensors(self, kind: str = "body") -> list[str]:
        """Sensor names that have a channel of ``kind`` (body, clean, aligned, calibration...)."""
        out = []
        for topic in self.channels:
            k, s = codec.topic_kind(topic)
            if k == kind and s:
                out.append(s)
        return sorted(out, key=_natural)

    def require(self, topic: str, kind: str) -> ChannelInfo:
        """Check a channel exists, has the expected schema, and holds messages."""
        ch = self.channels.get(topic)
        if ch is None:
            raise InputError(f"{self.path}: no channel {topic}")
        want = codec.SCHEMA_BY_KIND[kind]
        if ch.encoding != "protobuf" or ch.schema != want:
            msg = (f"{self.path}: channel {topic} has schema {ch.schema or '<none>'!r} ({ch.encoding}), "
                   f"expected {want!r}")
            raise SchemaError(msg)
        if ch.count == 0:
            raise EmptyInputError(f"{self.path}: channel {topic} is empty")
        stored = self._field_types.get(topic)
        if stored is not None and stored != _our_field_types(want):
            msg = (f"{self.path}: channel {topic} was written with another version of the {want} schema "
                   f"(field types differ from this kinlog's schemas/kinlog.proto); re-create it with this version")
            raise SchemaError(msg)
        return ch

    def raw_messages(self, topics: Iterable[str], window: Window = None) -> dict[str, list[bytes]]:
        """Serialized messages of each topic, each topic in log-time order: topic -> list of bytes.

        Reads the file once in storage order and sorts each topic by log time (stable), which
        is cheaper than the reader's merged time order across chunks. ``window`` =
        (start_ns, stop_ns): only the messages logged in [start_ns, stop_ns); only the chunks
        that hold them are read, so a long recording is read a time window at a time.
        """
        topics = list(topics)
        data: dict[str, list[bytes]] = {t: [] for t in topics}
        times: dict[str, list[int]] = {t: [] for t in topics}
        for topic, message in self._iter_messages(topics, window):
            data[topic].append(message.data)
            times[topic].append(message.log_time)
        for t in topics:
            ts = np.asarray(times[t], dtype=np.uint64)
            if ts.size > 1 and (np.diff(ts.astype(np.int64)) < 0).any():
                order = np.argsort(ts, kind="stable")
                data[t] = [data[t][i] for i in order.tolist()]
        return data

    def messages(self, topics: Iterable[str], window: Window = None) -> dict[str, list[Any]]:
        """Decoded messages of each topic, in log-time order: topic -> list of protobuf messages."""
        raw = self.raw_messages(topics, window)
        out: dict[str, list[Any]] = {}
        for t, datas in raw.items():
            cls = _PB_TYPES[self.channels[t].schema]
            out[t] = [_parse(cls, d, self.path, t) for d in datas]
        return out


_spans: dict[Any, tuple[dict[int, int], dict[int, int]]] = {}  # file key -> channel spans (first opens)


def _channel_spans(key: Any, summary: Any) -> tuple[dict[int, int], dict[int, int]]:
    """channel id -> first and -> last indexed log time (ns) over the chunk indexes, computed once
    per unchanged file in this process (a 1-hour file has ~30,000 chunks; a run opens it often)."""
    hit = _spans.pop(key, None)
    if hit is None:
        starts: dict[int, int] = {}
        ends: dict[int, int] = {}
        for ci in summary.chunk_indexes:
            for cid in ci.message_index_offsets:
                starts[cid] = min(starts.get(cid, ci.message_start_time), ci.message_start_time)
                ends[cid] = max(ends.get(cid, ci.message_end_time), ci.message_end_time)
        hit = (starts, ends)
    _spans[key] = hit
    while len(_spans) > 16:
        _spans.pop(next(iter(_spans)))
    return hit


def _parse(cls: Any, data: bytes, path: Path, topic: str) -> Any:
    """One serialized message of ``topic`` as a ``cls`` protobuf message.

    Raises SchemaError naming the file and channel when the bytes are not a ``cls`` message
    (protobuf's DecodeError: corrupt wire format, truncated, bad UTF-8); anything else (a bug)
    propagates unchanged.
    """
    try:
        return cls.FromString(data)
    except DecodeError as err:
        msg = f"{path}: a message on {topic} does not decode as {cls.DESCRIPTOR.full_name} ({err})"
        raise SchemaError(msg) from err


def peek_provenance(path: str | Path) -> str | None:
    """The stage in the provenance of the MCAP file at ``path``, without checking its CRCs
    (to judge whether a file may be replaced); None when it has none or cannot be read."""
    try:
        prov = Recording(path, verify=False).provenance
    except KinlogError:
        return None
    return prov.stage if prov is not None and prov.stage else None


def _stored_field_types(schema: Schema | None) -> dict[int, int] | None:
    """field number -> protobuf field type of the schema's message, from the file's descriptor set."""
    if schema is None or schema.encoding != "protobuf":
        return None
    from google.protobuf import descriptor_pb2

    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    except DecodeError:  # not a descriptor set: let the message decoding judge
        return None
    pkg, _, name = schema.name.rpartition(".")
    for f in fds.file:
        if f.package == pkg:
            for m in f.message_type:
                if m.name == name:
                    return {fd.number: fd.type for fd in m.field}
    return None


@functools.lru_cache(maxsize=64)
def _our_field_types(full_name: str) -> dict[int, int]:
    from google.protobuf import descriptor_pb2

    proto = descriptor_pb2.DescriptorProto()
    _PB_TYPES[full_name].DESCRIPTOR.CopyToProto(proto)
    return {fd.number: fd.type for fd in proto.field}


def _natural(s: str) -> tuple[Any, ...]:
    import re

    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", s))


# --- bulk readers ---------------------------------------------------------------


def _open(src: str | Path | Recording) -> Recording:
    return src if isinstance(src, Recording) else Recording(src)


def _whole(rec: Recording, window: Window) -> Window:
    """``window``, or None when it holds every message of the file (a session of one chunk)."""
    if window is not None and window[0] <= rec.start_ns and window[1] > rec.end_ns:
        return None
    return window


def _read_decoded(rec: Recording, topics: list[str], window: Window, decode: Any) -> dict[str, Any]:
    """topic -> ``decode(topic, serialized messages)`` of each topic. A whole-file read goes
    through the decoded-series cache (``kinlog.io.cache``): only the topics it does not hold are
    read, in one pass, and what is decoded is kept (read-only). A time window is read from the file."""
    window = _whole(rec, window)
    if window is not None:
        datas = rec.raw_messages(topics, window)
        return {t: decode(t, datas.pop(t)) for t in topics}
    out = {t: CACHE.get(rec.key, t) for t in topics}
    missing = [t for t, v in out.items() if v is None]
    if missing:
        datas = rec.raw_messages(missing)
        for t in missing:
            out[t] = CACHE.put(rec.key, t, decode(t, datas.pop(t)))
    return out


def _cached(rec: Recording, what: str, load: Any) -> Any:
    """``load()``, or what the cache holds for ``what`` of this file (kept there, read-only)."""
    hit = CACHE.get(rec.key, what)
    return hit if hit is not None else CACHE.put(rec.key, what, load())


def read_raw(src: str | Path | Recording, sensors: Iterable[str] | None = None, *,
             window: Window = None) -> dict[str, RawBodies]:
    """All (or the named) sensors' raw body channels (the frames logged in ``window`` =
    [start_ns, stop_ns) when given). Raises EmptyInputError if there are none."""
    rec = _open(src)
    names = list(sensors) if sensors is not None else rec.sensors("body")
    if not names:
        raise EmptyInputError(f"{rec.path}: no /kinect/<sensor>/body channels")
    topics = {codec.raw_topic(s): s for s in names}
    for t in topics:
        rec.require(t, "body")
    got = _read_decoded(rec, list(topics), window, lambda t, d: _decoded(rec, codec.decode_raw, topics[t], t, d))
    return {s: got[t] for t, s in topics.items()}


def read_infos(src: str | Path | Recording) -> dict[str, SensorInfo]:
    rec = _open(src)
    names = rec.sensors("info")
    topics = [codec.info_topic(s) for s in names]
    for t in topics:
        rec.require(t, "info")

    def load() -> dict[str, SensorInfo]:
        msgs = rec.messages(topics)
        return {s: codec.decode_info(msgs[codec.info_topic(s)][0]) for s in names}

    return dict(_cached(rec, "infos", load))


def read_skeletons(src: str | Path | Recording, prefix: str,
                   sensors: Iterable[str] | None = None, *, window: Window = None) -> dict[str, Skeletons]:
    """``/<prefix>/<sensor>/body`` channels (prefix ``clean`` or ``aligned``); only the frames
    logged in ``window`` = [start_ns, stop_ns) when given (a sensor with none has 0 frames)."""
    rec = _open(src)
    names = list(sensors) if sensors is not None else rec.sensors(prefix)
    if not names:
        raise EmptyInputError(f"{rec.path}: no /{prefix}/<sensor>/body channels")
    topics = {codec.stage_topic(prefix, s): s for s in names}
    for t in topics:
        rec.require(t, prefix)
    got = _read_decoded(rec, list(topics), window,
                        lambda t, d: _decoded(rec, codec.decode_skeletons, topics[t], t, d))
    return {s: got[t] for t, s in topics.items()}


def read_calibrations(src: str | Path | Recording) -> dict[str, Calibration]:
    rec = _open(src)
    names = rec.sensors("calibration")
    topics = [codec.calibration_topic(s) for s in names]
    for t in topics:
        rec.require(t, "calibration")

    def load() -> dict[str, Calibration]:
        msgs = rec.messages(topics)
        return {s: codec.decode_calibration(msgs[codec.calibration_topic(s)][-1]) for s in names}

    return dict(_cached(rec, "calibrations", load))


def read_fused(src: str | Path | Recording, *, window: Window = None) -> tuple[Skeletons, str, Any]:
    """(fused Skeletons, method name, n_sensors uint8 (n_frames, n_joints)); the frames logged
    in ``window`` = [start_ns, stop_ns) when given."""
    rec = _open(src)
    rec.require(codec.FUSED_TOPIC, "fused")

    def decode(topic: str, datas: list[bytes]) -> tuple[Skeletons, str, Any]:
        out = _guard(rec, topic, lambda: codec.decode_fused(datas, str(rec.path)))
        check_plausible(rec.path, topic, out[0].t_ns, out[0].positions, out[0].valid)
        return out

    return _read_decoded(rec, [codec.FUSED_TOPIC], window, decode)[codec.FUSED_TOPIC]


def read_weights(src: str | Path | Recording, *, window: Window = None) -> FusionWeights:
    rec = _open(src)
    rec.require(codec.WEIGHTS_TOPIC, "weights")
    got = _read_decoded(rec, [codec.WEIGHTS_TOPIC], window,
                        lambda t, d: _guard(rec, t, lambda: codec.decode_weights(d)))
    return got[codec.WEIGHTS_TOPIC]


def has_truth(src: str | Path | Recording) -> bool:
    return codec.TRUTH_BODY_TOPIC in _open(src).channels


def read_truth(src: str | Path | Recording, *, window: Window = None) -> Truth | None:
    """The simulator's truth, or None when the file has no /truth channels; its per-frame
    channels (body, faults) only in ``window`` = [start_ns, stop_ns) when given (the sensor
    poses, logged once, always)."""
    rec = _open(src)
    if codec.TRUTH_BODY_TOPIC not in rec.channels:
        return None
    rec.require(codec.TRUTH_BODY_TOPIC, "truth_body")
    window = _whole(rec, window)
    if window is None:
        return _cached(rec, "truth", lambda: _load_truth(rec, None))
    return _load_truth(rec, window)


def _load_truth(rec: Recording, window: Window) -> Truth:
    pose_sensors = rec.sensors("truth_sensor")
    fault_sensors = rec.sensors("truth_faults")
    frames = [codec.TRUTH_BODY_TOPIC] + [codec.truth_faults_topic(s) for s in fault_sensors]
    datas = rec.raw_messages(frames, window)
    datas.update(rec.raw_messages([codec.truth_sensor_topic(s) for s in pose_sensors]))
    poses = {s: _parse(pb.TruthSensor, datas[codec.truth_sensor_topic(s)][0], rec.path, codec.truth_sensor_topic(s))
             for s in pose_sensors}
    return _guard(rec, codec.TRUTH_BODY_TOPIC, lambda: codec.decode_truth(
        datas[codec.TRUTH_BODY_TOPIC], poses, {s: datas[codec.truth_faults_topic(s)] for s in fault_sensors}))


def has_reference(src: str | Path | Recording) -> bool:
    return codec.REFERENCE_TOPIC in _open(src).channels


def read_reference(src: str | Path | Recording) -> Reference:
    """The ``/reference`` channels (mocap ground truth, ``kinlog import trc|c3d``) of ``src``.

    Returns a ``kinlog.types.Reference``: ``t_ns`` int64 (n,) on the reference's own clock,
    ``positions`` float64 (n, J, 3) metres in the reference's frame (``frame``), ``valid`` bool
    (n, J), ``joint_set`` (names: ``joint_names``), plus rate, units and marker mapping.
    Raises InputError when the file has no ``/reference/body`` (or is not a kinlog MCAP),
    SchemaError for a channel of the wrong schema. A session folder means its ``reference.mcap``.
    """
    if not isinstance(src, Recording) and Path(src).is_dir():
        src = Path(src) / REFERENCE
    rec = _open(src)
    if codec.REFERENCE_TOPIC not in rec.channels or codec.REFERENCE_INFO_TOPIC not in rec.channels:
        raise InputError(f"{rec.path}: no /reference/body and /reference/info channels "
                         "(import a mocap file with `kinlog import trc|c3d`)")
    rec.require(codec.REFERENCE_TOPIC, "reference_body")
    rec.require(codec.REFERENCE_INFO_TOPIC, "reference_info")
    datas = rec.raw_messages([codec.REFERENCE_TOPIC, codec.REFERENCE_INFO_TOPIC])
    info = _parse(pb.ReferenceInfo, datas[codec.REFERENCE_INFO_TOPIC][0], rec.path, codec.REFERENCE_INFO_TOPIC)
    return _guard(rec, codec.REFERENCE_TOPIC, lambda: codec.decode_reference(
        datas[codec.REFERENCE_TOPIC], info, str(rec.path)))


def _guard(rec: Recording, topic: str, fn: Any) -> Any:
    """Run a decoder, turning a decode failure (protobuf's DecodeError, or the ValueError,
    IndexError, KeyError, TypeError or OverflowError of messages whose fields do not fit
    together) into a SchemaError naming the file and channel; any other exception propagates."""
    try:
        return fn()
    except KinlogError:
        raise
    except DecodeError as err:  # not a protobuf message of the channel's schema
        raise SchemaError(f"{rec.path}: a message on {topic} does not decode ({err})") from err
    except (ValueError, IndexError, KeyError, TypeError, OverflowError) as err:
        raise SchemaError(f"{rec.path}: messages on {topic} do not decode ({type(err).__name__}: {err})") from err


def _decoded(rec: Recording, decode: Any, sensor: str, topic: str, datas: list[bytes]) -> Any:
    out = _guard(rec, topic, lambda: decode(sensor, datas, str(rec.path)))
    if isinstance(out, RawBodies):
        # raw data has no valid flag (NaN is a joint the sensor did not give); infinity is never real
        check_plausible(rec.path, topic, out.t_ns, out.positions, np.isinf(out.positions).any(axis=-1))
    else:
        check_plausible(rec.path, topic, out.t_ns, out.positions, out.valid)
    return out


def check_plausible(path: Path, topic: str, t_ns: np.ndarray, positions: np.ndarray, valid: np.ndarray) -> None:
    """Refuse positions no sensor can report: |x| > MAX_ABS_POSITION_M anywhere, or a
    non-finite value where the joint is valid.

    positions: float64 (n_frames, ..., n_joints, 3) metres; valid: bool (n_frames, ..., n_joints).
    Raises InputError naming the file, channel, frame and value.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.size == 0:
        return
    # the common case at half the cost: every non-NaN value in range (fmax/fmin skip NaN), no NaN where valid
    if max(np.fmax.reduce(pos, axis=None), -np.fmin.reduce(pos, axis=None)) <= MAX_ABS_POSITION_M and not (
            np.asarray(valid, dtype=bool) & np.isnan(pos).any(axis=-1)).any():
        return
    with np.errstate(invalid="ignore"):
        far = np.abs(pos) > MAX_ABS_POSITION_M
    bad = far.any(axis=-1) | (np.asarray(valid, dtype=bool) & ~np.isfinite(pos).all(axis=-1))
    if not bad.any():
        return
    idx = np.argwhere(bad)[0]
    f = int(idx[0])
    v = pos[tuple(idx)]
    t = int(t_ns[f]) if f < len(t_ns) else 0
    raise InputError(f"{path}: {topic} frame {f} (log time {t} ns) has a position {np.array2string(v, precision=3)} m: "
                     f"outside the physically possible (|x| <= {MAX_ABS_POSITION_M:g} m, finite where valid); "
                     f"the file is damaged or not in metres ({int(bad.sum())} such joints)")
