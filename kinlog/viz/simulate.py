"""Rerun log of a simulated session: the truth in the world frame and every sensor's view.

Entities (timeline ``session_time`` = host timestamps of each sensor, truth on its own true
time; ``/raw`` and ``/truth`` are the world frame, y up: ``ViewCoordinates.LUF``):
- ``/truth/world/skeleton``: the true skeleton (green), world frame;
- ``/truth/world/<sensor>``: each sensor's true pose (Transform3D);
- ``/raw/<sensor>/joints``: that sensor's subject body as reported (bones as the keypoint
  connections of the sensor's class), in its own frame, placed in the world by its true pose
  so all views overlay the truth. Faulty joints (any fault but whole-body mirroring) are red,
  gross outliers larger;
- ``/raw/<sensor>/camera``: the sensor's depth camera (Pinhole frustum) and, under it, the
  joints projected into its 512 x 424 image (the sensor's own view), same colours;
- ``/raw/<sensor>/gross_joints``: number of gross joint-frames per frame (a time series).

``SimulationLog`` writes it a time chunk at a time (``simulate_chunks``), so a long session's
columns never exist for the whole session at once.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from kinlog.adapters.simulate.sim import SimResult
from kinlog.io.reader import _natural as natural_key
from kinlog.types import Fault
from kinlog.viz.rr import REJECT_COLOR, TIMELINE, TRUTH_CLASS, RrdOut, sensor_color
from kinlog.viz.session import SessionInfo, is_wall_clock

_NOT_HIGHLIGHTED = np.uint16(Fault.MIRRORED)
W, H = 512, 424  # Kinect v2 depth image, pixels
FX = 365.0  # Kinect v2 depth focal length, pixels (70.6 deg horizontal FOV)


def _pose_archetype(pose: object) -> rr.Transform3D:
    return rr.Transform3D(translation=pose.translation, mat3x3=pose.rotation)  # type: ignore[attr-defined]


def log_simulation(result: SimResult, rrd_path: str | Path, session_id: str,
                   session: SessionInfo | None = None) -> Path:
    """Write the ``.rrd`` of a simulation; returns its path."""
    with SimulationLog(rrd_path, session_id, session) as log:
        log.add(result)
    return Path(rrd_path)


def session_of(raw_path: str | Path, session_id: str, first: SimResult) -> SessionInfo:
    """The SessionInfo ``session_info`` would read from the simulated ``raw_path`` once it is
    written, from the session's ``first`` chunk (the .rrd is written beside the MCAP file)."""
    path = Path(raw_path)
    starts = [int(r.t_ns[0]) for r in first.raws.values() if r.n_frames]
    start = min(starts) if starts else 0
    return SessionInfo(name=path.resolve().parent.name or path.stem, session_id=session_id, subject="simulated",
                       start_ns=start, wall_clock=is_wall_clock(start),
                       sensors=tuple(sorted(first.raws, key=natural_key)))


class SimulationLog:
    """The ``.rrd`` of a simulation written a time chunk at a time: ``add`` each chunk's
    ``SimResult`` (``simulate_chunks``) in time order inside the ``with`` block; the static
    parts (view coordinates, skeleton topology, poses, cameras) come with the first chunk."""

    def __init__(self, rrd_path: str | Path, session_id: str, session: SessionInfo | None = None) -> None:
        self._out = RrdOut(rrd_path, session_id, "raw", session)
        self._classes: dict[str, int] = {}

    def __enter__(self) -> SimulationLog:
        self._out.__enter__()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> bool:
        if et is None:
            self._out.rec.send_blueprint(stage_blueprint(), make_active=False, make_default=True)
        return self._out.__exit__(et, ev, tb)

    def add(self, result: SimResult) -> None:
        """Log one chunk (the first also logs the static parts)."""
        out = self._out
        truth = result.truth
        if not self._classes:
            self._static(result)
        out.send_skeletons("/truth/world/skeleton", truth.t_ns, truth.world,
                           np.ones(truth.world.shape[:2], dtype=bool), TRUTH_CLASS, radius=0.02)
        for s, raw in result.raws.items():
            if raw.n_frames:
                self._sensor(result, s, self._classes[s])

    def _static(self, result: SimResult) -> None:
        out = self._out
        truth = result.truth
        out.log_view_coordinates("/raw", rr.ViewCoordinates.LUF)
        out.log_view_coordinates("/truth", rr.ViewCoordinates.LUF)
        out.log_topology(truth.joint_set, list(result.raws), roots=["/raw", "/truth"])
        for i, s in enumerate(result.raws):
            pose = truth.poses[s]
            cid = self._classes[s] = out.sensor_class(s, i)
            # the sensor's frame placed in the world; its data are logged in camera coordinates
            out.log_static(f"/truth/world/{s}", _pose_archetype(pose))
            out.log_static(f"/raw/{s}", _pose_archetype(pose))
            out.log_static(f"/raw/{s}/camera", rr.Pinhole(
                focal_length=[FX, FX], width=W, height=H, camera_xyz=rr.ViewCoordinates.LUF,
                image_plane_distance=0.3, color=sensor_color(cid)))
            out.log_static(f"/raw/{s}/joints", rr.Points3D.from_fields(show_labels=False))

    def _sensor(self, result: SimResult, s: str, cid: int) -> None:
        """One sensor's subject body (3-D and projected into its depth image) and gross count."""
        out = self._out
        rec = out.rec
        raw = result.raws[s]
        js = result.truth.joint_set
        color = sensor_color(cid)
        f = result.truth.faults[s]
        slot = result.subject_slot[s].astype(np.intp)
        subj = slot >= 0
        rows = np.arange(raw.n_frames)
        pos = raw.positions[rows, np.maximum(slot, 0)]
        valid = np.isfinite(pos).all(-1) & subj[:, None]
        bad = ((f & ~_NOT_HIGHLIGHTED) != 0) & ((f & np.uint16(Fault.NOT_TRACKED)) == 0)
        gross = (f & np.uint16(Fault.GROSS)) != 0
        colors = np.where(bad[..., None], np.array(REJECT_COLOR, np.uint8), np.array(color, np.uint8))
        radii = np.where(gross, 0.03, 0.015).astype(np.float32)
        t = raw.t_ns
        lengths = valid.sum(axis=1)
        rec.send_columns(
            f"/raw/{s}/joints", indexes=out.indexes(t),
            columns=rr.Points3D.columns(
                positions=pos[valid].astype(np.float32), colors=colors[valid], radii=radii[valid],
                keypoint_ids=np.broadcast_to(np.arange(len(js)), valid.shape)[valid].astype(np.uint16),
                class_ids=np.full(int(valid.sum()), cid, dtype=np.uint16),
            ).partition(lengths),
        )
        # the sensor's own view: joints projected into its 512 x 424 depth image
        z = np.where(valid, pos[..., 2], np.nan)
        uv = np.stack([W / 2 - FX * pos[..., 0] / z, H / 2 - FX * pos[..., 1] / z], -1)
        rec.send_columns(
            f"/raw/{s}/camera/joints", indexes=out.indexes(t),
            columns=rr.Points2D.columns(
                positions=uv[valid].astype(np.float32), colors=colors[valid],
                radii=np.where(gross, 5.0, 2.5)[valid].astype(np.float32)).partition(lengths),
        )
        out.send_scalars(f"/raw/gross_joints/{s}", t, gross.sum(axis=1).astype(float), color=color, name=s)


def stage_blueprint() -> rrb.Blueprint:
    """The simulation's own layout (a default, never made active): truth and raw views, gross joints."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/truth", name="truth (world)"),
                rrb.Spatial3DView(origin="/", name="raw sensors in the world (red = faulty)",
                                  contents=["/raw/**", "/truth/world/skeleton/**", "- /raw/gross_joints/**"]),
            ),
            rrb.TimeSeriesView(origin="/raw/gross_joints", name="gross joints per frame"),
            row_shares=[3, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )
