"""The fuse stage's I/O edges: aligned.mcap -> fuse -> fused.mcap (+ fused.rrd).

A session longer than ``FuseParams.chunk_s`` is read, fused and written a time chunk at a time
(:mod:`kinlog.stages.fuse.chunked`): fused.mcap's channels and fused.rrd get each chunk's frames
before the next chunk is read. The levelled frame of the Foxglove scene and of fused.rrd is
then estimated from the first chunk (a whole-session run estimates it from the whole session).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from kinlog.io import McapOut, Provenance, Recording, input_record, read_skeletons, session_id_of
from kinlog.io.codec import stage_topic
from kinlog.stages.chunks import Chunk
from kinlog.stages.fuse import FuseParams, fuse
from kinlog.stages.fuse.chunked import SummarySum, fuse_chunks, fuse_plan

log = logging.getLogger(__name__)


def run_fuse(aligned_path: str | Path, out_path: str | Path, params: FuseParams | None = None, *,
             rrd_path: str | Path | None = None, pipeline: str = "") -> dict[str, Any]:
    """Fuse a session: read ``/aligned/<sensor>/body`` from ``aligned_path``, write ``/fused/body``
    and ``/fused/weights`` to ``out_path`` (and ``fused.rrd`` when ``rrd_path`` is given).

    The stage summary is stored in the output's ``kinlog.summary`` record under ``fuse`` and
    returned.

    Raises:
        InputError / SchemaError / EmptyInputError: unreadable or empty aligned file.
        StageError: sensors not on one timeline. ParameterError: bad parameters.
        OutputError: the output cannot be written.
    """
    params = params if params is not None else FuseParams()
    rec = Recording(aligned_path)
    prov_in = rec.provenance
    session_id = session_id_of(prov_in, aligned_path)
    prov = Provenance(stage="fuse", session_id=session_id, params=dataclasses.asdict(params), pipeline=pipeline,
                      inputs=(input_record(aligned_path, prov_in.stage if prov_in else ""),))
    span = session_span(rec)
    plan = fuse_plan(span[0], span[1], params, span[2]) if span is not None else []
    if len(plan) > 1:
        return _run_chunked(rec, plan, (span[0], span[1]), out_path, params, prov, rrd_path, pipeline)  # type: ignore[index]
    aligned = read_skeletons(rec, "aligned")
    res = fuse(aligned, params)
    summary = dict(res.summary)
    cals, level = _views(rec, aligned, res, params.foxglove or rrd_path is not None)
    with McapOut(out_path, prov) as out:
        out.write_fused(res.fused, res.method, res.n_sensors)
        out.write_weights(res.weights)
        if params.foxglove:
            summary["foxglove"] = _scene(out, cals, level, res)
        out.add_summary("fuse", summary)
    if rrd_path is not None:
        from kinlog.viz.fuse import write_fuse_rrd
        from kinlog.viz.session import session_info

        write_fuse_rrd(rrd_path, session_id, aligned, res, session=session_info(out_path, pipeline=pipeline),
                       calibrations=cals, level=level)
    return summary


def _views(rec: Recording, aligned: dict[str, Any], res: Any, needed: bool) -> tuple[dict[str, Any], Any]:
    """(calibrations, levelled frame) for the Foxglove scene and fused.rrd: read and estimated
    once for both (from ``aligned``, as kinlog.viz.foxglove and kinlog.viz.fuse would)."""
    if not needed:
        return {}, None
    from kinlog.io import read_calibrations
    from kinlog.viz.level import camera_up_axes, estimate_level

    cals = read_calibrations(rec)
    level = estimate_level([sk.positions for sk in aligned.values()], list(res.fused.joint_set.joints),
                           camera_up_axes(cals))
    return cals, level


def _scene(out: McapOut, cals: dict[str, Any], level: Any, res: Any, fox: Any = None) -> str:
    """Write the fused skeleton's ``/foxglove/scene`` (and, once, ``/foxglove/tf``) into ``out``
    through ``fox`` (a FoxgloveChunks; a new one for a whole session); returns its status."""
    from kinlog.viz import foxglove as fx
    from kinlog.viz.fuse import FoxgloveChunks
    from kinlog.viz.rr import FUSED_COLOR

    fox = fox if fox is not None else FoxgloveChunks(out, cals, level, res.fused.joint_set.bone_index)
    f = res.fused
    fox.add([fx.SceneSkeleton("fused", f.t_ns, f.positions, f.valid, FUSED_COLOR)])
    return str(fox.status)


def session_span(rec: Recording) -> tuple[int, int, float] | None:
    """(first, last frame time (ns), frames per second) of the aligned body channels, from the
    file's index (nothing decoded); None when there are none (the whole-session read reports it)."""
    topics = [stage_topic("aligned", s) for s in rec.sensors("aligned")]
    chans = [rec.channels[t] for t in topics if t in rec.channels and rec.channels[t].count > 0]
    if not chans:
        return None
    start, end = min(c.start_ns for c in chans), max(c.end_ns for c in chans)
    if end <= start:
        return None
    return start, end, (max(c.count for c in chans) - 1) / ((end - start) * 1e-9)


def _run_chunked(rec: Recording, plan: list[Chunk], span: tuple[int, int], out_path: str | Path,
                 params: FuseParams, prov: Provenance, rrd_path: str | Path | None, pipeline: str) -> dict[str, Any]:
    """:func:`run_fuse` a chunk at a time (``plan`` has several chunks)."""
    from contextlib import ExitStack

    from kinlog.viz.fuse import FoxgloveChunks, FuseRrd

    sums = SummarySum()
    fox: FoxgloveChunks | None = None
    rrd: FuseRrd | None = None
    with ExitStack() as stack:
        out = stack.enter_context(McapOut(out_path, prov))
        chunks = fuse_chunks(lambda w: read_skeletons(rec, "aligned", window=w), plan, params, span)
        for k, (aligned, res) in enumerate(chunks):
            fused = res.fused
            if k == 0:  # one levelled frame for every chunk: the first chunk's
                cals, level = _views(rec, aligned, res, params.foxglove or rrd_path is not None)
                fox = FoxgloveChunks(out, cals, level, fused.joint_set.bone_index) if params.foxglove else None
                rrd = _open_rrd(stack, rrd_path, rec, out_path, prov.session_id, pipeline, fused.joint_set, level,
                                cals)
            out.write_fused(fused, res.method, res.n_sensors)
            out.write_weights(res.weights)
            if fox is not None:
                _scene(out, cals, level, res, fox)
            if rrd is not None:
                rrd.add(aligned, res)
            sums.add(res.summary)
        summary = sums.result()
        if fox is not None:
            summary["foxglove"] = fox.status
        summary["chunks"] = len(plan)
        out.add_summary("fuse", summary)
        if rrd is not None:
            rrd.finish()
    log.info("fuse %s: %d chunks, coverage %.3f", params.method, len(plan), summary.get("coverage", 0.0))
    return summary


def _open_rrd(stack: Any, rrd_path: str | Path | None, rec: Recording, out_path: str | Path, session_id: str,
              pipeline: str, js: Any, level: Any, cals: Any) -> Any:
    """fused.rrd opened for chunks (None without ``rrd_path``); closed with ``stack``. The
    session is described as a whole-session run describes it from the finished fused.mcap (its
    folder's name; the rest from the aligned input's provenance chain)."""
    if rrd_path is None:
        return None
    from kinlog.viz.fuse import FuseRrd
    from kinlog.viz.rr import RrdOut
    from kinlog.viz.session import session_info

    out_path = Path(out_path)
    info = dataclasses.replace(session_info(rec.path, pipeline=pipeline), session_id=session_id,
                               name=out_path.resolve().parent.name or out_path.stem)
    out = stack.enter_context(RrdOut(rrd_path, session_id, "fused", info))
    return FuseRrd(out, js, level, calibrations=cals)
