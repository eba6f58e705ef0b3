"""The report's gait-per-stride entries and its comparison against an external reference
skeleton (``reference`` section of report.json; definitions in docs/report.md).

- ``stride_json``: a series' gait events and per-stride parameters (``<series>.gait.strides``);
- ``load_reference``: THE HOOK to the reference reader of issue 15a (``kinlog import trc|c3d``
  writes ``S/reference.mcap`` with a ``/reference`` channel; ``kinlog.io.read_reference(path)``
  reads it). Until that reader is merged a session's reference.mcap is reported as unreadable;
  ``build_report(..., reference=ReferenceSeries(...))`` takes a reference from memory;
- ``add_reference``: the alignment of the reference (clock, rigid transform) against the
  kinlog fusion, then per method, per aligned sensor and for the simulator's truth: joint
  RMSE and bias per joint, and the agreement (Bland-Altman, ICC(2,1)) per gait parameter.

Their tables and figure: ``kinlog.report.reference_view``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from kinlog.errors import InputError, KinlogError, ParameterError
from kinlog.layout import REFERENCE
from kinlog.metrics import reference as rm
from kinlog.metrics.gait_events import StrideTable, stride_table, summarise
from kinlog.metrics.reference import ReferenceSeries
from kinlog.stages.align.params import TimeSyncParams
from kinlog.types import RigidTransform, Skeletons

REFERENCE_FILE = REFERENCE
ANCHORS = ("kinlog", "RO+AWF", "RO+AF")  # the fusion the reference is aligned against, in order


@dataclass(frozen=True)
class ReferenceOptions:
    """What is known about the reference beforehand.

    clock_offset_ns: reference time - fused-timeline time (no drift); None = estimate it,
        searched within ``max_offset_s`` of the difference of the two recordings' first
        timestamps (as align does for sensors: gait is periodic, so a wider window admits
        stride aliases).
    transform: reference frame -> fused (reference sensor's) frame; None = estimate it.
    """

    clock_offset_ns: int | None = None
    transform: RigidTransform | None = None
    max_offset_s: float = 0.5


def read_reference_file(path: Path) -> ReferenceSeries:
    """Read a reference recording through ``kinlog.io.read_reference`` (issue 15a).

    Accepts the reader's (t_ns, positions, valid, joint names) tuple or an object with
    ``t_ns``/``positions``/``valid`` and ``joints``, ``joint_names`` or ``joint_set.joints``
    (issue 15a's ``kinlog.types.Reference``), and ``source``.
    Raises:
        InputError: no reader in this kinlog, or what it returned does not fit.
    """
    try:
        from kinlog.io import read_reference
    except ImportError as err:
        msg = f"{path}: this kinlog has no reader for /reference channels (kinlog.io.read_reference)"
        raise InputError(msg) from err
    got = read_reference(path)
    source = path.name
    if isinstance(got, tuple):
        t, pos, valid, names = got[:4]
    else:
        t, pos, valid = got.t_ns, got.positions, got.valid
        names = getattr(got, "joints", None) or getattr(got, "joint_names", None) or got.joint_set.joints
        source = str(getattr(got, "source", "") or source)
    return ReferenceSeries(np.asarray(t, dtype=np.int64), np.asarray(pos, dtype=np.float64),
                           np.asarray(valid, dtype=bool), tuple(str(n) for n in names), source)


def load_reference(session_dir: Path) -> ReferenceSeries | None:
    """The session's reference (``S/reference.mcap``), or None when it has none."""
    p = Path(session_dir) / REFERENCE_FILE
    return read_reference_file(p) if p.exists() else None


def offset_ns_from_ms(ms: float) -> int:
    """A clock offset given in ms as int ns. Raises ParameterError unless finite."""
    if not np.isfinite(ms):
        raise ParameterError(f"--reference-offset-ms={ms}: must be a finite number of milliseconds")
    return int(round(ms * 1e6))


def read_transform_file(path: Path) -> RigidTransform:
    """A rigid transform from JSON ``{"rotation": 3x3 rows, "translation_m": [x, y, z]}``.

    Raises:
        InputError: unreadable, not JSON, wrong shapes, or not a proper rotation.
    """
    import json

    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
        r = np.asarray(d["rotation"], dtype=np.float64)
        t = np.asarray(d["translation_m"], dtype=np.float64)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{path}: not a transform file ({err})") from err
    if r.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(r).all() and np.isfinite(t).all()):
        raise InputError(f"{path}: rotation must be 3x3 and translation_m 3 finite numbers")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise InputError(f"{path}: rotation is not a proper rotation matrix")
    return RigidTransform(r, t)


# --- JSON helpers ----------------------------------------------------------------------------


def _num(x: Any) -> float | int | None:
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return int(x)
    v = float(x)
    return v if np.isfinite(v) else None


def _json(d: Any, path: str, nulls: Any, reason: str) -> Any:
    """A nested dict/list of numbers with NaN -> None (reason recorded under its dotted key)."""
    if isinstance(d, Mapping):
        return {k: _json(v, f"{path}.{k}", nulls, reason) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_json(v, path, nulls, reason) for v in d]
    if isinstance(d, (str, bool)) or d is None:
        return d
    v = _num(d)
    if v is None:
        nulls.null(path, reason)
    return v


# --- gait per stride -------------------------------------------------------------------------


def strides_of(sk: Skeletons) -> StrideTable:
    return stride_table(sk.t_ns, np.where(sk.valid[..., None], sk.positions, np.nan), sk.joint_set)


def stride_json(sk: Skeletons, path: str, nulls: Any) -> dict[str, Any]:
    """``<series>.gait.strides``: {"n_strides", "parameters": {param: summary}} (see
    ``kinlog.metrics.gait_events.summarise``)."""
    return stride_table_json(strides_of(sk), path, nulls)


def stride_table_json(table: StrideTable, path: str, nulls: Any) -> dict[str, Any]:
    """``stride_json`` of a stride table (a chunked report's tables joined)."""
    why = "; ".join(table.notes) or "too few strides with this parameter defined"
    return {"n_strides": len(table),
            "parameters": _json(summarise(table), f"{path}.parameters", nulls, why)}


# --- the reference section -------------------------------------------------------------------


def _alignment_json(al: rm.ReferenceAlignment) -> dict[str, Any]:
    tf = al.transform
    return {
        "against": al.against,
        "clock_method": al.clock_method,
        "clock_offset_ns": int(al.clock.offset_ns),
        "clock_drift": float(al.clock.drift),
        "clock_t0_ns": int(al.clock.t0_ns),
        "clock_peak_corr": float(al.clock.peak_corr),
        "transform_method": al.transform_method,
        "rotation": np.asarray(tf.rotation, dtype=float).tolist(),
        "translation_m": np.asarray(tf.translation, dtype=float).tolist(),
        "rotation_deg": float(np.degrees(Rotation.from_matrix(tf.rotation).magnitude())),
        "fit_rms_m": al.fit_rms_m,
    }


def _entry(sk: Skeletons, al: rm.ReferenceAlignment, rg: rm.ReferenceGait, path: str, nulls: Any,
           ) -> tuple[dict[str, Any], dict[str, tuple[np.ndarray, np.ndarray]]]:
    je = rm.joint_errors(sk, al.on_timeline)
    pairs = rm.paired_values(sk, rg)
    ga = rm.gait_agreement(sk, rg, pairs)
    out = {
        "joint_rmse_m": _json(je["rmse_m"], f"{path}.joint_rmse_m", nulls, "no joint-frame with both a value"),
        "joint_rmse_per_joint_m": _json(je["per_joint_rmse_m"], f"{path}.joint_rmse_per_joint_m", nulls,
                                        "joint never valid in both"),
        "joint_bias_per_joint_m": _json(je["per_joint_bias_m"], f"{path}.joint_bias_per_joint_m", nulls,
                                        "joint never valid in both"),
        "gait_agreement": _json(ga, f"{path}.gait_agreement", nulls, "fewer than two paired strides"),
    }
    return out, pairs


def reference_section(ref: ReferenceSeries, fused: Mapping[str, Skeletons | None],
                      aligned: Mapping[str, Skeletons] | None, truth_sk: Skeletons | None, nulls: Any,
                      options: ReferenceOptions | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(report.json's ``reference`` section, figure data {"pairs": series -> param -> (a, b)}).

    Raises:
        KinlogError: no fusion to align against, or the alignment failed (InputError,
            StageError), with the reason.
    """
    opts = options or ReferenceOptions()
    anchor_name = next((m for m in ANCHORS if fused.get(m) is not None), None)
    if anchor_name is None:
        raise InputError("reference: no fused series to align it against (fused.mcap or aligned.mcap needed)")
    anchor = fused[anchor_name]
    assert anchor is not None
    rsk = rm.reference_skeletons(ref, anchor.joint_set)
    ts = TimeSyncParams(tracked_only=False, max_offset_s=opts.max_offset_s,
                        search_center_s=float(rsk.t_ns[0] - anchor.t_ns[0]) / 1e9)
    al = rm.align_reference(rsk, anchor.with_(sensor=anchor_name), clock_offset_ns=opts.clock_offset_ns,
                            transform=opts.transform, timesync=ts)
    rg = rm.reference_gait(rsk, al)
    dt = np.diff(rsk.t_ns)
    out: dict[str, Any] = {
        "source": ref.source,
        "n_frames": int(len(rsk.t_ns)),
        "rate_hz": _num(1e9 / np.median(dt)) if dt.size else None,
        "joints": [n for j, n in enumerate(rsk.joint_set.joints) if rsk.valid[:, j].any()],
        "alignment": _json(_alignment_json(al), "reference.alignment", nulls, "not estimated"),
        "gait": {"n_strides": len(rg.strides),
                 "parameters": _json(summarise(rg.strides), "reference.gait.parameters", nulls,
                                     "; ".join(rg.strides.notes) or "too few strides")},
        "methods": {}, "sensors": {},
    }
    pairs: dict[str, Any] = {}
    for m, sk in fused.items():
        if sk is None:
            nulls.null(f"reference.methods.{m}", "method not computed")
            continue
        out["methods"][m], pairs[m] = _entry(sk, al, rg, f"reference.methods.{m}", nulls)
    for s, sk in (aligned or {}).items():
        if not np.array_equal(sk.t_ns, anchor.t_ns):
            nulls.null(f"reference.sensors.{s}", "not on the fused timeline")
            continue
        out["sensors"][s], pairs[f"sensor:{s}"] = _entry(sk, al, rg, f"reference.sensors.{s}", nulls)
    if truth_sk is not None:
        out["truth"], pairs["truth"] = _entry(truth_sk, al, rg, "reference.truth", nulls)
    return out, {"pairs": pairs, "against": anchor_name}


def add_reference(data: dict[str, Any], extra: dict[str, Any], ref: ReferenceSeries | None,
                  fused: Mapping[str, Skeletons | None], aligned: Mapping[str, Skeletons] | None,
                  truth_sk: Skeletons | None, nulls: Any, options: ReferenceOptions | None = None) -> None:
    """Put the ``reference`` section into ``data`` (and figure data into ``extra``); a
    reference that cannot be aligned is reported under ``reference.error`` (and in notes)."""
    if ref is None:
        return
    try:
        data["reference"], extra["reference"] = reference_section(ref, fused, aligned, truth_sk, nulls, options)
    except KinlogError as err:
        data["reference"] = {"source": ref.source, "error": str(err)}
        data.setdefault("notes", []).append(f"reference not compared: {err}")
