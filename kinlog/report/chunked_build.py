"""``build_chunked``: the report of a long session from its chunks (``kinlog.report.chunked``).

The JSON has the keys and the null reasons of ``build.build_report``; docs/report.md says
which values are combined exactly and which approximately (``kinlog.report.chunked``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.layout import CLEAN_INITIAL, FUSED
from kinlog.metrics import truth as tm
from kinlog.metrics.loo import held_out_mask
from kinlog.report import build as b
from kinlog.report.chunked import (
    Reader,
    SeriesAcc,
    SquareSum,
    Stamps,
    Windows,
    common_strikes,
    core_of,
    new_acc,
    plan,
    read_calibrations_once,
    rmse_sums,
    weight_lines_from,
    weights_decimator,
)
from kinlog.report.decimate import MAX_LINE_POINTS, Decimator
from kinlog.report.reference import stride_table_json
from kinlog.report.series_acc import join_tables
from kinlog.stages.chunks import Chunk
from kinlog.types import Reason, Skeletons

_LOO_NONE = "no sensor had a tracked, kept joint the others' fusion covered"


@dataclass
class _State:
    """What the chunks accumulate."""

    series: dict[str, SeriesAcc] = field(default_factory=dict)
    outliers: dict[str, list[np.ndarray]] = field(default_factory=dict)  # s -> [reported, called, blanket]
    rmse: dict[str, SquareSum] = field(default_factory=dict)
    rmse_null: dict[str, str] = field(default_factory=dict)
    scores: dict[str, list[Any]] = field(default_factory=dict)  # s -> [headline, strict, usable]
    score_null: dict[str, str] = field(default_factory=dict)
    loo: dict[str, dict[str, SquareSum]] = field(default_factory=dict)
    loo_why: dict[str, dict[str, str]] = field(default_factory=dict)
    stamps: Stamps = field(default_factory=Stamps)
    weights: Decimator | None = None
    truth_like: Any = None
    js: Any = None
    ref: str | None = None
    fused_frames: int = 0
    fused_t: list[int] = field(default_factory=list)
    seen: set[str] = field(default_factory=set)  # methods / series that had a file
    dec_points: int = MAX_LINE_POINTS  # decimators' size (a worker's one-chunk part: sys.maxsize, every point)


def _scores(st: _State, s: str, truth: Any, cleaned: Skeletons, reported: np.ndarray) -> None:
    """The truth's outlier scores of one sensor's core (``build._truth_section``'s loop body)."""
    faults = truth.faults.get(s)
    if faults is None:
        st.score_null.setdefault(s, "truth has no fault labels for this sensor")
        return
    idx = b._match_frames(cleaned.t_ns, truth.host_t_ns.get(s))
    if idx is None:
        st.score_null.setdefault(s, "cleaned frames do not match the labelled raw frames")
        return
    rs = tm.reasons_in_raw_labels(cleaned)
    keep = ~(rs == Reason.UNUSABLE_JOINT).any(axis=0)[None]
    got = [tm.headline_outlier_score(rs, faults[idx], reported=reported),
           tm.strict_outlier_score(rs, faults[idx], reported=reported),
           tm.headline_outlier_score(rs, faults[idx], reported=reported & keep)]
    prev = st.scores.get(s)
    st.scores[s] = got if prev is None else [a + c for a, c in zip(prev, got, strict=True)]


def _sensor_chunk(st: _State, win: Windows, chunk: Chunk, s: str, common: Any) -> None:
    cleaned = (win.clean or {}).get(s)
    initial = (win.initial or {}).get(s)
    strikes = common if s == st.ref else None
    if initial is not None:
        acc = new_acc(f"sensors.{s}.initial", initial, st.series, st.dec_points)
        assert acc is not None
        acc.add(initial, chunk, strikes)
    if cleaned is None:
        return
    reported = b.reported_mask(cleaned, initial)
    core = core_of(cleaned, chunk)
    rep_core = reported[chunk.core_slice(cleaned.t_ns)]
    got = list(b.outlier_counts(core, rep_core))
    prev = st.outliers.get(s)
    st.outliers[s] = got if prev is None else [prev[0] + got[0], prev[1] + got[1], prev[2] | got[2]]
    acc = new_acc(f"sensors.{s}.cleaned", cleaned, st.series, st.dec_points)
    assert acc is not None
    acc.add(cleaned, chunk, strikes)
    if win.truth is not None and core.n_frames:
        key = f"sensors.{s}.cleaned.joint_rmse_m"
        if not rmse_sums(win.truth, core, s, s, st.rmse.setdefault(key, SquareSum()),
                         mirrored=b._mirrored_frames(win.truth, core)):
            st.rmse_null.setdefault(key, f"truth has no pose of {s}")
        _scores(st, s, win.truth, core, rep_core)


def _loo_chunk(st: _State, m: str, inputs: dict[str, Skeletons] | None, targets: dict[str, Skeletons] | None,
               params: Any, chunk: Chunk) -> None:
    """Sums of the squared distances from each without-s fusion to s's joints, on the core."""
    if inputs is None or targets is None or len(inputs) < 2 or params is None:
        return
    sums = st.loo.setdefault(m, {})
    why = st.loo_why.setdefault(m, {})
    fuse_fn = b._fuse_fn(params)
    try:  # every fusion at once, their shared work done once; per sensor when one fails
        every: dict[str, Skeletons] | None = b._fuse_others(params)(inputs)
    except b.KinlogError:
        every = None
    for s in inputs:
        acc = sums.setdefault(s, SquareSum())
        if s not in targets:
            why.setdefault(s, "no cleaned series to compare against")
            continue
        tgt = core_of(targets[s], chunk)
        if tgt.n_frames == 0:
            continue
        try:
            fused = core_of(every[s] if every is not None else fuse_fn({k: v for k, v in inputs.items() if k != s}),
                            chunk)
        except b.KinlogError as err:
            why.setdefault(s, f"fusion without {s} failed: {err}")
            continue
        if fused.positions.shape != tgt.positions.shape or not np.array_equal(fused.t_ns, tgt.t_ns):
            why.setdefault(s, f"fused and held-out {s} series are not on one timeline")
            continue
        ok = held_out_mask(tgt) & fused.valid & np.isfinite(fused.positions).all(axis=2)
        acc.add(np.linalg.norm(fused.positions - tgt.positions, axis=2)[ok])


def _method_chunk(st: _State, win: Windows, chunk: Chunk, common: Any, params: dict[str, Any]) -> None:
    fused = {"kinlog": win.fused, **win.baselines}
    for m in b.METHODS:
        sk = fused.get(m)
        if sk is None:
            continue
        st.seen.add(m)
        acc = new_acc(f"methods.{m}", sk, st.series, st.dec_points)
        assert acc is not None
        acc.add(sk, chunk, common)
        core = core_of(sk, chunk)
        if win.truth is not None and st.ref is not None and core.n_frames:
            key = f"methods.{m}.joint_rmse_m"
            if not rmse_sums(win.truth, core, st.ref, st.ref, st.rmse.setdefault(key, SquareSum())):
                st.rmse_null.setdefault(key, f"truth has no pose of {st.ref}")
        inputs = win.aligned_initial if m == "AWF" else win.aligned
        _loo_chunk(st, m, inputs, win.aligned, params.get(m), chunk)


def _truth_chunk(st: _State, win: Windows, chunk: Chunk, common: Any) -> None:
    truth = win.truth
    if truth is None:
        return
    st.truth_like = truth
    st.stamps.add(truth, chunk, win.clean)
    timeline = win.fused if win.fused is not None else next(iter((win.aligned or {}).values()), None)
    if st.ref is None or timeline is None or st.ref not in truth.poses or timeline.n_frames == 0:
        return
    tsk = Skeletons.from_positions("truth", timeline.t_ns, tm.truth_in_frame(truth, st.ref, timeline.t_ns), st.ref,
                                   timeline.joint_set)
    acc = new_acc("truth.series", tsk, st.series, st.dec_points)
    assert acc is not None
    acc.add(tsk, chunk, common)


def _chunk(st: _State, win: Windows, chunk: Chunk, sensors: list[str], params: dict[str, Any]) -> None:
    if st.ref is None:
        st.ref = (win.fused.frame if win.fused is not None
                  else next((sk.frame for sk in (win.aligned or {}).values()), None))
    if st.js is None:
        any_sk = next(iter((win.clean or win.aligned or {}).values()), win.fused)
        st.js = any_sk.joint_set if any_sk is not None else None
    common = common_strikes(win)
    for s in sensors:
        _sensor_chunk(st, win, chunk, s, common)
    _method_chunk(st, win, chunk, common, params)
    _truth_chunk(st, win, chunk, common)
    if win.fused is not None:
        t = win.fused.t_ns[chunk.core_slice(win.fused.t_ns)]
        st.fused_frames += len(t)
        if len(t):
            st.fused_t = [st.fused_t[0] if st.fused_t else int(t[0]), int(t[-1])]
    st.weights = weights_decimator(win, chunk, st.weights, st.js, st.dec_points)


def _series_out(st: _State, rep: b.Report, key: str, rep_key: str, nulls: b._Nulls,
                unusable_bones: set[str] | None = None) -> dict[str, Any] | None:
    acc = st.series.get(key)
    if acc is None:
        return None
    table = join_tables(acc.tables)
    out = b.series_json(acc.bone_names, acc.spread(), acc.gait_result(),
                        stride_table_json(table, f"{key}.gait.strides", nulls), key, nulls, unusable_bones)
    rep.series[rep_key] = acc.series_data()
    return out


def build_chunked(sdir: Path, chunk_s: float, *, pipeline: str = "", workers: int | None = None) -> b.Report:
    """The report of ``sdir`` read a chunk of ``chunk_s`` seconds at a time (see module doc),
    the chunks measured in ``workers`` processes (``kinlog.report.workers.report_workers``;
    the same report as one process, ``kinlog.report.chunked_parts``)."""
    from kinlog.report.chunked_parts import measure_chunks
    from kinlog.report.workers import report_workers

    n_workers = report_workers(workers)
    chunks = plan(sdir, chunk_s)
    reader = Reader(sdir)
    sess = b._Session(sdir, reader.missing, [])
    nulls = b._Nulls()
    params = _params(sess)
    sensors = _sensor_names(sdir)
    st = _State()
    calibrations = read_calibrations_once(sdir, reader)
    measure_chunks(st, reader, chunks, sensors, params, n_workers)
    rep = b.Report(data={}, session_id="", session_dir=sdir)
    rep.joint_set = st.js
    if st.weights is not None:
        rep.extra["weight_lines"] = weight_lines_from(st.weights)
    _provenance(sess, sdir)
    rep.session_id = sess.session_id
    sess.fused_method = reader.fused_method
    return _assemble(st, rep, sess, nulls, sensors, params, calibrations, pipeline, chunk_s, len(chunks))


def _params(sess: b._Session) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for m, (name, _, _) in b.BASELINES.items():
        if (sess.dir / name).exists():
            out[m], note = b._fuse_params(sess.dir / name)
            if note:
                sess.notes.append(note)
    if (sess.dir / FUSED).exists():
        out["kinlog"], note = b._fuse_params(sess.dir / FUSED)
        if note:
            sess.notes.append(note)
    return out


def _sensor_names(sdir: Path) -> list[str]:
    for name, kind in (("raw.mcap", "body"), ("clean.mcap", "clean"), ("aligned.mcap", "aligned")):
        try:
            names = b.Recording(sdir / name).sensors(kind)
        except b.KinlogError:
            continue
        if names:
            return names
    return []


def _provenance(sess: b._Session, sdir: Path) -> None:
    for k in ("fused", "aligned", "clean", "raw"):
        p = sdir / b.FILES[k]
        if p.exists():
            try:
                prov = b.Recording(p).provenance
            except b.KinlogError:
                continue
            if prov is not None:
                sess.session_id = sess.session_id or prov.session_id
                sess.pipeline = sess.pipeline or prov.pipeline


def _sensor_json(st: _State, rep: b.Report, s: str, nulls: b._Nulls, counts: Any, cv_rules: Any,
                 has_truth: bool) -> dict[str, Any]:
    entry: dict[str, Any] = {}
    unusable_b: set[str] = set()
    js = st.js
    o = st.outliers.get(s)
    if o is not None and js is not None:
        share, unusable, why_nan = b.shares_from_counts(js, o[0], o[1], o[2], counts)
        unusable_b = b._unusable_bones(js, unusable)
    path = f"sensors.{s}.initial"
    got = _series_out(st, rep, path, f"{s}/initial", nulls, unusable_b)
    if got is not None:
        entry["initial"] = got
    else:
        entry["initial"] = {"bone_length_std_m": None}
        nulls.null(path, f"initial data unavailable ({CLEAN_INITIAL} missing or unreadable)")
    path = f"sensors.{s}.cleaned"
    c = _series_out(st, rep, path, f"{s}/cleaned", nulls, unusable_b)
    if c is None or o is None or js is None:
        entry["cleaned"] = {"bone_length_std_m": None, "outlier_share": None, "coverage": None}
        if has_truth:
            entry["cleaned"]["joint_rmse_m"] = None
        nulls.null(path, "clean.mcap missing or unreadable")
        return entry
    c["outlier_share"] = {n: nulls.val(v, f"{path}.outlier_share.{n}", why_nan.get(j, "joint never reported"))
                          for j, (n, v) in enumerate(zip(js.joints, share, strict=True))}
    c["unusable_joints"] = [n for n, u in zip(js.joints, unusable, strict=True) if u]
    c["cross_view_rules"] = {r: {k: (int(cv_rules[r][k]) if r in cv_rules else nulls.val(
        None, f"{path}.cross_view_rules.{r}.{k}", "no cross-view pass in clean.mcap")) for k in ("decided", "calls")}
        for r in b.CROSS_VIEW_RULES}
    if has_truth:
        c["joint_rmse_m"] = _rmse_json(st, f"{path}.joint_rmse_m", nulls)
    entry["cleaned"] = c
    return entry


def _rmse_json(st: _State, key: str, nulls: b._Nulls) -> float | None:
    if key in st.rmse_null:
        nulls.null(key, st.rmse_null[key])
        return None
    acc = st.rmse.get(key)
    return nulls.val(acc.rms() if acc else None, key, "no joint-frame has both a value and a truth")


def _loo_json(st: _State, m: str, has_inputs: bool, n_inputs: int, params: Any, path: str,
              nulls: b._Nulls) -> tuple[float | None, dict[str, float | None]]:
    key = f"{path}.loo_rmse_m"
    if not has_inputs:
        nulls.null(key, "needs aligned.mcap (the held-out sensors' cleaned joints)")
        return None, {}
    if n_inputs < 2:
        nulls.null(key, "needs two or more sensors")
        return None, {}
    if params is None:
        nulls.null(key, "fuse parameters unavailable")
        return None, {}
    per: dict[str, float | None] = {}
    vals = []
    for s, acc in st.loo.get(m, {}).items():
        v = acc.rms()
        why = st.loo_why.get(m, {}).get(s, f"{s} has no tracked, kept joint where the others' fusion has a value")
        per[s] = nulls.val(v, f"{path}.loo_per_sensor_m.{s}", why)
        if np.isfinite(v):
            vals.append(v)
    return nulls.val(float(np.mean(vals)) if vals else None, key, _LOO_NONE), per


def _method_json(st: _State, rep: b.Report, m: str, nulls: b._Nulls, params: Any, has_truth: bool,
                 n_inputs: int, fused_method: str) -> dict[str, Any]:
    path = f"methods.{m}"
    out = _series_out(st, rep, path, m, nulls) if m in st.seen else None
    if out is None:
        res: dict[str, Any] = {k: None for k in ("bone_length_std_m", "knee_angle_std_deg", "step_width_std_m",
                                                  "coverage", "loo_rmse_m")}
        if has_truth:
            res["joint_rmse_m"] = None
        return res
    out["fuse_method"] = fused_method if m == "kinlog" else b.PAPER_FUSE[m]
    if has_truth and st.ref is not None:
        out["joint_rmse_m"] = _rmse_json(st, f"{path}.joint_rmse_m", nulls)
    out["loo_rmse_m"], out["loo_per_sensor_m"] = _loo_json(st, m, n_inputs > 0, n_inputs, params, path, nulls)
    return out


def _method_nulls(sess: b._Session, st: _State, nulls: b._Nulls) -> None:
    for m, (name, _, aligned_name) in b.BASELINES.items():
        if m not in st.seen:
            nulls.null(f"methods.{m}", f"{name} missing or unreadable (the baseline step makes it from {aligned_name})")
    if "kinlog" not in st.seen:
        nulls.null("methods.kinlog", "fused.mcap missing or unreadable")


def _assemble(st: _State, rep: b.Report, sess: b._Session, nulls: b._Nulls, sensors: list[str],
              params: dict[str, Any], calibrations: Any, pipeline: str, chunk_s: float,
              n_chunks: int) -> b.Report:
    sdir = sess.dir
    has_truth = st.truth_like is not None
    _method_nulls(sess, st, nulls)
    counts = b._clean_counts(sdir / b.FILES["clean"])
    cv_rules = b._cross_view_rules(sdir / b.FILES["clean"])
    sensor_json = {s: _sensor_json(st, rep, s, nulls, counts.get(s), cv_rules.get(s, {}), has_truth)
                   for s in sensors}
    n_in = {m: len(st.loo.get(m, {})) for m in b.METHODS}
    methods = {m: _method_json(st, rep, m, nulls, params.get(m), has_truth, n_in[m], sess.fused_method)
               for m in b.METHODS}
    session = b._session_json(sess, pipeline, st.ref, sensors, st.js)
    session["n_frames"] = st.fused_frames if "kinlog" in st.seen else None
    session["duration_s"] = (float(st.fused_t[1] - st.fused_t[0]) / 1e9 if len(st.fused_t) == 2
                             and st.fused_frames > 1 else None)
    session["has_truth"] = has_truth
    sess.notes.append(f"measured in {n_chunks} chunks of {chunk_s:g} s (report.chunk_s); see docs/report.md for "
                      "which values combine exactly")
    data: dict[str, Any] = {"report_version": b.REPORT_VERSION, "session": session, "missing": sess.missing,
                            "notes": sess.notes, "sensors": sensor_json, "methods": methods}
    if has_truth:
        data["truth"] = _truth_json(st, nulls, calibrations)
        got = _series_out(st, rep, "truth.series", "truth", nulls)
        if got is not None:
            data["truth"]["series"] = got
        else:
            nulls.null("truth.series", "needs the reference timeline (fused.mcap or aligned.mcap)")
    if (sdir / b.REFERENCE_FILE).exists():
        nulls.null("reference", f"not compared in a chunked report (session longer than report.chunk_s = {chunk_s:g} s;"
                                " chunk_s = 0 compares it over the whole session)")
    data["meaningless"] = b.meaningless_measures({m: params.get(m) for m in b.METHODS})
    data["null_reasons"] = dict(sorted(nulls.reasons.items()))
    rep.data = data
    return rep


def _truth_json(st: _State, nulls: b._Nulls, calibrations: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"outliers": {"precision": None, "recall": None, "per_sensor": {}},
                           "calibration": {}, "clock_offset_error_s": {}}
    total, strict, usable = tm.OutlierScore(0, 0, 0, 0), tm.OutlierScore(0, 0, 0), tm.OutlierScore(0, 0, 0, 0)
    if not st.outliers:
        nulls.null("truth.outliers", "clean.mcap missing or unreadable")
    else:
        for s in st.outliers:
            ps = f"truth.outliers.per_sensor.{s}"
            if s not in st.scores:
                nulls.null(ps, st.score_null.get(s, "truth has no fault labels for this sensor"))
                continue
            sc, stc, su = st.scores[s]
            total, strict, usable = total + sc, strict + stc, usable + su
            out["outliers"]["per_sensor"][s] = b._score_json(sc, stc, su, ps, nulls)
        b._score_totals(out["outliers"], total, strict, usable, nulls)
    if calibrations is None or st.ref is None:
        nulls.null("truth.calibration", "aligned.mcap missing or unreadable")
        nulls.null("truth.clock_offset_error_s", "aligned.mcap missing or unreadable")
        return out
    truth = st.stamps.truth(st.truth_like)
    b._calibration_json(out, truth, calibrations, st.stamps.clean_host, nulls)
    return out
