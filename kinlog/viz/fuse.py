"""fused.rrd: what the fuse stage did.

3D entities are in the levelled reference frame of aligned.rrd (``kinlog.viz.level``, the
same estimate from the same aligned skeletons), ``ViewCoordinates.LUF`` on ``/fused``.
Entities (timeline ``session_time`` = the reference timeline):
- ``/fused/body``: the fused skeleton (magenta, drawn larger than any input so it stays on top);
- ``/fused/sensors/<sensor>``: the sensor poses (axes and depth-camera frustum);
- ``/fused/cross_view/<sensor>``: joints the cross-view check rejected (red, reason on hover);
- ``/fused/weights/<joint>/<sensor>``: the weight of each sensor over time for a few key joints;
- ``/fused/variance/<joint>/<sensor>``: the variance estimate (m^2) behind those weights;
- ``/fused/n_sensors``: mean number of contributing sensors per joint, per frame.

The aligned inputs are not repeated here (they are in aligned.rrd, ``/aligned/<sensor>``);
the fused view of the session layout and of this file's default blueprint shows them when
aligned.rrd is open too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from kinlog.joints import JointSet, has_joint, joint_name
from kinlog.stages.fuse import FuseResult
from kinlog.types import Calibration, Reason, Skeletons
from kinlog.viz.align import log_sensor_pose
from kinlog.viz.blueprint import LEVEL_EYE, VIEW_CONTENTS
from kinlog.viz.level import Level, camera_up_axes, estimate_level
from kinlog.viz.rr import FUSED_CLASS, TIMELINE, RrdOut, sensor_color
from kinlog.viz.session import SessionInfo

KEY_JOINTS = ("SpineBase", "WristLeft", "KneeLeft", "AnkleRight")
FUSED_RADIUS = 0.022


def write_fuse_rrd(path: str | Path, session_id: str, aligned: dict[str, Skeletons], res: FuseResult,
                   key_joints: tuple[str, ...] = KEY_JOINTS, session: SessionInfo | None = None,
                   calibrations: dict[str, Calibration] | None = None, level: Level | None = None) -> None:
    """Write ``fused.rrd`` (see the module docstring for the entities). ``level``: the levelled
    frame when the caller has it (default: estimated from ``aligned`` and ``calibrations``)."""
    js = res.fused.joint_set
    if level is None:
        level = estimate_level([sk.positions for sk in aligned.values()], list(js.joints),
                               camera_up_axes(calibrations))
    with RrdOut(path, session_id, "fused", session) as out:
        rrd = FuseRrd(out, js, level, key_joints, calibrations)
        rrd.add(aligned, res)
        rrd.finish()


class FuseRrd:
    """``fused.rrd`` written a time chunk at a time (:meth:`add` per chunk, in time order, then
    :meth:`finish`) into an open RrdOut; one :meth:`add` of the whole session is
    :func:`write_fuse_rrd`. ``level``: the levelled frame of every chunk (one estimate)."""

    def __init__(self, out: RrdOut, js: JointSet, level: Level, key_joints: tuple[str, ...] = KEY_JOINTS,
                 calibrations: dict[str, Calibration] | None = None) -> None:
        self.out, self.js, self.level, self.calibrations = out, js, level, calibrations
        self.names = [joint_name(js, j) for j in key_joints if has_joint(js, j)]
        self._first = True

    def add(self, aligned: dict[str, Skeletons], res: FuseResult) -> None:
        """One chunk: ``res`` (its core frames) and the aligned input it was fused from (its
        frames outside ``res``'s time span are not drawn)."""
        out, level, fused, js = self.out, self.level, res.fused, self.js
        t = fused.t_ns
        if self._first:
            out.log_topology(js, list(aligned))
            out.log_view_coordinates(out.prefix, rr.ViewCoordinates.LUF)
        out.send_skeletons(out.entity("body"), t, level.apply(fused.positions), fused.valid, FUSED_CLASS,
                           radius=FUSED_RADIUS)
        for i, (s, sk) in enumerate(aligned.items()):
            cid = out.sensor_class(s, i)
            if self._first and self.calibrations and s in self.calibrations:
                log_sensor_pose(out, out.entity("sensors", s), self.calibrations[s], level, sensor_color(cid))
            rej = res.cross_view[:, i]
            if rej.any():
                rows = _rows_of(sk.t_ns, t)
                reason = np.where(rej, np.uint8(Reason.CROSS_VIEW), np.uint8(Reason.OK))
                out.send_rejected(out.entity("cross_view", s), sk.t_ns[rows], level.apply(sk.positions[rows]), reason,
                                  radius=0.025)
        w = res.weights
        for jn in self.names:
            j = js.joints.index(jn)
            for i, s in enumerate(w.sensors):
                col = sensor_color(out.sensor_class(s, i))
                out.send_scalars(out.entity("weights", jn, s), t, w.weights[:, i, j], col, s)
                out.send_scalars(out.entity("variance", jn, s), t, w.variances[:, i, j], col, s)
        out.send_scalars(out.entity("n_sensors"), t, res.n_sensors.mean(axis=1).astype(np.float64))
        self._first = False

    def finish(self) -> None:
        """The default blueprint (after the last chunk)."""
        self.out.rec.send_blueprint(stage_blueprint(self.names), make_active=False, make_default=True)


def _rows_of(t_all: np.ndarray, t_core: np.ndarray) -> slice:
    """The rows of a sorted time axis ``t_all`` that are the (contiguous) times ``t_core``."""
    if t_core.size == t_all.size:
        return slice(None)
    a = int(np.searchsorted(t_all, t_core[0], "left")) if t_core.size else 0
    return slice(a, a + t_core.size)


def stage_blueprint(joints: list[str]) -> rrb.Blueprint:
    """fused.rrd's own layout (a default, never made active): fused over the inputs, weights."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/fused", name="fused (magenta) over the aligned inputs",
                              contents=VIEW_CONTENTS["fused"], eye_controls=LEVEL_EYE),
            rrb.Vertical(*[rrb.TimeSeriesView(origin=f"/fused/weights/{j}", name=f"weights {j}") for j in joints]),
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


class FoxgloveChunks:
    """``/foxglove/scene`` and ``/foxglove/tf`` written into an open ``kinlog.io.McapOut`` a
    time chunk at a time (the transforms once, at the first scene's time), all in one levelled
    frame ``level`` (:func:`kinlog.viz.foxglove.write_channels` for a whole session)."""

    def __init__(self, out: object, calibrations: dict[str, Calibration], level: Level, bones: np.ndarray) -> None:
        from kinlog.viz import foxglove as fx

        self.fx, self.out, self.calibrations, self.level, self.bones = fx, out, calibrations, level, bones
        self.status = "written" if fx.available() else fx.NOT_INSTALLED
        self._tf = False

    def add(self, skeletons: list[object]) -> None:
        """One chunk's ``kinlog.viz.foxglove.SceneSkeleton``s."""
        if self.status != "written" or not skeletons:
            return
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        fx, out = self.fx, self.out
        scene = fx.scene_bytes(skeletons, self.bones, self.level)
        if scene:
            out.write(fx.SCENE_TOPIC, scene, SceneUpdate)  # type: ignore[attr-defined]
            if not self._tf:
                out.write(fx.TF_TOPIC, fx.frame_transforms(self.calibrations, self.level, scene[0][0]))  # type: ignore[attr-defined]
                self._tf = True
