"""report.rrd: the report's time series under the entity prefix ``/report``.

- ``/report/knee_flexion/<series>/left|right``: knee flexion (deg, clinical convention: 0 straight,
  flexion positive) of the reference sensor's
  initial data (``initial_<ref>``), of every method (``AWF``, ``RO_AF``, ``RO_AWF``, ``kinlog``)
  and, with truth, of the truth (``truth``);
- ``/report/step_width/<series>``: step width (m);
- ``/report/bone_length/<bone>/<series>``: length (m) of each Table I bone;
- ``/report/weights/<sensor>``: the kinlog fusion's mean weight of each sensor over joints.

Entity names use ``_`` for the ``+`` of method names (``RO+AF`` -> ``RO_AF``); the series'
display names keep the method names.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import rerun.blueprint as rrb

from kinlog.viz.rr import FUSED_COLOR, TIMELINE, TRUTH_COLOR, RrdOut, sensor_color
from kinlog.viz.session import SessionInfo, session_in_folder

if TYPE_CHECKING:  # the report hands its data in; viz and report do not import each other
    from kinlog.report.build import Report

# the report's methods (kinlog.report.build.METHODS), in its order, and their colours
_METHOD_COLORS = {"AWF": (214, 39, 40, 255), "RO+AF": (255, 127, 14, 255), "RO+AWF": (31, 119, 180, 255),
                  "kinlog": FUSED_COLOR}  # the fused skeleton's colour: truth keeps the green
_INITIAL_COLOR = (127, 127, 127, 255)


def slug(name: str) -> str:
    """An entity-path-safe name: ``RO+AF`` -> ``RO_AF``."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)


def write_report_rrd(rep: Report, path: str | Path, session: SessionInfo | None = None) -> Path:
    """Write report.rrd of a computed report; returns the path."""
    from kinlog.metrics.weights import weight_lines

    ref = rep.data["session"].get("reference")
    series = []
    if ref and f"{ref}/initial" in rep.series:
        series.append((f"initial_{ref}", f"{ref} initial", rep.series[f"{ref}/initial"], _INITIAL_COLOR))
    series += [(slug(m), m, rep.series[m], _METHOD_COLORS[m]) for m in _METHOD_COLORS if m in rep.series]
    if "truth" in rep.series:
        series.append(("truth", "truth", rep.series["truth"], TRUTH_COLOR))
    if session is None:
        session = session_in_folder(Path(path).parent, pipeline=rep.data["session"].get("pipeline"))
    with RrdOut(path, rep.session_id or "unknown-session", "report", session) as out:
        for key, label, s, color in series:
            for side, values in (("left", s.knee_flexion_left_deg), ("right", s.knee_flexion_right_deg)):
                if values is not None:
                    out.send_scalars(out.entity("knee_flexion", key, side), s.t_ns, values, color, f"{label} {side}")
            out.send_scalars(out.entity("step_width", key), s.t_ns, s.step_width_m, color, label)
            for bone, v in s.bone_lengths_m.items():
                out.send_scalars(out.entity("bone_length", bone, key), s.t_ns, v, color, label)
        lines = weight_lines(rep.weights, rep.joint_set, rep.extra)
        if lines is not None:
            t_ns, sensors, mean, _ = lines
            order = list(rep.data["session"].get("sensors") or sensors)
            for i, sensor in enumerate(sensors):
                color = sensor_color(out.sensor_class(sensor, order.index(sensor) if sensor in order else i))
                out.send_scalars(out.entity("weights", sensor), t_ns, mean[:, i], color, sensor)
        out.rec.send_blueprint(stage_blueprint(), make_active=False, make_default=True)
    return Path(path)


def stage_blueprint() -> rrb.Blueprint:
    """report.rrd's own layout (a default, never made active): its time series in a grid."""
    return rrb.Blueprint(
        rrb.Grid(
            rrb.TimeSeriesView(origin="/report/knee_flexion", name="knee flexion (deg, 0 = straight)"),
            rrb.TimeSeriesView(origin="/report/step_width", name="step width (m)"),
            rrb.TimeSeriesView(origin="/report/weights", name="fusion weights (mean over joints)"),
            rrb.TimeSeriesView(origin="/report/bone_length", name="bone lengths (m)"),
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )
