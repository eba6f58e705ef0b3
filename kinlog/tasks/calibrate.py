"""Calibrate task: an archive of aligned sessions of one rig -> one pooled ``rig.json``.

Reads every given session folder that holds an ``aligned.mcap`` (in the order given: the
CLI lists an archive in natural order of its folder names, as ``kinlog batch`` does), takes each sensor's
joint pairs with the reference back out of it (:func:`kinlog.stages.align.pool.session_pairs`),
pools them (:func:`kinlog.stages.align.pool.pool_rig`) and writes the calibration JSON of
docs/align.md atomically, with each sensor's pooled standard errors, the sessions used
(path and SHA-256 of each ``aligned.mcap``) and the sessions left out with why.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.errors import EmptyInputError, InputError, ParameterError
from kinlog.io import read_calibrations, read_skeletons, sha256_file
from kinlog.io.atomic import atomic_write_text
from kinlog.stages.align.calibfile import dump_calibration
from kinlog.stages.align.pool import Pairs, PoolParams, RigPool, pool_rig, session_pairs
from kinlog.types import Calibration, RigidTransform

log = logging.getLogger(__name__)

ALIGNED = "aligned.mcap"


def run_calibrate(sessions_in: list[tuple[str, Path]], out_path: str | Path, params: PoolParams | None = None, *,
                  reference: str | None = None) -> dict[str, Any]:
    """Pool sessions into one rig calibration; returns a summary (JSON-able).

    sessions_in: (name, session folder) in session order (``kinlog calibrate`` lists an
        archive as ``kinlog batch`` does); a folder without ``aligned.mcap`` is left out with a
        warning (its run failed or has not happened).
    Raises EmptyInputError (fewer than two aligned sessions), ParameterError (sessions
    aligned to different references, or not to ``reference``), StageError from the pool
    (sensors differ between sessions, a degenerate fit), and any reader error naming the
    file. Nothing is written unless it all succeeds.
    """
    params = params or PoolParams()
    skipped = [f"{d}: no {ALIGNED} (not run, or its run failed): left out" for _n, d in sessions_in
               if not (Path(d) / ALIGNED).is_file()]
    for w in skipped:
        log.warning("%s", w)
    dirs = [(n, Path(d)) for n, d in sessions_in if (Path(d) / ALIGNED).is_file()]
    if len(dirs) < 2:
        raise EmptyInputError(f"{len(dirs)} session(s) with {ALIGNED}; pooling needs >= 2 (run the pipeline over "
                              f"the archive first: kinlog batch PIPELINE ARCHIVE)")
    sessions: dict[str, dict[str, Pairs]] = {}
    sources = []
    ref: str | None = reference
    for name, d in dirs:
        path = d / ALIGNED
        cals = read_calibrations(path)
        refs = {c.reference for c in cals.values()}
        if len(refs) != 1:
            raise InputError(f"{path}: calibrations map into several references ({', '.join(sorted(refs))})")
        r = refs.pop()
        if ref is None:
            ref = r
        elif r != ref:
            raise ParameterError(f"{path}: aligned to reference {r!r}, the other sessions (or --reference) to {ref!r}")
        aligned = read_skeletons(path, "aligned")
        if ref not in aligned:
            raise InputError(f"{path}: no /aligned/{ref}/body channel for the reference")
        sessions[name] = session_pairs(aligned, {s: c.transform for s, c in cals.items()}, ref, params.rigid)
        sources.append({"name": name, "path": str(path), "sha256": sha256_file(path)})
    assert ref is not None
    pool = pool_rig(sessions, ref, params)
    doc = rig_document(pool, sources, params)
    atomic_write_text(Path(out_path), json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return {"reference": ref, "sessions": [s["name"] for s in sources], "skipped": skipped,
            "findings": list(pool.findings), "sensors": doc["sensors"], "checks": doc["pooled"]["checks"],
            "output": str(out_path)}


def _num(v: float) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None


def rig_document(pool: RigPool, sources: list[dict[str, str]], params: PoolParams) -> dict[str, Any]:
    """The calibration JSON (docs/align.md) of a pooled rig, with the pool's diagnostics."""
    cals = {pool.reference: Calibration(pool.reference, pool.reference, RigidTransform.identity(), np.array([]),
                                        "identity")}
    for s, p in pool.sensors.items():
        cals[s] = Calibration(s, pool.reference, p.fit.transform, np.array([]), f"pooled-tls-{params.rigid.robust}",
                              n_pairs=p.fit.n_pairs,
                              extra={"posterior_rotation_std_deg": p.fit.posterior_rotation_std_deg,
                                     "position_std_m": p.fit.position_std_m})
    doc = dump_calibration(cals, pool.reference)
    for s, e in doc["sensors"].items():
        # clocks belong to sessions; a pooled rig has none
        e.pop("session_clock_offset_ns", None)
        e.pop("session_clock_drift", None)
        e.pop("rms_residual_m", None)
        if s in pool.sensors:
            p = pool.sensors[s]
            e["centre_std_m"] = _num(p.fit.centre_std_m)
            e["n_sessions"] = len(p.sessions)
            e["sessions_left_out"] = list(p.excluded)
    doc["pooled"] = {
        "sessions": sources,
        "findings": list(pool.findings),
        "max_disagreement_chi2": params.max_disagreement_chi2,
        "checks": [{"session": c.session, "sensor": c.sensor, "rotation_deg": _num(c.rotation_deg),
                    "centre_cm": _num(c.centre_m * 100), "chi2": _num(c.chi2), "disagrees": c.disagrees,
                    "own_rotation_std_deg": _num(c.rotation_std_deg), "own_centre_std_cm": _num(c.centre_std_m * 100)}
                   for p in pool.sensors.values() for c in p.checks],
    }
    return doc
