"""The report's tables (one description used by report.md and the terminal) and report.md.

A cell whose value is null shows ``\\`` when the reason is the paper's '\\' (more than 1/3
of the sensor's samples of a joint are outliers), else ``n/a [k]`` with reason k listed
under the table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from kinlog.report.build import METHODS, UNUSABLE
from kinlog.report.reference_view import lookup, reference_tables, stride_tables


@dataclass
class Table:
    title: str
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _get(data: dict[str, Any], path: str) -> Any:
    return lookup(data, *_split(path))


def _split(path: str) -> list[str]:
    # method names contain '+' but never '.', bone names contain '-': a plain split works
    return path.split(".")


class _Cells:
    def __init__(self, data: dict[str, Any]) -> None:
        self.data = data
        self.reasons: dict[str, str] = data.get("null_reasons", {})
        self.notes: list[str] = []

    def reason(self, path: str) -> str:
        parts = _split(path)
        for i in range(len(parts), 0, -1):
            r = self.reasons.get(".".join(parts[:i]))
            if r:
                return r
        return "not computed"

    def cell(self, path: str, scale: float = 1.0, fmt: str = "{:.3f}") -> str:
        v = _get(self.data, path)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return fmt.format(v * scale)
        r = self.reason(path)
        if r == UNUSABLE:
            return "\\"
        if r not in self.notes:
            self.notes.append(r)
        return f"n/a [{self.notes.index(r) + 1}]"

    def finish(self, table: Table) -> Table:
        table.notes = [f"[{i + 1}] {r}" for i, r in enumerate(self.notes)] + table.notes
        return table


def table1(data: dict[str, Any]) -> Table:
    """Standard deviation (cm) of bone length: per sensor initial / RO, then the fused methods."""
    sensors = list(data.get("sensors", {}))
    cols = ["Bone length"] + [f"{s} {k}" for s in sensors for k in ("initial", "RO")] + list(METHODS)
    t = Table("Table I: standard deviation (cm) of bone length", cols)
    c = _Cells(data)
    for bone in data["session"].get("table1_bones", []):
        row = [bone]
        for s in sensors:
            for k in ("initial", "cleaned"):
                row.append(c.cell(f"sensors.{s}.{k}.bone_length_std_m.{bone}", 100.0))
        for m in METHODS:
            row.append(c.cell(f"methods.{m}.bone_length_std_m.{bone}", 100.0))
        t.rows.append(row)
    t.notes.append("'\\' = more than 1/3 of this sensor's samples of a joint of the bone are outliers "
                   "(paper's Table I).")
    return c.finish(t)


# (label, key under methods.<m>, scale, format)
_TABLE2: list[tuple[str, str, float, str]] = [
    ("Angle of knee, left (deg)", "knee_angle_std_deg", 1.0, "{:.2f}"),
    ("Angle of knee, right (deg)", "knee_angle_right_std_deg", 1.0, "{:.2f}"),
    ("Step width (cm)", "step_width_std_m", 100.0, "{:.3f}"),
]
_GAIT: list[tuple[str, str, float, str]] = [
    ("Coverage (%)", "coverage", 100.0, "{:.1f}"),
    ("Leave-one-sensor-out RMSE (cm)", "loo_rmse_m", 100.0, "{:.2f}"),
    ("Joint RMSE vs truth (cm)", "joint_rmse_m", 100.0, "{:.2f}"),
    ("Cadence (steps/min)", "gait.cadence_steps_per_min", 1.0, "{:.1f}"),
    ("Stride time (s)", "gait.stride_time_s", 1.0, "{:.3f}"),
    ("Knee ROM per stride, left (deg)", "gait.knee_rom_deg.left", 1.0, "{:.1f}"),
    ("Knee periodicity, left (0-1)", "gait.knee_periodicity.left", 1.0, "{:.3f}"),
    ("Step width, mean (cm)", "step_width_mean_m", 100.0, "{:.1f}"),
]


def _method_table(data: dict[str, Any], title: str, spec: list[tuple[str, str, float, str]],
                  with_ref_initial: bool = True) -> Table:
    ref = data["session"].get("reference")
    truth = isinstance((data.get("truth") or {}).get("series"), dict)
    cols = (["Measure"] + ([f"{ref} initial"] if with_ref_initial and ref else []) + list(METHODS)
            + (["truth"] if truth else []))
    t = Table(title, cols)
    c = _Cells(data)
    single = ("loo_rmse_m", "joint_rmse_m")
    for label, key, scale, fmt in spec:
        if key == "joint_rmse_m" and not data["session"].get("has_truth"):
            continue
        row = [label]
        if with_ref_initial and ref:
            row.append(c.cell(f"sensors.{ref}.initial.{key}", scale, fmt) if key not in single else "-")
        row += [c.cell(f"methods.{m}.{key}", scale, fmt) for m in METHODS]
        if truth:
            row.append(c.cell(f"truth.series.{key}", scale, fmt) if key not in single else "-")
        t.rows.append(row)
    return c.finish(t)


def table2(data: dict[str, Any]) -> Table:
    t = _method_table(data, "Table II: standard deviation of gait parameters", _TABLE2)
    # the one place the paper's knee angle stays (short labels: the terminal table stays readable)
    t.notes.append("Knee: the paper's angle (180 deg = straight), as its Table II; knee flexion everywhere "
                   "else is clinical (0 deg = straight, flexion positive).")
    return t


def table_gait(data: dict[str, Any]) -> Table:
    t = _method_table(data, "Accuracy and gait (beyond the paper)", _GAIT)
    t.notes.append("'-' = not defined for a single sensor's data (or for the truth itself)."
                   + (" 'truth' = the simulator's true joints on the reference timeline."
                      if "truth" in t.columns else ""))
    return t


def table_sensors(data: dict[str, Any]) -> Table:
    has_truth = data["session"].get("has_truth")
    cols = ["Sensor", "coverage RO (%)", "max outlier share (%)", "unusable joints"]
    if has_truth:
        cols += ["joint RMSE RO (cm)", "calib. rotation err (deg)", "calib. translation err (cm)",
                 "clock offset err (ms)"]
    t = Table("Sensors", cols)
    c = _Cells(data)
    for s, e in data.get("sensors", {}).items():
        shares = [v for v in ((e.get("cleaned") or {}).get("outlier_share") or {}).values() if v is not None]
        row = [s, c.cell(f"sensors.{s}.cleaned.coverage", 100.0, "{:.1f}"),
               f"{100 * max(shares):.1f}" if shares else c.cell(f"sensors.{s}.cleaned.outlier_share"),
               ", ".join((e.get("cleaned") or {}).get("unusable_joints") or []) or "none"]
        if has_truth:
            row += [c.cell(f"sensors.{s}.cleaned.joint_rmse_m", 100.0, "{:.2f}"),
                    c.cell(f"truth.calibration.{s}.rotation_deg", 1.0, "{:.3f}"),
                    c.cell(f"truth.calibration.{s}.translation_m", 100.0, "{:.2f}"),
                    c.cell(f"truth.clock_offset_error_s.{s}", 1000.0, "{:.2f}")]
        t.rows.append(row)
    return c.finish(t)


def table_outliers(data: dict[str, Any]) -> Table | None:
    if "truth" not in data:
        return None
    t = Table("Outlier detection vs injected gross faults (truth)",
              ["Sensor", "precision", "recall", "precision, usable joints", "recall, usable joints", "TP", "FP", "FN"])
    c = _Cells(data)
    per = data["truth"]["outliers"].get("per_sensor", {})
    for s, e in per.items():
        ps = f"truth.outliers.per_sensor.{s}"
        t.rows.append([s, c.cell(f"{ps}.precision"), c.cell(f"{ps}.recall"), c.cell(f"{ps}.usable_precision"),
                       c.cell(f"{ps}.usable_recall"), str(e["tp"]), str(e["fp"]), str(e["fn"])])
    o = data["truth"]["outliers"]
    t.rows.append(["all", c.cell("truth.outliers.precision"), c.cell("truth.outliers.recall"),
                   c.cell("truth.outliers.usable_precision"), c.cell("truth.outliers.usable_recall"),
                   str(o.get("tp", "-")), str(o.get("fp", "-")), str(o.get("fn", "-"))])
    t.notes.append("A call is right when the joint-frame is truly > 10 cm off; recall is over injected gross faults. "
                   "precision / recall: every joint-frame clean.mcap rejects, all frames of a joint the 1/3 rule "
                   "made unusable included (TP/FP/FN count these); 'usable joints': the per-frame decisions on the "
                   "joints kept usable (the cleaner's headline figure in docs/clean.md).")
    return c.finish(t)


def table_cross_view(data: dict[str, Any]) -> Table | None:
    """Per sensor, how many judged samples each cross-view rule decided (and how many it
    rejected); None without a cross-view pass. Only the rules that decided anything."""
    per = {s: (e.get("cleaned") or {}).get("cross_view_rules") or {} for s, e in data.get("sensors", {}).items()}
    rules = [r for r in next(iter(per.values()), {}) if any((v.get(r) or {}).get("decided") for v in per.values())]
    if not rules:
        return None
    t = Table("Cross-view pass: which rule decided (samples judged, of them rejected)", ["Sensor", *rules])
    for s, v in per.items():
        t.rows.append([s, *(f"{v[r]['decided']} ({v[r]['calls']})" if v[r]["decided"] is not None else "-"
                            for r in rules)])
    t.notes.append("consensus = 3 or more agreeing others; pair/majority/continuity/state/bones/window/undecided = "
                   "the two-others rule of a 3-sensor rig (docs/clean.md, 'Two others').")
    return t


def all_tables(data: dict[str, Any]) -> list[Table]:
    out = [table1(data), table2(data), table_gait(data), table_sensors(data)]
    cv = table_cross_view(data)
    if cv is not None:
        out.append(cv)
    o = table_outliers(data)
    if o is not None:
        out.append(o)
    out += stride_tables(data, Table) + reference_tables(data, Table)
    return out


def _md_table(t: Table) -> str:
    def esc(s: str) -> str:
        return s.replace("|", "\\|")

    lines = [f"### {t.title}", "", "| " + " | ".join(esc(c) for c in t.columns) + " |",
             "|" + "|".join("---" for _ in t.columns) + "|"]
    lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in t.rows]
    if t.notes:
        lines.append("")
        lines += [f"- {esc(n)}" for n in t.notes]
    return "\n".join(lines) + "\n"


def render_markdown(data: dict[str, Any], figures: dict[str, str] | None = None,
                    tables: Callable[[dict[str, Any]], list[Table]] = all_tables) -> str:
    """report.md text: session, missing inputs, tables, figures, notes on meaningless measures."""
    s = data["session"]
    parts = [f"# kinlog report: session {s.get('id') or '(unknown id)'}", "",
             f"- folder: `{s.get('dir')}`", f"- pipeline: {s.get('pipeline') or '-'}",
             f"- reference frame: {s.get('reference') or '-'}; sensors: {', '.join(s.get('sensors') or []) or '-'}",
             f"- frames (fused): {s.get('n_frames') if s.get('n_frames') is not None else '-'}; duration: "
             + (f"{s['duration_s']:.1f} s" if s.get("duration_s") else "-"),
             f"- truth: {'yes (simulated session)' if s.get('has_truth') else 'no (truth metrics omitted)'}",
             "",
             "Methods (paper Section IV.B): **RO** = each sensor's cleaned data; **AWF** = adaptive weighted "
             "fusion without removing outliers; **RO+AF** = cleaned, average fusion; **RO+AWF** = cleaned, "
             "adaptive weighted fusion (the paper's method); **kinlog** = this session's fused.mcap.",
             ""]
    if data.get("missing"):
        parts += ["## Missing or unreadable inputs", ""] + [f"- {m}" for m in data["missing"]] + [""]
    if data.get("notes"):
        parts += ["## Notes", ""] + [f"- {m}" for m in data["notes"]] + [""]
    parts += ["## Tables", ""]
    for t in tables(data):
        parts += [_md_table(t), ""]
    if figures:
        parts += ["## Figures", ""]
        for title, fname in figures.items():
            parts += [f"### {title}", "", f"![{title}]({fname})", ""]
    parts += ["## Measures a design makes meaningless", ""]
    parts += [f"- `{m['measure']}` ({m['method']}): {m['why']}" for m in data.get("meaningless", [])]
    parts += ["", "Keys of report.json: see docs/report.md.", ""]
    return "\n".join(parts)
