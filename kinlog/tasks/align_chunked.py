"""The align and re-align tasks' path for a session longer than ``align.chunk_s``: estimate
with bounded memory, then align, write and log one chunk at a time
(:class:`kinlog.stages.align.chunked.ChunkedAlign`), so peak memory does not grow with the
session's length.

Each chunk's core goes to ``aligned.mcap`` (``/aligned/<sensor>/body``, the ``/truth/...``
frames logged in it, the Foxglove scene) and ``aligned.rrd`` before the next chunk is read;
the calibrations, the Foxglove transforms and the summary follow at the end.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.io import McapOut, Provenance, Recording, codec, read_skeletons, read_truth
from kinlog.stages.align import AlignParams
from kinlog.stages.align.chunked import ChunkedAlign, ChunkOut, Source, is_chunked
from kinlog.types import Calibration


def clean_source(rec: Recording) -> Source:
    """A recording's ``/clean/<sensor>/body`` channels as a :class:`Source` (read by window)."""
    sensors = rec.sensors("clean")
    chans = [rec.channels[codec.stage_topic("clean", s)] for s in sensors]
    counts = {s: int(c.count) for s, c in zip(sensors, chans, strict=True)}
    start = min((c.start_ns for c in chans if c.count), default=rec.start_ns)
    end = max((c.end_ns for c in chans if c.count), default=rec.end_ns)
    return Source(lambda w: read_skeletons(rec, "clean", window=w), int(start), int(end), counts)


def wants_chunks(rec: Recording, params: AlignParams) -> bool:
    """Whether ``rec``'s cleaned session spans more than one chunk of ``params.chunk_s``."""
    chans = {s: rec.channels[codec.stage_topic("clean", s)] for s in rec.sensors("clean")}
    chans = {s: c for s, c in chans.items() if c.count}
    return is_chunked({s: c.start_ns for s, c in chans.items()}, {s: c.end_ns for s, c in chans.items()},
                      params.chunk_s)


def align_in_chunks(rec: Recording, out_path: str | Path, params: AlignParams, provenance_of: Any, *,
                    calibrations: dict[str, Calibration] | None = None, use_calibration_clocks: bool = False,
                    truth: bool = False, foxglove: bool = False, rrd: tuple[Path, str, Any] | None = None,
                    extra_summary: dict[str, Any] | None = None) -> tuple[ChunkedAlign, dict[str, Any]]:
    """Align ``rec`` chunk by chunk into ``out_path``.

    provenance_of: ChunkedAlign -> Provenance (the resolved reference is known only after
    estimating). truth: copy the ``/truth`` channels chunk by chunk; foxglove: write the
    scene; rrd: (path, session id, SessionInfo) to log ``aligned.rrd`` chunk by chunk;
    extra_summary: entries added to the summary.
    Returns (the ChunkedAlign, its summary with ``foxglove`` when written). Raises what
    :class:`ChunkedAlign` and the writers raise; nothing is left behind on an error.
    """
    ca = ChunkedAlign(clean_source(rec), params, calibrations, use_calibration_clocks=use_calibration_clocks)
    provenance: Provenance = provenance_of(ca)
    scene = _Scene(ca, rec.path) if foxglove else None
    with contextlib.ExitStack() as stack:
        out = stack.enter_context(McapOut(out_path, provenance))
        log = None
        if rrd is not None:
            from kinlog.viz.align import ChunkedAlignLog

            log = stack.enter_context(ChunkedAlignLog(rrd[0], rrd[1], ca, rrd[2]))
        has_truth = truth and codec.TRUTH_BODY_TOPIC in rec.channels
        for co in ca.chunks():
            for sk in co.aligned.values():
                out.write_skeletons("aligned", sk)
            if has_truth:
                _write_truth(out, rec, co, co.chunk.index == len(ca.plan) - 1)
            if scene is not None:
                scene.write(out, co)
            if log is not None:
                log.chunk(co)
        res = ca.result()
        t0 = int(ca.t_ns[ca.reference][0])
        for cal in res.calibrations.values():
            out.write_calibration(cal, t0)
        summary = dict(res.summary) | (extra_summary or {})
        if scene is not None:
            summary["foxglove"] = scene.finish(out, res.calibrations)
        out.add_summary("align", summary)
        if log is not None:
            log.finish(res)
    return ca, summary


def _write_truth(out: McapOut, rec: Recording, co: ChunkOut, last: bool) -> None:
    """The ``/truth`` frames logged in the chunk's core (the sensor poses with the first chunk;
    the first and the last chunk also take what the truth holds before and after the sensors)."""
    lo = co.chunk.start_ns if co.chunk.index else -(1 << 62)
    tr = read_truth(rec, window=(lo, 1 << 62 if last else co.chunk.stop_ns))
    if tr is None:
        return
    poses = {codec.truth_sensor_topic(s) for s in tr.poses}
    for topic, items in codec.encode_truth(tr).items():
        if co.chunk.index == 0 or topic not in poses:
            out.write(topic, items)


class _Scene:
    """The Foxglove scene of the aligned sensors, written chunk by chunk (levelled once, from
    the estimate's subsample of aligned joints)."""

    def __init__(self, ca: ChunkedAlign, clean_path: Path) -> None:
        from kinlog.viz import foxglove as fx
        from kinlog.viz.level import estimate_level
        from kinlog.viz.rr import sensor_color
        from kinlog.viz.session import session_info

        self.fx = fx
        self.ok = fx.available()
        sess = session_info(clean_path)
        self.colors = {s: sensor_color(sess.sensor_index(s, i)) for i, s in enumerate(ca.sensors)}
        ups = np.array([ca.transforms[s].rotation @ np.array([0.0, 1.0, 0.0]) for s in ca.sensors])
        self.level = estimate_level(ca.level_positions, list(ca.joint_set.joints), ups) if self.ok else None
        self.first_t: int | None = None

    def write(self, out: McapOut, co: ChunkOut) -> None:
        if not self.ok or self.level is None:
            return
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        fx = self.fx
        skel = [fx.SceneSkeleton(s, sk.t_ns, sk.positions, sk.valid, self.colors[s]) for s, sk in co.aligned.items()]
        scene = fx.scene_bytes(skel, next(iter(co.aligned.values())).joint_set.bone_index, self.level)
        if scene:
            out.write(fx.SCENE_TOPIC, scene, SceneUpdate)
            if self.first_t is None:
                self.first_t = scene[0][0]

    def finish(self, out: McapOut, calibrations: dict[str, Calibration]) -> str:
        if not self.ok:
            return self.fx.NOT_INSTALLED
        if self.first_t is None or self.level is None:
            return "not written: no skeletons"
        out.write(self.fx.TF_TOPIC, self.fx.frame_transforms(calibrations, self.level, self.first_t))
        return "written"
