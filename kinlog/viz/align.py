"""Rerun logging of the align stage (``aligned.rrd``, entity prefix ``/aligned``).

3D entities are in the *levelled* reference frame (``kinlog.viz.level``: the reference
camera's frame turned so that up, found from the floor plane of the feet, is +y and the floor
is at y = 0; x left, z forward as the camera looks: ``ViewCoordinates.LUF`` on ``/aligned``).

- ``/aligned/<sensor>``: every sensor's skeleton, overlaid (bones in the sensor's colour);
- ``/aligned/sensors/<sensor>``: the estimated sensor pose (Transform3D + axes + a Kinect v2
  depth-camera frustum as a Pinhole);
- ``/aligned/residuals/<sensor>``: per-frame RMS distance to the reference, mm;
- ``/aligned/clock/<sensor>``: windowed clock offsets (host - reference), ms;
- ``/aligned/leg_swaps/<sensor>``: markers at the frames align relabelled;
- ``/aligned/summary``: a markdown table of the calibration.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from kinlog.stages.align import AlignResult
from kinlog.stages.align.chunked import ChunkedAlign, ChunkOut
from kinlog.types import Calibration
from kinlog.viz.blueprint import LEVEL_EYE, VIEW_CONTENTS
from kinlog.viz.level import Level, camera_up_axes, estimate_level
from kinlog.viz.rr import TIMELINE, RrdOut, sensor_color
from kinlog.viz.session import SessionInfo

# Kinect v2 depth camera: 512 x 424 px, 70.6 x 60 deg
_DEPTH_W, _DEPTH_H = 512, 424
_DEPTH_F = float((_DEPTH_W / 2) / np.tan(np.radians(70.6 / 2)))


def log_align(path: str | Path, session_id: str, res: AlignResult, session: SessionInfo | None = None) -> Path:
    """Write ``aligned.rrd`` for one session's AlignResult; returns the path."""
    ref_t = res.aligned[res.reference].t_ns
    sensors = list(res.aligned)
    js = res.aligned[res.reference].joint_set
    level = estimate_level([a.positions for a in res.aligned.values()], list(js.joints),
                           camera_up_axes(res.calibrations))
    with RrdOut(path, session_id, "aligned", session) as out:
        out.log_topology(js, sensors)
        out.log_view_coordinates(out.prefix, rr.ViewCoordinates.LUF)
        for i, s in enumerate(sensors):
            a = res.aligned[s]
            cid = out.sensor_class(s, i)
            color = sensor_color(cid)
            out.send_skeletons(out.entity(s), a.t_ns, level.apply(a.positions), a.valid, cid)
            log_sensor_pose(out, out.entity("sensors", s), res.calibrations[s], level, color)
            if s != res.reference:
                out.send_scalars(out.entity("residuals", s), ref_t, res.residual_rms_m[s] * 1e3, color, s)
            _log_clock_and_swaps(out, res, s, i, color)
        _log_end(out, res, level)
    return Path(path)


def _log_clock_and_swaps(out: RrdOut, res: AlignResult, s: str, i: int, color: tuple[int, int, int, int]) -> None:
    """Sensor ``s``'s (the i-th) windowed clock offsets and its leg-swap markers."""
    c = res.clocks.get(s)
    if c is not None and c.window_t_ns.size:
        t_ref = np.rint(c.to_reference(c.window_t_ns)).astype(np.int64)
        out.send_scalars(out.entity("clock", s), t_ref, c.window_offset_ns / 1e6, color, s)
    sw = res.leg_swaps.get(s)
    if sw is not None and sw.any() and c is not None:
        src_t = res.native_t_ns.get(s)
        if src_t is not None:
            t_ref = np.rint(c.to_reference(src_t[sw])).astype(np.int64)
            path_sw = out.entity("leg_swaps", s)
            out.rec.send_columns(path_sw, indexes=out.indexes(t_ref),
                                 columns=rr.Scalars.columns(scalars=np.full(t_ref.size, float(i + 1))))
            out.log_static(path_sw, rr.SeriesPoints(colors=[color], markers=["cross"], names=[s]))


def _log_end(out: RrdOut, res: AlignResult, level: Level) -> None:
    """The calibration table and the stage's blueprint."""
    out.log_static(out.entity("summary"), rr.TextDocument(_table(res, level), media_type=rr.MediaType.MARKDOWN))
    out.rec.send_blueprint(stage_blueprint(), make_active=False, make_default=True)


class ChunkedAlignLog:
    """``aligned.rrd`` of a session aligned in chunks (the same entities as :func:`log_align`):
    each chunk's skeletons and residuals as it comes (:meth:`chunk`), the sensor poses, clocks,
    leg swaps and the table at the end (:meth:`finish`). Levelled once, from the estimate's
    subsample of aligned joints. A context manager; the file appears when it closes."""

    def __init__(self, path: str | Path, session_id: str, ca: ChunkedAlign, session: SessionInfo | None = None) -> None:
        self.ca = ca
        self.out = RrdOut(path, session_id, "aligned", session)
        ups = np.array([ca.transforms[s].rotation @ np.array([0.0, 1.0, 0.0]) for s in ca.sensors])
        self.level = estimate_level(ca.level_positions, list(ca.joint_set.joints), ups)

    def __enter__(self) -> ChunkedAlignLog:
        out = self.out.__enter__()
        out.log_topology(self.ca.joint_set, self.ca.sensors)
        out.log_view_coordinates(out.prefix, rr.ViewCoordinates.LUF)
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> bool:
        return bool(self.out.__exit__(et, ev, tb))

    def chunk(self, co: ChunkOut) -> None:
        """One chunk's aligned skeletons (levelled) and residuals to the reference."""
        out = self.out
        for i, s in enumerate(self.ca.sensors):
            a = co.aligned[s]
            if a.n_frames == 0:  # the reference saw nothing in this chunk
                continue
            cid = out.sensor_class(s, i)
            out.send_skeletons(out.entity(s), a.t_ns, self.level.apply(a.positions), a.valid, cid)
            if s != self.ca.reference:
                out.send_scalars(out.entity("residuals", s), a.t_ns, co.residual_rms_m[s] * 1e3,
                                 sensor_color(cid), s)

    def finish(self, res: AlignResult) -> None:
        """The poses, clocks, leg swaps and the table (after the last chunk)."""
        out = self.out
        for i, s in enumerate(self.ca.sensors):
            color = sensor_color(out.sensor_class(s, i))
            log_sensor_pose(out, out.entity("sensors", s), res.calibrations[s], self.level, color)
            _log_clock_and_swaps(out, res, s, i, color)
        _log_end(out, res, self.level)


def log_sensor_pose(out: RrdOut, path: str, cal: Calibration, level: Level, color: tuple[int, int, int, int]) -> None:
    """A sensor's pose in the levelled frame: Transform3D, axes and its depth-camera frustum."""
    rot, t = level.pose(cal.transform.rotation, cal.transform.translation)
    out.log_static(path, rr.Transform3D(translation=t, mat3x3=rot))
    out.log_static(path, rr.TransformAxes3D(0.2))
    out.log_static(path + "/frustum", rr.Pinhole(
        focal_length=_DEPTH_F, width=_DEPTH_W, height=_DEPTH_H, camera_xyz=rr.ViewCoordinates.LUF,
        image_plane_distance=0.3, color=color,
    ))


def stage_blueprint() -> rrb.Blueprint:
    """aligned.rrd's own layout (a default, never made active): the overlay, residuals, clocks."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/aligned", name="aligned (levelled reference frame)",
                              contents=VIEW_CONTENTS["aligned"], eye_controls=LEVEL_EYE),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/aligned/residuals", name="RMS residual to the reference (mm)"),
                rrb.TimeSeriesView(origin="/aligned/clock", name="clock offset (ms)"),
                rrb.TextDocumentView(origin="/aligned/summary", name="calibration"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def _table(res: AlignResult, level: Level) -> str:
    rows = ["| sensor | method | mirrored | offset ms | drift ppm | rms mm | leg swaps |",
            "|---|---|---|---|---|---|---|"]
    for s, v in res.summary["sensors"].items():
        rms = v.get("rms_residual_mm")
        rows.append(f"| {s} | {v['method']} | {v['mirrored']} | {v['clock_offset_ms']:.2f} | "
                    f"{v['clock_drift_ppm']:.1f} | {'' if rms is None else f'{rms:.1f}'} | {v['leg_swaps_align']} |")
    note = (f"\n3D views: the reference frame levelled by the {level.method} "
            f"(the reference camera's y axis is {level.tilt_deg:.1f} deg off the estimated up).\n")
    return f"# align: reference {res.reference}\n\n" + "\n".join(rows) + "\n" + note
