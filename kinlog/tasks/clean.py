"""The clean stage's I/O edges: raw.mcap -> clean_session -> clean.mcap (+ clean.rrd)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.errors import InputError, ParameterError
from kinlog.io import McapOut, Provenance, Recording, codec, input_record, read_calibrations, read_raw, session_id_of
from kinlog.io.provenance import relative_path
from kinlog.joints import KINECT_V2, has_joint, joint_name
from kinlog.stages.clean import CleanParams, CleanResult, clean_session, cross_view_pass
from kinlog.types import RawBodies

log = logging.getLogger(__name__)


def _empty_raw(sensor: str) -> RawBodies:
    z = np.zeros(0, dtype=np.int64)
    return RawBodies(sensor, z, z.copy(), np.zeros(0, dtype=np.int16), np.zeros((0, 0), dtype=np.uint64),
                     np.zeros((0, 0, len(KINECT_V2), 3)), np.zeros((0, 0, len(KINECT_V2)), dtype=np.uint8))


def _read_all(rec: Recording) -> dict[str, RawBodies]:
    """Every sensor's raw channel; a sensor whose channel is empty becomes an empty series."""
    names = rec.sensors("body")
    full = [s for s in names if rec.channels[codec.raw_topic(s)].count > 0]
    raws = read_raw(rec, full) if full else {}
    if not full:
        read_raw(rec, names)  # raises the reader's own clear error (no channels / all empty)
    out: dict[str, RawBodies] = {}
    for s in names:
        if s in raws:
            out[s] = raws[s]
        else:
            log.warning("%s: %s has no frames; all its joints are unusable", rec.path, s)
            out[s] = _empty_raw(s)
    return out


def session_summary(results: dict[str, CleanResult]) -> dict[str, Any]:
    """The JSON summary of a cleaned session: per sensor the stage summary, plus totals."""
    totals = {"frames": 0, "reported": 0, "rejected": 0, "leg_swap_frames": 0}
    for r in results.values():
        totals["frames"] += r.summary["frames"]
        totals["leg_swap_frames"] += r.summary["leg_swap_frames"]
        for d in r.summary["joints"].values():
            totals["reported"] += d["reported"]
            totals["rejected"] += d["rejected"]
    return {"sensors": {s: r.summary for s, r in results.items()}, "totals": totals,
            "unusable": {s: r.summary["unusable"] for s, r in results.items()}}


def _cross_view_calibrations(aligned_path: str | Path, session_id: str, sensors: list[str]) -> dict[str, Any]:
    """The calibrations of a first-pass ``aligned.mcap`` of the SAME session (checked by session id)."""
    rec = Recording(aligned_path)
    prov = rec.provenance
    if prov is None or prov.stage != "align":
        raise InputError(f"--cross-view {rec.path}: not an aligned.mcap (its provenance stage is "
                         f"{prov.stage if prov else 'missing'!r})")
    if prov.session_id and session_id and prov.session_id != session_id:
        raise InputError(f"--cross-view {rec.path}: session {prov.session_id} is not the session being cleaned "
                         f"({session_id})")
    cals = read_calibrations(rec)
    missing = [s for s in sensors if s not in cals]
    if missing:
        raise InputError(f"--cross-view {rec.path}: no calibration for {', '.join(missing)}")
    return cals


def run_clean(raw_path: str | Path, out_path: str | Path, params: CleanParams | None = None, *,
              rrd_path: str | Path | None = None, pipeline: str = "", viz_joint: str = "knee_left",
              cross_view_path: str | Path | None = None) -> dict[str, Any]:
    """Clean a session: read ``raw_path``, write ``/clean/<sensor>/body`` to ``out_path``.

    The summary (per sensor: chosen body and why, counts by reason per joint, unusable joints,
    leg-swap frames) is stored in the output's ``kinlog.summary`` record under ``clean`` and
    returned. ``viz_joint`` is the joint drawn as the paper's Fig. 5a in the ``.rrd``, named in
    any joint set's terms (``knee_left``; ``kinlog.joints.find_joint``).
    ``cross_view_path``: a first-pass ``aligned.mcap`` of the same session; its calibrations
    (transforms, clocks, mirror flags) drive the cross-view pass (``params.cross_view``) after
    the per-sensor one, and the file is recorded as an input in the provenance. Raises
    InputError/SchemaError for an unreadable raw file or an aligned file of another session,
    ParameterError for an unknown ``viz_joint``, OutputError when the output cannot be written.
    """
    params = params if params is not None else CleanParams()
    rec = Recording(raw_path)
    prov_in = rec.provenance
    session_id = session_id_of(prov_in, rec.path)
    raws = _read_all(rec)
    if rrd_path is not None:
        for r in raws.values():
            if not has_joint(r.joint_set, viz_joint):
                msg = (f"--joint {viz_joint!r}: not a joint of {r.joint_set.name} ({rec.path}, {r.sensor}); "
                       f"name it as the joint set does ({', '.join(r.joint_set.joints[:3])}, ...) or "
                       "joint-set-neutrally (knee_left, pelvis)")
                raise ParameterError(msg)
        if raws:
            viz_joint = joint_name(next(iter(raws.values())).joint_set, viz_joint)
    cals = None
    if cross_view_path is not None:
        if not params.cross_view.enabled:
            raise ParameterError(f"--cross-view {cross_view_path}: clean.cross_view.enabled is false in these "
                                 "parameters (the paper configuration has no cross-view pass)")
        cals = _cross_view_calibrations(cross_view_path, session_id, [s for s, r in raws.items() if r.n_frames])
    results = clean_session(raws, params)
    if cals is not None:
        # sensors without frames take no part (nothing to judge, nothing to resample)
        live = {s: r for s, r in results.items() if r.skeletons.n_frames}
        updated, _info = cross_view_pass(live, cals, params.cross_view)
        results = {s: updated.get(s, r) for s, r in results.items()}
    summary = session_summary(results)
    if cals is not None and cross_view_path is not None:
        summary["cross_view"] = {"calibrations": relative_path(cross_view_path, Path(out_path).parent),
                                 "calls": sum(r.summary["cross_view"]["calls"] for r in results.values()
                                              if "cross_view" in r.summary)}
    inputs = [input_record(raw_path, prov_in.stage if prov_in else "")]
    if cross_view_path is not None:
        inputs.append(input_record(cross_view_path, "align"))
    prov = Provenance(stage="clean", session_id=session_id, params=dataclasses.asdict(params), pipeline=pipeline,
                      inputs=tuple(inputs))
    with McapOut(out_path, prov) as out:
        for res in results.values():
            if res.skeletons.n_frames:
                out.write_skeletons("clean", res.skeletons)
        out.add_summary("clean", summary)
    if rrd_path is not None:
        from kinlog.viz.clean import write_clean_rrd
        from kinlog.viz.session import session_info

        write_clean_rrd(rrd_path, session_id, results, viz_joint, session_info(out_path, pipeline=pipeline))
    return summary
