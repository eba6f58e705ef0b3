"""The clean stage's I/O edges: raw.mcap -> clean_session -> clean.mcap (+ clean.rrd)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from pathlib import Path
from typing import Any

from kinlog.errors import InputError, ParameterError
from kinlog.io import McapOut, Provenance, Recording, codec, input_record, read_calibrations, read_raw, session_id_of
from kinlog.io.provenance import relative_path
from kinlog.joints import JointSet, has_joint, joint_name
from kinlog.stages.chunks import Chunk
from kinlog.stages.clean import CleanParams, CleanResult, clean_session, cross_view_pass
from kinlog.tasks.clean_chunks import chunk_plan, empty_raw, joint_sets, run_chunks
from kinlog.types import RawBodies

log = logging.getLogger(__name__)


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
            out[s] = empty_raw(s)
    return out


def session_summary(summaries: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The JSON summary of a cleaned session from each sensor's stage summary, plus totals."""
    totals = {"frames": 0, "reported": 0, "rejected": 0, "leg_swap_frames": 0}
    for r in summaries.values():
        totals["frames"] += r["frames"]
        totals["leg_swap_frames"] += r["leg_swap_frames"]
        for d in r["joints"].values():
            totals["reported"] += d["reported"]
            totals["rejected"] += d["rejected"]
    return {"sensors": dict(summaries), "totals": totals,
            "unusable": {s: r["unusable"] for s, r in summaries.items()}}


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
    names = rec.sensors("body")
    live = [s for s in names if rec.channels[codec.raw_topic(s)].count > 0]
    chunks = chunk_plan(rec, live, params) if live else []
    if len(chunks) > 1:
        return _run_chunked(rec, names, live, chunks, params, out_path, rrd_path=rrd_path, pipeline=pipeline,
                            viz_joint=viz_joint, cross_view_path=cross_view_path, session_id=session_id)
    key = _pass_key(rec.path, params)
    cached = _FIRST_PASS.pop(key, None) if cross_view_path is not None else None
    if cached is None:
        raws = _read_all(rec)
        joint_sets = {s: r.joint_set for s, r in raws.items()}
        seen = [s for s, r in raws.items() if r.n_frames]
    else:
        joint_sets = {s: r.skeletons.joint_set for s, r in cached.items()}
        seen = [s for s, r in cached.items() if r.skeletons.n_frames]
    if rrd_path is not None:
        viz_joint = _viz_joint(rec, joint_sets, viz_joint)
    cals = _cals(cross_view_path, params, session_id, seen)
    results = cached if cached is not None else clean_session(raws, params)
    _FIRST_PASS.clear()
    if cross_view_path is None and params.cross_view.enabled:
        _FIRST_PASS[key] = results  # the two-pass clean's second run (same raw, same params) reuses it
    if cals is not None:
        # sensors without frames take no part (nothing to judge, nothing to resample)
        updated, _info = cross_view_pass({s: results[s] for s in seen}, cals, params.cross_view)
        results = {s: updated.get(s, r) for s, r in results.items()}
    summary = session_summary({s: r.summary for s, r in results.items()})
    _cross_view_summary(summary, cross_view_path, out_path)
    prov = _provenance(raw_path, prov_in, cross_view_path, session_id, params, pipeline)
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


def _viz_joint(rec: Recording, joint_sets: dict[str, JointSet], viz_joint: str) -> str:
    """``viz_joint`` in the recording's joint set's spelling; ParameterError when not one of its joints."""
    for sensor, js in joint_sets.items():
        if not has_joint(js, viz_joint):
            msg = (f"--joint {viz_joint!r}: not a joint of {js.name} ({rec.path}, {sensor}); "
                   f"name it as the joint set does ({', '.join(js.joints[:3])}, ...) or "
                   "joint-set-neutrally (knee_left, pelvis)")
            raise ParameterError(msg)
    return joint_name(next(iter(joint_sets.values())), viz_joint) if joint_sets else viz_joint


# The last whole-session per-sensor pass of this process, keyed by _pass_key: the two-pass
# clean (clean.pass1, align.pass1, clean --cross-view) runs the same per-sensor pass on the same
# raw file twice; the second run takes it from here instead (one entry: a session no longer
# than one chunk, so its size is bounded; taken out when used).
_FIRST_PASS: dict[tuple[Any, ...], dict[str, CleanResult]] = {}


def _pass_key(raw_path: Path, params: CleanParams) -> tuple[Any, ...]:
    """What the per-sensor pass depends on: the raw file (identity and modification) and every
    parameter but the cross-view pass's."""
    st = raw_path.stat()
    rest = tuple((f.name, repr(getattr(params, f.name))) for f in dataclasses.fields(params) if f.name != "cross_view")
    return (str(raw_path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns, rest)


def _cals(cross_view_path: str | Path | None, params: CleanParams, session_id: str,
          live: list[str]) -> dict[str, Any] | None:
    """The first-pass calibrations for the cross-view pass (None without ``cross_view_path``)."""
    if cross_view_path is None:
        return None
    if not params.cross_view.enabled:
        raise ParameterError(f"--cross-view {cross_view_path}: clean.cross_view.enabled is false in these "
                             "parameters (the paper configuration has no cross-view pass)")
    return _cross_view_calibrations(cross_view_path, session_id, live)


def _cross_view_summary(summary: dict[str, Any], cross_view_path: str | Path | None, out_path: str | Path) -> None:
    """Add the session's ``cross_view`` entry (in place) when the pass ran."""
    if cross_view_path is not None:
        summary["cross_view"] = {"calibrations": relative_path(cross_view_path, Path(out_path).parent),
                                 "calls": sum(r["cross_view"]["calls"] for r in summary["sensors"].values()
                                              if "cross_view" in r)}


def _provenance(raw_path: str | Path, prov_in: Provenance | None, cross_view_path: str | Path | None,
                session_id: str, params: CleanParams, pipeline: str) -> Provenance:
    inputs = [input_record(raw_path, prov_in.stage if prov_in else "")]
    if cross_view_path is not None:
        inputs.append(input_record(cross_view_path, "align"))
    return Provenance(stage="clean", session_id=session_id, params=dataclasses.asdict(params), pipeline=pipeline,
                      inputs=tuple(inputs))


def _run_chunked(rec: Recording, names: list[str], live: list[str], chunks: list[Chunk], params: CleanParams,
                 out_path: str | Path, *, rrd_path: str | Path | None, pipeline: str, viz_joint: str,
                 cross_view_path: str | Path | None, session_id: str) -> dict[str, Any]:
    """``run_clean`` of a session longer than one chunk (``kinlog.tasks.clean_chunks``)."""
    sets = joint_sets(rec, live)
    if rrd_path is not None:
        viz_joint = _viz_joint(rec, sets, viz_joint)
    cals = _cals(cross_view_path, params, session_id, live)
    for s in names:
        if s not in live:
            log.warning("%s: %s has no frames; all its joints are unusable", rec.path, s)
    empty = {s: empty_raw(s, sets[s]) if s in sets else empty_raw(s) for s in names}
    prov = _provenance(rec.path, rec.provenance, cross_view_path, session_id, params, pipeline)
    with contextlib.ExitStack() as stack:
        rrd = None
        if rrd_path is not None:
            from kinlog.viz.clean import CleanRrd
            from kinlog.viz.session import session_info

            info = dataclasses.replace(session_info(rec.path, pipeline=pipeline), session_id=session_id,
                                       name=Path(out_path).resolve().parent.name or Path(out_path).stem)
            js = next(iter(sets.values())) if sets else None
            rrd = stack.enter_context(CleanRrd(rrd_path, session_id, names, js, viz_joint, info))
        out = stack.enter_context(McapOut(out_path, prov))
        summaries = run_chunks(rec, live, empty, params, chunks, cals, out, rrd)
        summary = session_summary(summaries)
        _cross_view_summary(summary, cross_view_path, out_path)
        out.add_summary("clean", summary)
    return summary
