"""How the per-stride gait and the reference comparison show in report.md and its figures:
``stride_tables``, ``reference_tables`` (built from report.json's dict, the same tables the
terminal prints) and ``bland_altman_figure`` (``report_bland_altman.png``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

# --- report.md tables --------------------------------------------------------------------------

# (label, parameter, scale, format)
STRIDE_ROWS: list[tuple[str, str, float, str]] = [
    ("Stride time (s)", "stride_time_s", 1.0, "{:.3f}"),
    ("Step time (s)", "step_time_s", 1.0, "{:.3f}"),
    ("Cadence (steps/min)", "cadence_steps_per_min", 1.0, "{:.1f}"),
    ("Step length (cm)", "step_length_m", 100.0, "{:.1f}"),
    ("Step width (cm)", "step_width_m", 100.0, "{:.1f}"),
    ("Stance (% of stride)", "stance_pct", 1.0, "{:.1f}"),
    ("Swing (% of stride)", "swing_pct", 1.0, "{:.1f}"),
    ("Knee flexion range (deg)", "knee_flexion_range_deg", 1.0, "{:.1f}"),
    ("Knee flexion peak (deg)", "knee_flexion_peak_deg", 1.0, "{:.1f}"),
]
AGREEMENT_ROWS: list[tuple[str, str, float, str]] = [
    ("Step width (cm)", "step_width_m", 100.0, "{:.2f}"),
    ("Step length (cm)", "step_length_m", 100.0, "{:.2f}"),
    ("Stride time (ms)", "stride_time_s", 1000.0, "{:.1f}"),
    ("Cadence (steps/min)", "cadence_steps_per_min", 1.0, "{:.2f}"),
    ("Knee flexion range (deg)", "knee_flexion_range_deg", 1.0, "{:.1f}"),
    ("Knee flexion curve (deg)", "knee_flexion_curve_rmse_deg", 1.0, "{:.1f}"),
]


def lookup(d: Any, *keys: str) -> Any:
    """``d[k1][k2]...`` of a report.json dict, None where any level is missing (also for the
    dotted paths of ``kinlog.report.markdown``)."""
    for k in keys:
        if not isinstance(d, Mapping) or k not in d:
            return None
        d = d[k]
    return d


def _fmt(v: Any, scale: float, fmt: str) -> str:
    return fmt.format(v * scale) if isinstance(v, (int, float)) and not isinstance(v, bool) else "n/a"


def _stride_columns(data: dict[str, Any]) -> list[tuple[str, Any]]:
    cols = [(m, lookup(data, "methods", m, "gait", "strides")) for m in data.get("methods", {})]
    if isinstance(lookup(data, "truth", "series"), Mapping):
        cols.append(("truth", lookup(data, "truth", "series", "gait", "strides")))
    if isinstance(lookup(data, "reference", "gait"), Mapping):
        cols.append(("reference", lookup(data, "reference", "gait")))
    return cols


def stride_tables(data: dict[str, Any], table_cls: Any) -> list[Any]:
    """The per-stride gait table (mean +- sd over strides) and its symmetry table."""
    cols = _stride_columns(data)
    t = table_cls("Gait per stride: mean +- sd over strides (beyond the paper)", ["Parameter"] + [c for c, _ in cols])
    for label, p, scale, fmt in STRIDE_ROWS:
        row = [label]
        for _c, st in cols:
            e = lookup(st, "parameters", p) or {}
            m, sd = e.get("mean"), e.get("sd")
            row.append("n/a" if m is None
                       else _fmt(m, scale, fmt) + (f" +- {_fmt(sd, scale, fmt)}" if sd is not None else ""))
        t.rows.append(row)
    t.rows.append(["Strides"] + [str(lookup(st, "n_strides")) if st else "n/a" for _c, st in cols])
    t.notes.append("Heel strike / toe off: the foot farthest ahead of / behind the pelvis (Zeni et al. 2008), on "
                   "6 Hz low-passed feet; knee flexion 0 deg = straight, flexion positive (clinical convention). "
                   "n/a: no kept stride (0.5-2.5 s, both feet valid at heel strike) or fewer than two for an sd; "
                   "the reason is under null_reasons in report.json.")
    s = table_cls("Gait symmetry: symmetry index 200|L-R|/(L+R) (%) and left / right means",
                  ["Parameter"] + [c for c, _ in cols])
    for label, p, scale, fmt in STRIDE_ROWS:
        if p not in ("step_length_m", "step_time_s", "stance_pct", "swing_pct"):
            continue
        row = [label]
        for _c, st in cols:
            e = lookup(st, "parameters", p) or {}
            row.append(f"{_fmt(e.get('symmetry_index_pct'), 1.0, '{:.1f}')} ({_fmt(e.get('left_mean'), scale, fmt)}"
                       f" / {_fmt(e.get('right_mean'), scale, fmt)})")
        s.rows.append(row)
    return [t, s]


def _reference_series(data: dict[str, Any]) -> list[tuple[str, Any]]:
    r = data.get("reference") or {}
    out = [(m, e) for m, e in (r.get("methods") or {}).items()]
    out += [(s, e) for s, e in (r.get("sensors") or {}).items()]
    if isinstance(r.get("truth"), Mapping):
        out.append(("truth", r["truth"]))
    return out


def reference_tables(data: dict[str, Any], table_cls: Any) -> list[Any]:
    """Joint RMSE / bias and gait agreement against the reference (empty without one)."""
    r = data.get("reference")
    if not isinstance(r, Mapping):
        return []
    if "error" in r:
        t = table_cls("Against the reference", ["Reference", "status"])
        t.rows.append([str(r.get("source")), f"not compared: {r['error']}"])
        return [t]
    al = r.get("alignment") or {}
    series = _reference_series(data)
    t = table_cls(f"Against the reference ({r.get('source')}): joint RMSE / bias (cm)",
                  ["Joint"] + [n for n, _ in series])
    t.rows.append(["all joints (RMSE)"] + [_fmt(e.get("joint_rmse_m"), 100.0, "{:.2f}") for _n, e in series])
    for j in r.get("joints") or []:
        t.rows.append([j] + [f"{_fmt(lookup(e, 'joint_rmse_per_joint_m', j), 100.0, '{:.1f}')} / "
                             f"{_fmt(lookup(e, 'joint_bias_per_joint_m', j), 100.0, '{:.1f}')}" for _n, e in series])
    off = al.get("clock_offset_ns")
    t.notes.append(f"Reference aligned to the {al.get('against')} fusion: clock {al.get('clock_method')} "
                   f"(offset {off if off is not None else 'n/a'} ns, drift {al.get('clock_drift')}), transform "
                   f"{al.get('transform_method')} (rotation {_fmt(al.get('rotation_deg'), 1.0, '{:.2f}')} deg, "
                   f"fit RMS {_fmt(al.get('fit_rms_m'), 100.0, '{:.2f}')} cm); bias = |mean error vector| of a joint.")
    a = table_cls("Agreement with the reference per stride: mean difference [95 % limits]; ICC(2,1)",
                  ["Parameter"] + [n for n, _ in series])
    for label, p, scale, fmt in AGREEMENT_ROWS:
        row = [label]
        for _n, e in series:
            g = lookup(e, "gait_agreement", p) or {}
            cell = (f"{_fmt(g.get('mean_diff'), scale, fmt)} [{_fmt(g.get('loa_low'), scale, fmt)}, "
                    f"{_fmt(g.get('loa_high'), scale, fmt)}]; {_fmt(g.get('icc_2_1'), 1.0, '{:.2f}')}")
            if p == "knee_flexion_curve_rmse_deg":
                cell += f"; RMSE {_fmt(g.get('rmse_mean'), 1.0, '{:.1f}')}"
            row.append(cell + f" (n {g.get('n', 0)})")
        a.rows.append(row)
    a.notes.append("Differences are series - reference over strides paired by heel strike; the knee flexion curve "
                   "row compares the time-normalised curves point by point (RMSE = mean per-stride RMSE). An ICC over "
                   "the strides of one session compares errors with the stride-to-stride spread, which is small on "
                   "a treadmill: read it beside the limits of agreement.")
    return [t, a]


# --- figure ------------------------------------------------------------------------------------


def bland_altman_figure(rep: Any, path: Path) -> bool:
    """report_bland_altman.png: Bland-Altman plots of the aligned-against fusion's strides."""
    ref = rep.extra.get("reference") or {}
    name = ref.get("against")
    pairs = (ref.get("pairs") or {}).get(name) or {}
    rows = [(label, p, scale) for label, p, scale, _f in AGREEMENT_ROWS if p in pairs]
    if not rows:
        return False
    from kinlog.report.figures import _plt, _save

    plt = _plt()
    fig, axes = plt.subplots(1, len(rows), figsize=(3.2 * len(rows), 3.2), squeeze=False)
    for ax, (label, p, scale) in zip(axes[0], rows, strict=True):
        a, b = (np.asarray(v, dtype=float) * scale for v in pairs[p])
        ok = np.isfinite(a) & np.isfinite(b)
        a, b = a[ok], b[ok]
        if a.size < 2:
            ax.set_title(f"{label}\n(fewer than 2 pairs)", fontsize=8)
            continue
        d, m = a - b, 0.5 * (a + b)
        bias, sd = d.mean(), d.std(ddof=1)
        ax.scatter(m, d, s=8)
        for y, ls in ((bias, "-"), (bias - 1.96 * sd, "--"), (bias + 1.96 * sd, "--")):
            ax.axhline(y, color="k", lw=0.8, ls=ls)
        ax.set_title(label, fontsize=8)
        ax.set_xlabel("mean of the two", fontsize=7)
        ax.set_ylabel(f"{name} - reference", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Bland-Altman: {name} vs the reference, per stride (bias, 95 % limits of agreement)", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    return True
