"""Adapter tasks: write a session's ``raw.mcap`` from a source, with provenance.

Stages recorded: ``import`` (NTU, Azure JSON, long CSV), ``merge``, ``capture``, ``recover``.
Every function returns a summary dict (also stored in the file's ``kinlog.summary``).
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from kinlog.adapters._common import BadFrames
from kinlog.errors import OutputError, ParameterError
from kinlog.io import McapOut, Provenance, input_record, new_session_id, sha256_file
from kinlog.layout import REFERENCE
from kinlog.types import RawBodies, SensorInfo

log = logging.getLogger(__name__)


def _raw_summary(raws: Mapping[str, RawBodies]) -> dict[str, Any]:
    out = {}
    for s, r in raws.items():
        span = (int(r.t_ns[-1]) - int(r.t_ns[0])) / 1e9 if r.n_frames else 0.0
        out[s] = {"frames": r.n_frames, "max_bodies": r.max_bodies, "span_s": span,
                  "joint_set": r.joint_set.name,
                  "frames_without_body": int((r.body_count == 0).sum())}
    return out


def write_session(output: str | Path, raws: Mapping[str, RawBodies], infos: Mapping[str, SensorInfo],
                  provenance: Provenance, summary: dict[str, Any]) -> dict[str, Any]:
    """Write raw channels of every sensor (info first) and the summary; returns the summary.

    Raises InputError naming the source when a position is outside the physically possible
    (the reader would refuse the file; checked before anything is written)."""
    from kinlog.io.reader import check_plausible

    source = Path(", ".join(str(i.get("path", "")) for i in provenance.inputs) or str(output))
    for s, raw in raws.items():
        check_plausible(source, f"sensor {s}", raw.t_ns, raw.positions, np.isinf(raw.positions).any(axis=-1))
    with McapOut(output, provenance) as out:
        for s, raw in raws.items():
            out.write_raw(raw, infos.get(s))
        for k, v in summary.items():
            out.add_summary(k, v)
    return summary


def _bad_summary(bad: Mapping[str, BadFrames]) -> dict[str, Any]:
    return {s: b.to_json() for s, b in bad.items()}


def import_ntu(paths: Sequence[str | Path], output: str | Path, *, skip_bad_frames: bool = False) -> dict[str, Any]:
    """NTU RGB+D ``.skeleton`` files of one performance -> ``output`` (one sensor per camera)."""
    from kinlog.adapters.ntu import read_ntu_session

    sess = read_ntu_session(paths, skip_bad_frames=skip_bad_frames)
    hashes = sorted(sha256_file(p) for p in paths)
    sid = new_session_id(f"ntu:{sess.performance}:{','.join(hashes)}")
    params = {"format": "ntu", "skip_bad_frames": skip_bad_frames, "performance": sess.performance,
              "nominal_rate_hz": 30.0, "timestamps": "synthesised from frame index at the nominal rate",
              "sensors": {s: info.source for s, info in sess.infos.items()},
              "camera_to_sensor": "Cxxx -> kinect<int(xxx)>"}
    prov = Provenance("import", sid, params=params, inputs=tuple(input_record(p, "ntu") for p in paths))
    summary = {"import": {"format": "ntu", "performance": sess.performance, "sensors": _raw_summary(sess.raws),
                          "declared_frames": {s: f.declared_frames for s, f in sess.files.items()},
                          "bad_frames": _bad_summary(sess.bad),
                          "skipped_frames": sum(b.count for b in sess.bad.values())}}
    return write_session(output, sess.raws, sess.infos, prov, summary)


def import_azure_json(path: str | Path, output: str | Path, *, sensor: str = "kinect1",
                      skip_bad_frames: bool = False) -> dict[str, Any]:
    """One Azure Kinect offline-processor JSON -> ``output`` with one sensor."""
    from kinlog.adapters.azure_json import read_azure_json

    f = read_azure_json(path, sensor, skip_bad_frames=skip_bad_frames)
    sid = new_session_id(f"azure-json:{sha256_file(path)}:{sensor}")
    prov = Provenance("import", sid, params={"format": "azure-json", "sensor": sensor,
                                             "skip_bad_frames": skip_bad_frames, "sdk_version": f.sdk_version},
                      inputs=(input_record(path, "azure-json"),))
    summary = {"import": {"format": "azure-json", "sensors": _raw_summary({sensor: f.raw}),
                          "bad_frames": _bad_summary({sensor: f.bad}), "skipped_frames": f.bad.count}}
    return write_session(output, {sensor: f.raw}, {sensor: f.info}, prov, summary)


def import_csv(path: str | Path, output: str | Path, *, joint_set: str | None = None,
               skip_bad_frames: bool = False) -> dict[str, Any]:
    """A long CSV (``kinlog.adapters.csv_long``) -> ``output``, one sensor per ``sensor`` value."""
    from kinlog.adapters.csv_long import read_csv_long

    f = read_csv_long(path, joint_set_name=joint_set, skip_bad_frames=skip_bad_frames)
    sid = new_session_id(f"csv:{sha256_file(path)}")
    prov = Provenance("import", sid, params={"format": "csv", "joint_set": f.joint_set.name,
                                             "skip_bad_frames": skip_bad_frames},
                      inputs=(input_record(path, "csv"),))
    summary = {"import": {"format": "csv", "sensors": _raw_summary(f.raws),
                          "bad_frames": _bad_summary({"file": f.bad}), "skipped_frames": f.bad.count}}
    return write_session(output, f.raws, f.infos, prov, summary)


def run_merge(paths: Sequence[str | Path], output: str | Path, *, rename: Sequence[str] = ()) -> dict[str, Any]:
    """Per-PC raw recordings -> one session ``output`` (see ``kinlog.adapters.merge``)."""
    from kinlog.adapters.merge import merge_recordings, parse_renames

    m = merge_recordings(paths, parse_renames(rename))
    sid = new_session_id("merge:" + ",".join(sorted(f"{v}:{sha256_file(k)}" for k, v in m.session_ids.items())))
    prov = Provenance("merge", sid, params={"sources": m.sources, "renamed": m.renamed, "rename": list(rename),
                                            "input_sessions": m.session_ids},
                      inputs=tuple(input_record(p, "raw") for p in paths))
    summary = {"merge": {"sources": m.sources, "renamed": m.renamed, "sensors": _raw_summary(m.raws)}}
    return write_session(output, m.raws, m.infos, prov, summary)


def run_recover(broken: str | Path, fixed: str | Path) -> dict[str, Any]:
    """A truncated MCAP -> a valid one with what was complete (provenance stage ``recover``)."""
    from kinlog.adapters.recover import recover

    return recover(broken, fixed)


def run_capture(device: Any, output: str | Path, *, seconds: float | None = None, max_frames: int | None = None,
                flush_interval_s: float = 1.0, session_id: str | None = None) -> dict[str, Any]:
    """Capture frames from ``device`` (a ``kinlog.adapters.capture.Device``) into ``output``.

    Stops after ``seconds`` of host time, ``max_frames`` frames, at the end of the device's
    stream, or at the first frame after Ctrl-C / SIGTERM; the file is then finished properly.
    A kill (SIGKILL, power loss) leaves a file for ``kinlog recover`` that lacks at most the
    last ``flush_interval_s``. Raises DeviceError (device/SDK missing), OutputError (``output``
    exists), ParameterError.
    """
    from kinlog.adapters.capture.writer import StreamingRawWriter

    if seconds is not None and seconds <= 0:
        raise ParameterError(f"--seconds must be > 0, got {seconds}")
    if flush_interval_s <= 0:
        raise ParameterError(f"flush interval must be > 0, got {flush_interval_s}")
    if Path(output).exists():
        raise OutputError(f"{output}: exists; capture never overwrites a recording")
    device.open()
    info = device.info
    sid = session_id or new_session_id()
    prov = Provenance("capture", sid, params={"device": info.model, "sensor": info.sensor, "source": info.source,
                                              "seconds": seconds, "max_frames": max_frames,
                                              "flush_interval_s": flush_interval_s})
    stop: list[int] = []

    def _request_stop(signum: int, frame: FrameType | None) -> None:
        # only note it: raising here could interrupt the MCAP writer in the middle of a record
        stop.append(signum)

    old = {}
    if _main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, _request_stop)
    reason = "device stream ended"
    try:
        with StreamingRawWriter(output, prov, info, flush_interval_s=flush_interval_s) as w:
            start = time.monotonic()
            for dev_t, host_t, bodies in device.frames():
                w.write_frame(dev_t, host_t, bodies)
                if stop:
                    reason = f"stopped by {signal.Signals(stop[0]).name}"
                    break
                if max_frames is not None and w.frames_written >= max_frames:
                    reason = "max frames"
                    break
                if seconds is not None and time.monotonic() - start >= seconds:
                    reason = "time limit"
                    break
            summary = w.summary() | {"stopped": reason}
    finally:
        device.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return {"capture": summary}


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def import_reference(path: str | Path, output: str | Path, *, fmt: str | None = None,
                     marker_map: str | Path | None = None) -> dict[str, Any]:
    """A mocap file (TRC or C3D) -> ``/reference/info`` + ``/reference/body`` in ``output``.

    ``output``: an .mcap path, or an existing session folder (then ``<folder>/reference.mcap``,
    and the session id is the folder's ``raw.mcap``'s). Like every adapter output the file is
    never overwritten (OutputError). Returns the summary (also stored in ``kinlog.summary``).
    """
    from kinlog.adapters.mocap import read_mocap
    from kinlog.io import Recording

    out = Path(output)
    if out.is_dir():
        out = out / REFERENCE
    ref, summary = read_mocap(path, fmt, marker_map)
    _check_reference(Path(path), ref)
    sid = None
    raw = out.parent / "raw.mcap"
    if raw.is_file():
        prov_raw = Recording(raw).provenance
        sid = prov_raw.session_id if prov_raw else None
    sid = sid or new_session_id(f"reference:{sha256_file(path)}")
    inputs = [input_record(path, summary["format"])]
    if marker_map is not None:
        inputs.append(input_record(marker_map, "marker-map"))
    prov = Provenance("import", sid, params={"format": summary["format"], "marker_map": summary["marker_map"]},
                      inputs=tuple(inputs))
    with McapOut(out, prov) as mc:
        mc.write_reference(ref)
        mc.add_summary("import", summary)
    return summary | {"output": str(out)}


def _check_reference(path: Path, ref: Any) -> None:
    """Refuse a mocap series no reader should pass on: times not strictly increasing, or
    positions outside the physically possible (checked before anything is written)."""
    from kinlog.errors import FormatError
    from kinlog.io.reader import check_plausible

    if ref.t_ns.size > 1 and not np.all(np.diff(ref.t_ns) > 0):
        k = int(np.argmax(np.diff(ref.t_ns) <= 0)) + 1
        raise FormatError(f"{path}: frame {k}'s time does not come after the previous frame's (times must increase)")
    check_plausible(path, "/reference/body", ref.t_ns, ref.positions, ref.valid)

