"""Align task: ``clean.mcap`` -> ``aligned.mcap`` (+ ``aligned.rrd``, + a rig calibration file).

Writes ``/aligned/<sensor>/body`` (reference frame, reference timeline) and
``/calibration/<sensor>``; copies ``/truth/...`` when the input carries it (simulated
sessions), so later stages can score against it without the raw file.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

from kinlog.io import McapOut, Provenance, Recording, input_record, read_skeletons, read_truth, session_id_of
from kinlog.io.atomic import atomic_write_text
from kinlog.stages.align import AlignParams, AlignResult, align_session
from kinlog.stages.align.calibfile import dump_calibration, load_calibration_file
from kinlog.stages.align.chunked import ChunkedAlign
from kinlog.tasks.align_chunked import align_in_chunks, wants_chunks
from kinlog.types import Calibration

log = logging.getLogger(__name__)


def run_align(clean_path: str | Path, out_path: str | Path, params: AlignParams | None = None, *,
              rrd_path: str | Path | None = None, pipeline: str = "", calibration_path: str | Path | None = None,
              save_calibration: str | Path | None = None) -> dict[str, Any]:
    """Align a session's cleaned sensors; returns the stage summary (also in the file).

    calibration_path: a rig calibration JSON (docs/align.md) whose transforms are used instead
        of estimating them (default: ``params.calibration`` when set; clocks are still
        estimated from the session). save_calibration: write this session's calibration there.
    Raises InputError/SchemaError for a bad input file, FormatError for a bad calibration file,
    ParameterError/StageError from the stage (unknown reference, too little overlap, ...).
    """
    params = params or AlignParams()
    rec = Recording(clean_path)
    prov = rec.provenance
    session_id = session_id_of(prov, rec.path)
    if calibration_path is None and params.calibration:
        calibration_path = Path(params.calibration)
    cals = load_calibration_file(calibration_path) if calibration_path is not None else None
    inputs = [input_record(clean_path, prov.stage if prov else "")]
    if calibration_path is not None:
        inputs.append(input_record(calibration_path, "calibration"))
    if wants_chunks(rec, params):
        return _run_chunked(rec, out_path, params, cals, inputs, session_id, rrd_path=rrd_path, pipeline=pipeline,
                            calibration_path=calibration_path, save_calibration=save_calibration)
    clean = read_skeletons(rec, "clean")
    res = align_session(clean, params, cals)
    truth = read_truth(rec)
    choice = res.summary.get("reference_choice", {})
    provenance = Provenance("align", session_id, params=dataclasses.asdict(params), pipeline=pipeline,
                            inputs=tuple(inputs),
                            resolved={"reference": res.reference, "reference_rule": choice.get("rule", "given")})
    summary = dict(res.summary)
    if calibration_path is not None:
        summary["calibration_file"] = str(calibration_path)
    with McapOut(out_path, provenance) as out:
        write_aligned_channels(out, res)
        if truth is not None:
            out.write_truth(truth)
        if params.foxglove:
            summary["foxglove"] = _foxglove(out, res, clean_path)
        out.add_summary("align", summary)
    if save_calibration is not None:
        write_calibration_file(save_calibration, res)
        summary["saved_calibration"] = str(save_calibration)
    if rrd_path is not None:
        from kinlog.viz.align import log_align
        from kinlog.viz.session import session_info

        log_align(rrd_path, session_id, res, session_info(out_path, pipeline=pipeline))
    return summary


def _run_chunked(rec: Recording, out_path: str | Path, params: AlignParams, cals: dict[str, Calibration] | None,
                 inputs: list[dict[str, Any]], session_id: str, *, rrd_path: str | Path | None, pipeline: str,
                 calibration_path: str | Path | None, save_calibration: str | Path | None) -> dict[str, Any]:
    """:func:`run_align` of a session longer than ``params.chunk_s`` (:mod:`.align_chunked`)."""
    def provenance_of(ca: ChunkedAlign) -> Provenance:
        return Provenance("align", session_id, params=dataclasses.asdict(params), pipeline=pipeline,
                          inputs=tuple(inputs),
                          resolved={"reference": ca.reference, "reference_rule": ca.choice.rule})

    rrd = None
    if rrd_path is not None:
        from kinlog.viz.session import session_info

        # the output does not exist yet: its session is the input's
        rrd = (Path(rrd_path), session_id, session_info(rec.path, pipeline=pipeline))
    extra = {"calibration_file": str(calibration_path)} if calibration_path is not None else {}
    ca, summary = align_in_chunks(rec, out_path, params, provenance_of, calibrations=cals, truth=True,
                                  foxglove=params.foxglove, rrd=rrd, extra_summary=extra)
    if save_calibration is not None:
        write_calibration_file(save_calibration, ca.result())
        summary["saved_calibration"] = str(save_calibration)
    return summary


def write_aligned_channels(out: McapOut, res: AlignResult) -> None:
    """``/aligned/<sensor>/body`` of every sensor and ``/calibration/<sensor>`` (stamped at the
    reference's first frame) into an open output."""
    t0 = int(res.aligned[res.reference].t_ns[0])
    for sk in res.aligned.values():
        out.write_skeletons("aligned", sk)
    for cal in res.calibrations.values():
        out.write_calibration(cal, t0)


def _foxglove(out: McapOut, res: AlignResult, clean_path: str | Path) -> str:
    """The Foxglove scene of every aligned sensor (kinlog.viz.foxglove); returns what was done."""
    from kinlog.viz import foxglove as fx
    from kinlog.viz.rr import sensor_color
    from kinlog.viz.session import session_info

    sess = session_info(clean_path)
    skel = [fx.SceneSkeleton(s, sk.t_ns, sk.positions, sk.valid, sensor_color(sess.sensor_index(s, i)))
            for i, (s, sk) in enumerate(res.aligned.items())]
    return fx.write_channels(out, res.aligned, res.calibrations, skel)


def write_calibration_file(path: str | Path, res: AlignResult) -> Path:
    """Save a session's calibration as a rig calibration JSON (atomically)."""
    doc = dump_calibration(res.calibrations, res.reference)
    return atomic_write_text(Path(path), json.dumps(doc, indent=2, allow_nan=False) + "\n")
