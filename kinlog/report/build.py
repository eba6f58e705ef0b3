"""The report of one session: the paper's Table I and II for the session's own data, truth
metrics when the session has truth, and the leave-one-sensor-out error.

``build_report(session_dir)`` reads the session's MCAP files and measures them (it fuses only
for the leave-one-sensor-out error); it returns a ``Report``: the JSON-able dict (keys
documented in docs/report.md) plus the time series the figures and ``report.rrd`` show.

The paper's settings (Section IV.B) are files the runner's baseline steps make
(``kinlog.pipeline.steps``; names in ``kinlog.layout``), each with its provenance:

- ``RO`` (remove outliers): each sensor's cleaned data = ``sensors.<s>.cleaned`` (clean.mcap);
- initial data = ``sensors.<s>.initial``: clean.initial.mcap (``CleanParams.passthrough()``:
  subject selection only);
- ``AWF``: adaptive weighted fusion WITHOUT removing outliers: clean.initial.mcap -> align with
  the session's own calibrations and clocks (aligned.initial.mcap) -> fuse ``awf-paper``
  (fused.awf.mcap);
- ``RO+AF``: aligned.mcap -> fuse ``average`` (fused.ro-af.mcap);
- ``RO+AWF``: aligned.mcap -> fuse ``awf-paper`` (fused.ro-awf.mcap);
- ``kinlog``: the session's fused.mcap (kinlog's default pipeline, or whatever made it);
- with truth, ``truth.series``: the true joints on the reference timeline, as a target.

Beyond the paper (``kinlog.report.reference``): gait events and parameters per stride in every
series (``gait.strides``), and with a reference skeleton (``S/reference.mcap`` or
``build_report(reference=...)``) the ``reference`` section: alignment, joint RMSE/bias and the
agreement (Bland-Altman, ICC(2,1)) per gait parameter for every method, sensor and the truth.

What cannot be computed (a missing stage or baseline file, no truth, a bone whose joints are
never valid) becomes ``null`` with the reason in ``null_reasons`` and in the
tables; nothing is reported as zero.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.errors import InputError, KinlogError
from kinlog.io import Recording, read_calibrations, read_fused, read_raw, read_skeletons, read_truth, read_weights
from kinlog.joints import JointSet
from kinlog.layout import ALIGNED, ALIGNED_INITIAL, BASELINES, CLEAN, CLEAN_INITIAL, FUSED, RAW
from kinlog.metrics import truth as tm
from kinlog.metrics.bones import bone_lengths, bone_table, nanstd, table1_bones
from kinlog.metrics.gait import GaitResult, body_axes, gait, heel_strikes, knee_flexion, toe_offs
from kinlog.metrics.gait_events import GaitEvents, stride_table
from kinlog.metrics.loo import leave_one_out
from kinlog.metrics.reference import ReferenceSeries
from kinlog.report.reference import REFERENCE_FILE, ReferenceOptions, add_reference, load_reference, stride_table_json
from kinlog.stages.clean.two_others import RULE_NAMES as CROSS_VIEW_RULES
from kinlog.types import Calibration, Correction, Fault, FusionWeights, Reason, Skeletons, Truth

log = logging.getLogger(__name__)

REPORT_VERSION = 1
FILES = {"raw": RAW, "clean": CLEAN, "aligned": ALIGNED, "fused": FUSED}
METHODS = ("AWF", "RO+AF", "RO+AWF", "kinlog")
# the paper's fuse method of each of its settings
PAPER_FUSE = {m: method for m, (_, method, _) in BASELINES.items()}
UNUSABLE = "unusable"  # the reason text of the paper's '\' (> 1/3 of the samples are outliers)
UNUSABLE_SHARE = 1.0 / 3.0


@dataclass
class SeriesData:
    """One evaluated series kept for figures and report.rrd (not in report.json)."""

    name: str
    t_ns: np.ndarray
    knee_left_deg: np.ndarray
    knee_right_deg: np.ndarray
    step_width_m: np.ndarray
    bone_lengths_m: dict[str, np.ndarray]
    # knee flexion, clinical convention (0 deg straight, flexion +): the plots' angle
    knee_flexion_left_deg: np.ndarray | None = None
    knee_flexion_right_deg: np.ndarray | None = None


@dataclass
class Report:
    """``data``: the report.json dict; ``series``: method/sensor -> time series; ``weights``: the
    kinlog fusion's weights (or None); ``session_id``; ``session_dir``."""

    data: dict[str, Any]
    series: dict[str, SeriesData] = field(default_factory=dict)
    weights: FusionWeights | None = None
    session_id: str = ""
    session_dir: Path = Path(".")
    joint_set: JointSet | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # figure data of added sections (reference)


class _Nulls:
    """Collects ``null_reasons``: dotted key path -> why the value is null."""

    def __init__(self) -> None:
        self.reasons: dict[str, str] = {}

    def val(self, x: float | None, path: str, reason: str) -> float | None:
        if x is not None and np.isfinite(x):
            return float(x)
        self.reasons.setdefault(path, reason)
        return None

    def null(self, path: str, reason: str) -> None:
        self.reasons.setdefault(path, reason)


# --- parameters recorded in a file ---------------------------------------------------------


def _fuse_params(path: Path) -> tuple[Any, str]:
    """(the fuse parameters recorded in ``path``'s provenance, else the defaults; a note then)."""
    from kinlog.stages.fuse.params import FuseParams, params_from_dict

    try:
        prov = Recording(path).provenance
        if prov is None or not prov.params:
            return FuseParams(), f"{path.name} records no fuse parameters; defaults used"
        return params_from_dict(dict(prov.params)), ""
    except KinlogError as err:
        return FuseParams(), f"fuse parameters of {path.name} could not be rebuilt ({err}); defaults used"


# --- per-series metrics ------------------------------------------------------------------


def _masked(sk: Skeletons) -> np.ndarray:
    return np.where(sk.valid[..., None], sk.positions, np.nan)


def series_metrics(sk: Skeletons, path: str, nulls: _Nulls, *, unusable_bones: set[str] | None = None,
                   cycle_strikes: dict[str, np.ndarray] | None = None) -> tuple[dict[str, Any], SeriesData, GaitResult]:
    """Bone spread, knee angle, step width, gait and coverage of one series (JSON-able).

    ``cycle_strikes``: common heel strikes for the periodicity score (see ``gait.gait``)."""
    js = sk.joint_set
    pos = _masked(sk)
    names, lengths = bone_lengths(pos, js)
    std = nanstd(lengths, axis=0)
    mean = np.array([np.nanmean(c) if np.isfinite(c).any() else np.nan for c in lengths.T])
    g = gait(sk.t_ns, pos, js, cycle_strikes=cycle_strikes)
    spread = SeriesSpread(std, mean, nanstd(g.knee_angle_deg["left"]).item(), nanstd(g.knee_angle_deg["right"]).item(),
                          nanstd(g.step_width_m).item(),
                          np.nanmean(g.step_width_m) if np.isfinite(g.step_width_m).any() else np.nan, tm.coverage(sk))
    # the strides from gait()'s axes and heel strikes (what stride_json(sk) would find again)
    events = GaitEvents(g.heel_strikes_ns, {s: toe_offs(sk.t_ns, pos, js, s, axes=g.axes) for s in ("left", "right")})
    strides = stride_table_json(stride_table(sk.t_ns, pos, js, events=events, axes=g.axes), f"{path}.gait.strides",
                                nulls)
    out = series_json(names, spread, g, strides, path, nulls, unusable_bones)
    t1 = set(table1_bones(js))
    lengths_by_name = {n: lengths[:, i] for i, n in enumerate(names) if n in t1}
    data = SeriesData(path, sk.t_ns, g.knee_angle_deg["left"], g.knee_angle_deg["right"], g.step_width_m,
                      lengths_by_name, knee_flexion(pos, js, "left", axes=g.axes),
                      knee_flexion(pos, js, "right", axes=g.axes))
    return out, data, g


@dataclass(frozen=True)
class SeriesSpread:
    """The per-frame statistics of one series: ``bone_std``/``bone_mean`` float64 (n_bones,) m
    (``bone_table`` order), knee angle std (deg) per side, step width std and mean (m), coverage."""

    bone_std: np.ndarray
    bone_mean: np.ndarray
    knee_std_left: float
    knee_std_right: float
    step_std: float
    step_mean: float
    coverage: float


def series_json(names: list[str], sp: SeriesSpread, g: GaitResult, strides: dict[str, Any], path: str,
                nulls: _Nulls, unusable_bones: set[str] | None = None) -> dict[str, Any]:
    """``<series>`` of report.json from its statistics (``series_metrics``; the chunked report)."""
    unusable_bones = unusable_bones or set()
    bstd: dict[str, float | None] = {}
    bmean: dict[str, float | None] = {}
    for i, n in enumerate(names):
        if n in unusable_bones:
            bstd[n] = None
            nulls.null(f"{path}.bone_length_std_m.{n}", UNUSABLE)
        else:
            bstd[n] = nulls.val(sp.bone_std[i], f"{path}.bone_length_std_m.{n}",
                                "fewer than two frames with both joints valid")
        bmean[n] = nulls.val(sp.bone_mean[i], f"{path}.bone_length_mean_m.{n}", "no frame with both joints valid")
    no_knee = "knee angle undefined (hip, knee or ankle never valid together)"
    return {
        "bone_length_std_m": bstd,
        "bone_length_mean_m": bmean,
        "knee_angle_std_deg": nulls.val(sp.knee_std_left, f"{path}.knee_angle_std_deg", no_knee),
        "knee_angle_right_std_deg": nulls.val(sp.knee_std_right, f"{path}.knee_angle_right_std_deg", no_knee),
        "step_width_std_m": nulls.val(sp.step_std, f"{path}.step_width_std_m",
                                      "; ".join(g.notes) or "feet never valid together"),
        "step_width_mean_m": nulls.val(sp.step_mean, f"{path}.step_width_mean_m", "feet never valid together"),
        "coverage": nulls.val(sp.coverage, f"{path}.coverage", "empty series"),
        "gait": {**_gait_json(g, f"{path}.gait", nulls), "strides": strides},
    }


def _gait_json(g: GaitResult, path: str, nulls: _Nulls) -> dict[str, Any]:
    why = "; ".join(g.notes) or "no heel strikes found"
    rom = {s: (float(np.mean(v)) if len(v) else None) for s, v in g.knee_rom_deg.items()}
    for s, v in rom.items():
        if v is None:
            nulls.null(f"{path}.knee_rom_deg.{s}", "no complete stride with >= 80 % valid knee angles")
    return {
        "cadence_steps_per_min": nulls.val(g.cadence_steps_per_min, f"{path}.cadence_steps_per_min", why),
        "stride_time_s": nulls.val(g.stride_time_s, f"{path}.stride_time_s", why),
        "heel_strikes": {s: int(len(v)) for s, v in g.heel_strikes_ns.items()},
        "knee_rom_deg": rom,
        "knee_periodicity": {s: nulls.val(v, f"{path}.knee_periodicity.{s}", "knee angle too short or never periodic")
                             for s, v in g.periodicity.items()},
        "axes_source": g.axes.source or None,
    }


def reported_mask(cleaned: Skeletons, initial: Skeletons | None) -> np.ndarray:
    """bool (n_frames, n_joints): joint-frames the sensor reported.

    From the initial (passthrough) data when it has the same frames, else reason != MISSING
    (which a cleaner's UNUSABLE_JOINT overwrites).
    """
    if (initial is not None and np.array_equal(initial.t_ns, cleaned.t_ns)
            and initial.valid.shape == cleaned.valid.shape):
        return initial.valid.copy()
    return cleaned.reason != Reason.MISSING


_Counts = Mapping[str, Mapping[str, int]]


def outlier_shares(sk: Skeletons, reported: np.ndarray | None = None,
                   counts: _Counts | None = None) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
    """(share float64 (n_joints,), unusable bool (n_joints,), why-NaN per joint) of a cleaned series.

    share = joint-frames rejected as outliers (any ``OUTLIER_REASONS``) / joint-frames the
    sensor reported; NaN for a joint never reported. Unusable (the paper's '\\'): share > 1/3,
    or the cleaner marked the joint UNUSABLE_JOINT. For such a joint every frame carries
    UNUSABLE_JOINT, so the share before that is taken from the cleaner's own per-joint counts
    (``counts``: joint -> {"rejected", "reported"}, clean.mcap's summary) when present, else NaN.
    """
    n, called, blanket = outlier_counts(sk, reported)
    return shares_from_counts(sk.joint_set, n, called, blanket, counts)


def outlier_counts(sk: Skeletons, reported: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(reported int (n_joints,), called outliers int (n_joints,), marked unusable bool (n_joints,))
    of a cleaned series (``outlier_shares``); sums (and any) over time windows combine exactly."""
    present = (sk.reason != Reason.MISSING) if reported is None else np.asarray(reported, dtype=bool)
    called = tm.outlier_mask(sk.reason) & present
    return present.sum(axis=0), called.sum(axis=0), (sk.reason == Reason.UNUSABLE_JOINT).any(axis=0)


def shares_from_counts(js: JointSet, n: np.ndarray, called: np.ndarray, blanket: np.ndarray,
                       counts: _Counts | None = None) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
    """``outlier_shares`` from ``outlier_counts`` (summed over windows)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n > 0, called / np.maximum(n, 1), np.nan)
    why: dict[int, str] = {}
    for j in np.flatnonzero(n == 0):
        why[int(j)] = "joint never reported"
    for j in np.flatnonzero(blanket & (n > 0)):
        c = (counts or {}).get(js.joints[j])
        if c and c.get("reported"):
            share[j] = c.get("rejected", 0) / c["reported"]
        else:
            share[j] = np.nan
            why[int(j)] = "marked unusable by the cleaner (its per-joint counts are not in clean.mcap)"
    unusable = (np.nan_to_num(share) > UNUSABLE_SHARE) | blanket
    return share, unusable, why


def _clean_counts(path: Path) -> dict[str, dict[str, dict[str, int]]]:
    """sensor -> joint -> counts from clean.mcap's summary record, wherever the clean task put them."""
    try:
        summ = Recording(path).summary_record()
    except KinlogError:
        return {}
    out: dict[str, dict[str, dict[str, int]]] = {}

    def walk(key: str, v: Any) -> None:
        if isinstance(v, Mapping):
            if isinstance(v.get("joints"), Mapping) and all(isinstance(x, Mapping) for x in v["joints"].values()):
                out[str(v.get("sensor", key))] = dict(v["joints"])
                return
            for k, x in v.items():
                walk(str(k), x)

    walk("", summ)
    return out


def _cross_view_rules(path: Path) -> dict[str, dict[str, dict[str, int]]]:
    """sensor -> rule -> {"decided", "calls"} of clean.mcap's cross-view pass (empty: no pass)."""
    try:
        summ = Recording(path).summary_record()
    except KinlogError:
        return {}
    top = summ.get("clean", summ) if isinstance(summ, Mapping) else {}
    per = top.get("sensors") if isinstance(top, Mapping) else None
    return {str(s): dict(v["cross_view"]["rules"]) for s, v in (per or {}).items()
            if isinstance(v, Mapping) and isinstance(v.get("cross_view"), Mapping) and "rules" in v["cross_view"]}


def _unusable_bones(js: JointSet, unusable: np.ndarray) -> set[str]:
    return {n for n, a, b in bone_table(js) if unusable[a] or unusable[b]}


# --- session loading -----------------------------------------------------------------------


@dataclass
class _Session:
    dir: Path
    missing: list[str]
    notes: list[str]
    raws: dict[str, Any] | None = None
    truth: Truth | None = None
    clean: dict[str, Skeletons] | None = None
    aligned: dict[str, Skeletons] | None = None
    calibrations: dict[str, Calibration] | None = None
    fused: Skeletons | None = None
    fused_method: str = ""
    weights: FusionWeights | None = None
    session_id: str = ""
    pipeline: str = ""
    initial: dict[str, Skeletons] | None = None  # clean.initial.mcap
    aligned_initial: dict[str, Skeletons] | None = None  # aligned.initial.mcap (AWF's inputs)
    baselines: dict[str, Skeletons] = field(default_factory=dict)  # RO+AF, ... -> fused series


def _try(sess: _Session, name: str, fn: Callable[[], Any]) -> Any:
    try:
        return fn()
    except InputError as err:  # missing, corrupt, empty: the report says so
        sess.missing.append(str(err))
        return None
    except KinlogError as err:
        sess.missing.append(f"{name}: {err}")
        return None


def _load(session_dir: Path) -> _Session:
    sess = _Session(session_dir, [], [])
    paths = {k: session_dir / v for k, v in FILES.items()}
    for p in paths.values():
        if not p.exists():
            sess.missing.append(f"{p.name}: file not found")
    if paths["raw"].exists():
        sess.raws = _try(sess, "raw.mcap", lambda: read_raw(paths["raw"]))
        sess.truth = _try(sess, "raw.mcap /truth", lambda: read_truth(paths["raw"]))
    if paths["clean"].exists():
        sess.clean = _try(sess, "clean.mcap", lambda: read_skeletons(paths["clean"], "clean"))
    if paths["aligned"].exists():
        sess.aligned = _try(sess, "aligned.mcap", lambda: read_skeletons(paths["aligned"], "aligned"))
        sess.calibrations = _try(sess, "aligned.mcap /calibration", lambda: read_calibrations(paths["aligned"]))
    if paths["fused"].exists():
        got = _try(sess, "fused.mcap", lambda: read_fused(paths["fused"]))
        if got is not None:
            sess.fused, sess.fused_method, _ = got
        sess.weights = _try(sess, "fused.mcap /fused/weights", lambda: read_weights(paths["fused"]))
    _load_baselines(sess)
    for k in ("fused", "aligned", "clean", "raw"):
        p = paths[k]
        if p.exists():
            try:
                prov = Recording(p).provenance
            except KinlogError:
                continue
            if prov is not None:
                sess.session_id = sess.session_id or prov.session_id
                sess.pipeline = sess.pipeline or prov.pipeline
    return sess


def _load_baselines(sess: _Session) -> None:
    """The baseline steps' files (``kinlog.layout.BASELINE_FILES``); a missing one is listed as missing."""
    for name, kind in ((CLEAN_INITIAL, "clean"), (ALIGNED_INITIAL, "aligned")):
        p = sess.dir / name
        if not p.exists():
            sess.missing.append(f"{name}: file not found")
            continue
        got = _try(sess, name, functools.partial(read_skeletons, p, kind))
        if kind == "clean":
            sess.initial = got
        else:
            sess.aligned_initial = got
    for m, (name, _, _) in BASELINES.items():
        p = sess.dir / name
        if not p.exists():
            sess.missing.append(f"{name}: file not found")
            continue
        got = _try(sess, name, functools.partial(read_fused, p))
        if got is not None:
            sess.baselines[m] = got[0]


def _reference(sess: _Session) -> str | None:
    if sess.fused is not None:
        return sess.fused.frame
    if sess.calibrations:
        return next(iter(sess.calibrations.values())).reference
    if sess.aligned:
        return next(iter(sess.aligned.values())).frame
    names = list(sess.clean or sess.raws or {})
    if "kinect3" in names:
        return "kinect3"
    return names[0] if names else None


# --- the paper's settings, from their files ---------------------------------------------------


def _fuse_fn(method_params: Any) -> Callable[[dict[str, Skeletons]], Skeletons]:
    """A fusion of aligned sensors with ``method_params`` (for the leave-one-sensor-out error)."""

    def run(d: dict[str, Skeletons]) -> Skeletons:
        from kinlog.stages.fuse import fuse

        return fuse(d, method_params).fused

    return run


def _fuse_others(method_params: Any) -> Callable[[dict[str, Skeletons]], dict[str, Skeletons]]:
    """Every leave-one-out fusion of ``_fuse_fn(method_params)`` at once (their shared work done once)."""

    def run(d: dict[str, Skeletons]) -> dict[str, Skeletons]:
        from kinlog.stages.fuse import fuse_others

        return fuse_others(d, method_params)

    return run


_Settings = tuple[dict[str, Skeletons | None], dict[str, dict[str, Skeletons] | None], dict[str, Any]]


def _settings(sess: _Session, nulls: _Nulls) -> _Settings:
    """(method -> fused series, method -> its aligned inputs, method -> fuse params), from the
    session's fused files; a method whose file is missing or unreadable is null with the reason."""
    fused: dict[str, Skeletons | None] = dict.fromkeys(METHODS)
    inputs: dict[str, dict[str, Skeletons] | None] = dict.fromkeys(METHODS)
    params: dict[str, Any] = dict.fromkeys(METHODS)
    aligned_of = {ALIGNED_INITIAL: sess.aligned_initial, ALIGNED: sess.aligned}  # a baseline's input file
    for m, (name, _, aligned_name) in BASELINES.items():
        if m not in sess.baselines:
            nulls.null(f"methods.{m}", f"{name} missing or unreadable (the baseline step makes it from {aligned_name})")
            continue
        fused[m], inputs[m] = sess.baselines[m], aligned_of[aligned_name]
        params[m], note = _fuse_params(sess.dir / name)
        if note:
            sess.notes.append(note)
    # kinlog: the session's own fusion
    if sess.fused is None:
        nulls.null("methods.kinlog", "fused.mcap missing or unreadable")
    else:
        fused["kinlog"], inputs["kinlog"] = sess.fused, sess.aligned
        params["kinlog"], note = _fuse_params(sess.dir / FILES["fused"])
        if note:
            sess.notes.append(note)
    return fused, inputs, params


# --- the report --------------------------------------------------------------------------------


def build_report(session_dir: str | Path, *, pipeline: str = "", reference: ReferenceSeries | None = None,
                 reference_options: ReferenceOptions | None = None, chunk_s: float = 0.0,
                 workers: int | None = None) -> Report:
    """Compute the whole report of a session folder (nothing is written).

    ``reference``: an external reference skeleton to compare against (default: the session's
    reference.mcap, if any; see ``kinlog.report.reference``). ``chunk_s``: a session longer
    than this many seconds is read and measured a chunk at a time (``kinlog.report.chunked``:
    memory independent of its length; no reference section); 0 = always whole. ``workers``:
    processes measuring those chunks (``kinlog.report.workers.report_workers``: default 2 on
    2+ cores outside a worker process, env ``KINLOG_REPORT_WORKERS``; the same report as 1).

    Raises:
        InputError: ``session_dir`` is not a folder, or it holds none of the stage files.
    """
    sdir = Path(session_dir)
    if not sdir.is_dir():
        raise InputError(f"{sdir}: not a session folder")
    if not any((sdir / f).exists() for f in FILES.values()):
        raise InputError(f"{sdir}: no raw.mcap, clean.mcap, aligned.mcap or fused.mcap in the folder")
    if chunk_s > 0:
        from kinlog.report.chunked import plan

        if len(plan(sdir, chunk_s)) > 1:
            from kinlog.report.chunked_build import build_chunked

            return build_chunked(sdir, chunk_s, pipeline=pipeline, workers=workers)
    sess = _load(sdir)
    nulls = _Nulls()
    rep = Report(data={}, session_id=sess.session_id, session_dir=sdir, weights=sess.weights)
    any_sk = next(iter((sess.clean or sess.aligned or {}).values()), sess.fused)
    js = any_sk.joint_set if any_sk is not None else (next(iter(sess.raws.values())).joint_set if sess.raws else None)
    rep.joint_set = js
    fused, inputs, params = _settings(sess, nulls)
    # the knee periodicity of every series on the reference clock (methods, truth, the reference
    # sensor) is scored on the same strides: those of the kinlog fusion, else RO+AF
    ctx = _Ctx(sess, nulls, rep, _reference(sess), _common_strikes(fused))
    sensor_names = list(sess.raws or sess.clean or sess.aligned or {})
    counts = _clean_counts(sdir / FILES["clean"]) if sess.clean is not None else {}
    cv_rules = _cross_view_rules(sdir / FILES["clean"]) if sess.clean is not None else {}
    reported: dict[str, np.ndarray] = {}
    sensors = {s: _sensor_entry(ctx, s, counts.get(s), cv_rules.get(s, {}), reported) for s in sensor_names}
    methods = {m: _method_entry(ctx, m, fused[m], inputs[m], params[m]) for m in METHODS}
    data: dict[str, Any] = {
        "report_version": REPORT_VERSION,
        "session": _session_json(sess, pipeline, ctx.ref, sensor_names, js),
        "missing": sess.missing,
        "notes": sess.notes,
        "sensors": sensors,
        "methods": methods,
    }
    truth_sk = None
    if ctx.has_truth:
        data["truth"] = _truth_section(sess, ctx.ref, nulls, reported)
        truth_sk = _truth_series(ctx, data["truth"])
    if reference is None:
        reference = _try(sess, REFERENCE_FILE, lambda: load_reference(sdir))
    add_reference(data, rep.extra, reference, fused, sess.aligned, truth_sk, nulls, reference_options)
    data["meaningless"] = meaningless_measures(params)
    data["null_reasons"] = dict(sorted(nulls.reasons.items()))
    rep.data = data
    return rep


@dataclass
class _Ctx:
    """What every section of one report shares."""

    sess: _Session
    nulls: _Nulls
    rep: Report
    ref: str | None
    common: dict[str, np.ndarray] | None  # common heel strikes (``_common_strikes``)

    @property
    def has_truth(self) -> bool:
        return self.sess.truth is not None


def _session_json(sess: _Session, pipeline: str, ref: str | None, sensor_names: list[str],
                  js: JointSet | None) -> dict[str, Any]:
    return {
        "id": sess.session_id, "dir": sess.dir.resolve().name, "pipeline": pipeline or sess.pipeline,
        "reference": ref, "sensors": sensor_names, "joint_set": js.name if js else None,
        "has_truth": sess.truth is not None,
        "files": {k: (sess.dir / v).exists() for k, v in FILES.items()},
        "n_frames": int(sess.fused.n_frames) if sess.fused is not None else None,
        "duration_s": (float(sess.fused.t_ns[-1] - sess.fused.t_ns[0]) / 1e9
                       if sess.fused is not None and sess.fused.n_frames > 1 else None),
        "table1_bones": table1_bones(js) if js else [],
    }


def _sensor_entry(ctx: _Ctx, s: str, counts: Mapping[str, Mapping[str, int]] | None,
                  cv_rules: Mapping[str, Mapping[str, int]], reported: dict[str, np.ndarray]) -> dict[str, Any]:
    """``sensors.<s>``: its initial data and its cleaned data (RO); fills ``reported[s]``."""
    sess, nulls = ctx.sess, ctx.nulls
    entry: dict[str, Any] = {}
    unusable_b: set[str] = set()
    cleaned = (sess.clean or {}).get(s)
    initial = (sess.initial or {}).get(s)
    strikes = ctx.common if s == ctx.ref else None
    if cleaned is not None:
        reported[s] = reported_mask(cleaned, initial)
        share, unusable, why_nan = outlier_shares(cleaned, reported[s], counts)
        unusable_b = _unusable_bones(cleaned.joint_set, unusable)
    path = f"sensors.{s}.initial"
    if initial is not None:
        entry["initial"], ctx.rep.series[f"{s}/initial"], _ = series_metrics(
            initial, path, nulls, unusable_bones=unusable_b, cycle_strikes=strikes)
    else:
        entry["initial"] = {"bone_length_std_m": None}
        nulls.null(path, f"initial data unavailable ({CLEAN_INITIAL} missing or unreadable)")
    path = f"sensors.{s}.cleaned"
    if cleaned is None:
        entry["cleaned"] = {"bone_length_std_m": None, "outlier_share": None, "coverage": None}
        if ctx.has_truth:
            entry["cleaned"]["joint_rmse_m"] = None
        nulls.null(path, "clean.mcap missing or unreadable")
        return entry
    c, ctx.rep.series[f"{s}/cleaned"], _ = series_metrics(cleaned, path, nulls, unusable_bones=unusable_b,
                                                           cycle_strikes=strikes)
    c["outlier_share"] = {n: nulls.val(v, f"{path}.outlier_share.{n}", why_nan.get(j, "joint never reported"))
                          for j, (n, v) in enumerate(zip(cleaned.joint_set.joints, share, strict=True))}
    c["unusable_joints"] = [n for n, u in zip(cleaned.joint_set.joints, unusable, strict=True) if u]
    # which cross-view rule decided how many samples, and its calls (docs/clean.md)
    c["cross_view_rules"] = {r: {k: (int(cv_rules[r][k]) if r in cv_rules else nulls.val(
        None, f"{path}.cross_view_rules.{r}.{k}", "no cross-view pass in clean.mcap")) for k in ("decided", "calls")}
        for r in CROSS_VIEW_RULES}
    if ctx.has_truth and sess.truth is not None:
        c["joint_rmse_m"] = _rmse_vs_truth(sess.truth, cleaned, s, s, f"{path}.joint_rmse_m", nulls,
                                           mirrored=_mirrored_frames(sess.truth, cleaned))
    entry["cleaned"] = c
    return entry


def _method_entry(ctx: _Ctx, m: str, sk: Skeletons | None, inputs: Mapping[str, Skeletons] | None,
                  params: Any) -> dict[str, Any]:
    """``methods.<m>`` (periodicity on the common strides: it then measures the knee angle, not
    how well each series' own feet gave its heel strikes)."""
    path = f"methods.{m}"
    if sk is None:
        out: dict[str, Any] = {k: None for k in ("bone_length_std_m", "knee_angle_std_deg", "step_width_std_m",
                                                  "coverage", "loo_rmse_m")}
        if ctx.has_truth:
            out["joint_rmse_m"] = None
        return out
    out, ctx.rep.series[m], _ = series_metrics(sk, path, ctx.nulls, cycle_strikes=ctx.common)
    out["fuse_method"] = ctx.sess.fused_method if m == "kinlog" else PAPER_FUSE[m]
    if ctx.has_truth and ctx.ref is not None and ctx.sess.truth is not None:
        out["joint_rmse_m"] = _rmse_vs_truth(ctx.sess.truth, sk, ctx.ref, ctx.ref, f"{path}.joint_rmse_m", ctx.nulls)
    out["loo_rmse_m"], out["loo_per_sensor_m"] = _loo(m, inputs, ctx.sess.aligned, params, path, ctx.nulls)
    return out


def _truth_series(ctx: _Ctx, section: dict[str, Any]) -> Skeletons | None:
    """The truth itself as a series on the reference timeline (``truth.series``): the gait values to aim at."""
    sess, ref = ctx.sess, ctx.ref
    assert sess.truth is not None
    timeline = sess.fused if sess.fused is not None else next((sk for sk in (sess.aligned or {}).values()), None)
    if ref is None or timeline is None or ref not in sess.truth.poses:
        ctx.nulls.null("truth.series", "needs the reference timeline (fused.mcap or aligned.mcap)")
        return None
    tsk = Skeletons.from_positions("truth", timeline.t_ns, tm.truth_in_frame(sess.truth, ref, timeline.t_ns), ref,
                                   timeline.joint_set)
    section["series"], ctx.rep.series["truth"], _ = series_metrics(tsk, "truth.series", ctx.nulls,
                                                                   cycle_strikes=ctx.common)
    return tsk


def _mirrored_frames(truth: Truth, sk: Skeletons) -> np.ndarray | None:
    """bool (n_frames,): frames of a sensor's cleaned series whose labels are still mirrored.

    The simulator flags a sensor that sees the subject from behind with Fault.MIRRORED;
    cleaning keeps the sensor's labels (align relabels), unless it set Correction.MIRRORED.
    """
    faults = truth.faults.get(sk.sensor)
    idx = _match_frames(sk.t_ns, truth.host_t_ns.get(sk.sensor))
    if faults is None or idx is None:
        return None
    flagged = ((faults[idx].astype(np.int64) & int(Fault.MIRRORED)) != 0).any(axis=1)
    fixed = (sk.correction.astype(np.int64) & int(Correction.MIRRORED)) != 0
    return flagged ^ fixed


def _common_strikes(fused: Mapping[str, Skeletons | None]) -> dict[str, np.ndarray] | None:
    """Heel strikes of the kinlog fusion (else RO+AF), both feet, on the reference timeline."""
    for m in ("kinlog", "RO+AF", "RO+AWF"):
        sk = fused.get(m)
        if sk is None:
            continue
        hs = heel_strikes_of(sk)
        if all(len(v) >= 4 for v in hs.values()):
            return hs
    return None


def heel_strikes_of(sk: Skeletons) -> dict[str, np.ndarray]:
    """side -> heel strikes (int64 ns) of a series: ``gait(...).heel_strikes_ns`` without the
    other gait measures (the same axes and calls)."""
    pos = _masked(sk)
    axes = body_axes(pos, sk.joint_set)
    return {side: heel_strikes(sk.t_ns, pos, sk.joint_set, side, axes=axes) for side in ("left", "right")}


def _rmse_vs_truth(truth: Truth, sk: Skeletons, clock_sensor: str, frame: str, path: str, nulls: _Nulls,
                   mirrored: np.ndarray | None = None) -> float | None:
    if frame not in truth.poses:
        nulls.null(path, f"truth has no pose of {frame}")
        return None
    tr = tm.truth_in_frame(truth, clock_sensor, sk.t_ns, frame)
    if tr.shape[1] != sk.n_joints:
        nulls.null(path, "truth and series have different joint sets")
        return None
    if mirrored is not None and mirrored.any():
        # a mirrored sensor's "left knee" is the true right knee: compare like with like
        tr[mirrored] = tr[mirrored][:, sk.joint_set.mirror]
    return nulls.val(tm.rms(tm.joint_errors(sk, tr)), path, "no joint-frame has both a value and a truth")


def _loo(m: str, inputs: Mapping[str, Skeletons] | None, targets: Mapping[str, Skeletons] | None, params: Any,
         path: str, nulls: _Nulls) -> tuple[float | None, dict[str, float | None]]:
    key = f"{path}.loo_rmse_m"
    if inputs is None or targets is None:
        nulls.null(key, "needs aligned.mcap (the held-out sensors' cleaned joints)")
        return None, {}
    if len(inputs) < 2:
        nulls.null(key, "needs two or more sensors")
        return None, {}
    if params is None:
        nulls.null(key, "fuse parameters unavailable")
        return None, {}
    try:
        res = leave_one_out(inputs, _fuse_fn(params), targets, fuse_without=_fuse_others(params))
    except KinlogError as err:
        nulls.null(key, f"fusion unavailable: {err}")
        return None, {}
    per = {s: nulls.val(v, f"{path}.loo_per_sensor_m.{s}", res.reasons.get(s, "no qualifying joint-frame"))
           for s, v in res.per_sensor.items()}
    return nulls.val(res.rmse_m, key, "no sensor had a tracked, kept joint the others' fusion covered"), per


def _truth_section(sess: _Session, ref: str | None, nulls: _Nulls,
                   reported: Mapping[str, np.ndarray]) -> dict[str, Any]:
    truth = sess.truth
    assert truth is not None
    out: dict[str, Any] = {"outliers": {"precision": None, "recall": None, "per_sensor": {}},
                           "calibration": {}, "clock_offset_error_s": {}}
    total = tm.OutlierScore(0, 0, 0, 0)
    strict = tm.OutlierScore(0, 0, 0)
    usable = tm.OutlierScore(0, 0, 0, 0)
    if sess.clean is None:
        nulls.null("truth.outliers", "clean.mcap missing or unreadable")
    else:
        for s, sk in sess.clean.items():
            faults = truth.faults.get(s)
            if faults is None:
                nulls.null(f"truth.outliers.per_sensor.{s}", "truth has no fault labels for this sensor")
                continue
            idx = _match_frames(sk.t_ns, truth.host_t_ns.get(s))
            if idx is None:
                nulls.null(f"truth.outliers.per_sensor.{s}", "cleaned frames do not match the labelled raw frames")
                continue
            # headline: recall over injected gross faults, precision over any > 10 cm error;
            # strict: GROSS for both (kinlog.metrics.truth, docs/report.md)
            # scored in raw label order (the labels' and ``reported``'s): leg swaps undone
            rs = tm.reasons_in_raw_labels(sk)
            sc = tm.headline_outlier_score(rs, faults[idx], reported=reported.get(s))
            st = tm.strict_outlier_score(rs, faults[idx], reported=reported.get(s))
            # the cleaner's own figure (docs/clean.md): the per-frame calls on the joints it
            # kept usable (a joint the 1/3 rule condemned is left out instead of all called)
            rep_s = reported.get(s)
            keep = ~(rs == Reason.UNUSABLE_JOINT).any(axis=0)[None]
            su = tm.headline_outlier_score(rs, faults[idx], reported=keep if rep_s is None else rep_s & keep)
            total = total + sc
            strict = strict + st
            usable = usable + su
            ps = f"truth.outliers.per_sensor.{s}"
            out["outliers"]["per_sensor"][s] = _score_json(sc, st, su, ps, nulls)
        _score_totals(out["outliers"], total, strict, usable, nulls)
    if sess.calibrations is None or ref is None:
        nulls.null("truth.calibration", "aligned.mcap missing or unreadable")
        nulls.null("truth.clock_offset_error_s", "aligned.mcap missing or unreadable")
        return out
    clean = sess.clean
    _calibration_json(out, truth, sess.calibrations,
                      lambda s: clean[s].t_ns if clean and s in clean else truth.host_t_ns.get(s), nulls)
    return out


def _calibration_json(out: dict[str, Any], truth: Truth, calibrations: Mapping[str, Calibration],
                      host_of: Callable[[str], np.ndarray | None], nulls: _Nulls) -> None:
    """``truth.calibration`` and ``truth.clock_offset_error_s``; ``host_of(s)``: s's cleaned host stamps."""
    for s, cal in calibrations.items():
        if s not in truth.poses or cal.reference not in truth.poses:
            nulls.null(f"truth.calibration.{s}", "truth has no pose of this sensor")
            continue
        rot, tr = tm.transform_error(cal.transform, tm.true_relative_transform(truth, s, cal.reference))
        out["calibration"][s] = {"rotation_deg": rot, "translation_m": tr}
        host = host_of(s)
        if host is None or len(host) == 0:
            out["clock_offset_error_s"][s] = None
            nulls.null(f"truth.clock_offset_error_s.{s}", "no frames of this sensor")
        else:
            out["clock_offset_error_s"][s] = nulls.val(tm.clock_offset_error_s(truth, cal, host),
                                                       f"truth.clock_offset_error_s.{s}", "undefined")


def _score_json(sc: tm.OutlierScore, st: tm.OutlierScore, su: tm.OutlierScore, ps: str,
                nulls: _Nulls) -> dict[str, Any]:
    """``truth.outliers.per_sensor.<s>`` of its headline, strict and usable-joint scores."""
    return {
        "precision": nulls.val(sc.precision, f"{ps}.precision", "no outlier called"),
        "recall": nulls.val(sc.recall, f"{ps}.recall", "no injected gross fault"),
        "strict_precision": nulls.val(st.precision, f"{ps}.strict_precision", "no outlier called"),
        "strict_recall": nulls.val(st.recall, f"{ps}.strict_recall", "no gross joint-frame"),
        "usable_precision": nulls.val(su.precision, f"{ps}.usable_precision",
                                      "no outlier called on usable joints"),
        "usable_recall": nulls.val(su.recall, f"{ps}.usable_recall",
                                   "no injected gross fault on usable joints"),
        "tp": sc.tp, "fp": sc.fp, "fn": sc.fn,
    }


def _score_totals(o: dict[str, Any], total: tm.OutlierScore, strict: tm.OutlierScore, usable: tm.OutlierScore,
                  nulls: _Nulls) -> None:
    """The session's outlier scores into ``truth.outliers``."""
    o["precision"] = nulls.val(total.precision, "truth.outliers.precision", "no outlier called")
    o["recall"] = nulls.val(total.recall, "truth.outliers.recall", "no injected gross fault")
    o["strict_precision"] = nulls.val(strict.precision, "truth.outliers.strict_precision", "no outlier called")
    o["strict_recall"] = nulls.val(strict.recall, "truth.outliers.strict_recall", "no gross joint-frame")
    o["usable_precision"] = nulls.val(usable.precision, "truth.outliers.usable_precision",
                                      "no outlier called on usable joints")
    o["usable_recall"] = nulls.val(usable.recall, "truth.outliers.usable_recall",
                                   "no injected gross fault on usable joints")
    o.update({"tp": total.tp, "fp": total.fp, "fn": total.fn,
              "positive_faults": "precision: GROSS; recall: GROSS & (SPIKE|OCCLUDED_SNAP|OCCLUDED_DRIFT)"})


def _match_frames(t_ns: np.ndarray, host: np.ndarray | None) -> np.ndarray | None:
    """Index into the labelled raw frames of each cleaned frame (same host stamps), or None."""
    if host is None:
        return None
    if len(host) == len(t_ns) and np.array_equal(host, t_ns):
        return np.arange(len(t_ns))
    order = np.argsort(host, kind="stable")
    pos = np.searchsorted(host[order], t_ns)
    pos = np.clip(pos, 0, len(host) - 1)
    idx = order[pos]
    return idx if np.array_equal(host[idx], t_ns) else None


def meaningless_measures(params: Mapping[str, Any]) -> list[dict[str, str]]:
    """Which measures a method's design (or the sensor's) makes meaningless, and why."""
    out = [
        {"measure": "sensors.*.initial.bone_length_std_m", "method": "any Kinect",
         "why": "a Kinect that infers an occluded limb keeps its bone lengths almost constant while "
                "placing it tens of cm wrong: a small spread does not mean the joints are right. "
                "Use loo_rmse_m (and joint_rmse_m with truth)."},
        {"measure": "knee_angle_std_deg", "method": "all",
         "why": "the knee angle swings by ~60 deg per stride; its standard deviation mixes the real "
                "range of motion with noise (a method that flattens the knee lowers it). "
                "gait.knee_periodicity and gait.knee_rom_deg separate the two."},
        {"measure": "step_width_std_m", "method": "all",
         "why": "eq. 23 is evaluated in every frame, so the spread includes the feet's real swing; "
                "compare methods with each other, not with clinical step-width variability."},
        {"measure": "loo_rmse_m", "method": "RO (single sensors)",
         "why": "defined only for fusions of two or more sensors; it includes the held-out sensor's "
                "own noise, so it cannot reach zero."},
    ]
    for m, p in params.items():
        if p is None or not dataclasses.is_dataclass(p) or isinstance(p, type):
            continue
        d = dataclasses.asdict(p)
        method = d.get("method")
        if isinstance(method, str):
            # a parameter set holds every method's options; only the chosen method's own
            # (FuseParams.pairwise_variance for "pairwise-variance"; none for "average") shape its output
            own = d.get(method.replace("-", "_"))
            top = {k: v for k, v in d.items() if not isinstance(v, dict)}
            d = {**top, **own} if isinstance(own, dict) else top
        flat = _flatten(d)
        if any("bone" in k and v is True for k, v in flat.items()):  # a switch that is on
            out.append({"measure": f"methods.{m}.bone_length_std_m", "method": m,
                        "why": "this method constrains bone lengths, so their spread measures the constraint, "
                               "not the data"})
    return out


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out
