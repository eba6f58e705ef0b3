"""clean.rrd: what the clean stage did, per sensor.

Entities (timeline ``session_time``; raw host timestamps; each sensor in its own camera
frame, x left, y up, z forward: ``ViewCoordinates.LUF`` on ``/raw`` and ``/clean``):
- ``/raw/<sensor>/subject``: the selected subject's skeleton as reported, for side by side;
- ``/clean/<sensor>/body``: the cleaned skeleton (accepted joints, bones in the sensor's colour);
- ``/clean/<sensor>/rejected``: the rejected joint-frames where they were reported, red, their
  class naming the reason (shown on hover) (the paper's Fig. 5a/b markings over time);
- ``/clean/fig5a/<sensor>/<joint>``: static, for one joint (default KneeLeft): all its samples
  (normal blue, outliers red), the K-means centres and a sphere of radius mu + 3 sigma around
  each centre (the paper's Fig. 5a);
- ``/clean/rejected_per_frame/<sensor>``: number of rejected joints per frame (time series).

The file carries its own layout as a *default* blueprint only (never made active), so the
session layout of ``kinlog view`` is not overridden by it.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from kinlog.joints import JointSet
from kinlog.stages.clean import CleanResult
from kinlog.types import Reason
from kinlog.viz.blueprint import CAMERA_EYE
from kinlog.viz.rr import REJECT_COLOR, TIMELINE, RrdOut, sensor_color
from kinlog.viz.session import SessionInfo

NORMAL_BLUE = (31, 119, 255, 255)
CENTRE_COLOR = (20, 20, 20, 255)


def _fig5a(out: RrdOut, sensor: str, res: CleanResult, joint: str) -> None:
    js = res.skeletons.joint_set
    if not js.has(joint) or res.clusters is None or res.raw_positions is None:
        return
    j = js.index(joint)
    sk = res.skeletons
    allp = res.input_positions[:, j] if res.input_positions is not None else res.raw_positions[:, j]
    rej = (sk.reason[:, j] != Reason.OK) & (sk.reason[:, j] != Reason.MISSING)
    ok = np.isfinite(allp).all(axis=1)
    base = out.entity("fig5a", sensor, joint)
    cols = np.where(rej[ok][:, None], np.array(REJECT_COLOR, dtype=np.uint8), np.array(NORMAL_BLUE, dtype=np.uint8))
    out.log_static(base + "/points", rr.Points3D(allp[ok].astype(np.float32), colors=cols, radii=0.006,
                                                 show_labels=False))
    c = res.clusters.centres[j]
    thr = res.clusters.thresholds[j]
    have = np.isfinite(c).all(axis=1) & (res.clusters.counts[j] > 0)
    if have.any():
        labels = [f"n={int(n)}" + ("" if np.isfinite(t) else " small") for n, t in
                  zip(res.clusters.counts[j][have], thr[have], strict=True)]
        out.log_static(base + "/centres", rr.Points3D(c[have].astype(np.float32), colors=[CENTRE_COLOR], radii=0.02,
                                                      labels=labels, show_labels=False))
        big = have & np.isfinite(thr)
        if big.any():
            r = thr[big].astype(np.float32)
            out.log_static(base + "/thresholds", rr.Ellipsoids3D(
                centers=c[big].astype(np.float32), half_sizes=np.repeat(r[:, None], 3, axis=1),
                colors=[(120, 120, 120, 255)], fill_mode=rr.components.FillMode.MajorWireframe, line_radii=0.001))


class CleanRrd:
    """``clean.rrd`` written chunk by chunk (a context manager): the topology and view
    coordinates first, then :meth:`log_chunk` per chunk of results (time series append), the
    Fig. 5a of the first chunk (static), the blueprint at the end. ``joint_set``: the session's."""

    def __init__(self, path: str | Path, session_id: str, names: list[str], joint_set: JointSet | None,
                 joint: str = "KneeLeft", session: SessionInfo | None = None) -> None:
        self.out = RrdOut(path, session_id, "clean", session)
        self.names, self.joint_set, self.joint = names, joint_set, joint
        self._fig5a_done = False

    def __enter__(self) -> CleanRrd:
        out = self.out.__enter__()
        if self.names and self.joint_set is not None:
            out.log_topology(self.joint_set, self.names, roots=["/clean", "/raw"])
        out.log_view_coordinates("/raw", rr.ViewCoordinates.LUF)
        out.log_view_coordinates("/clean", rr.ViewCoordinates.LUF)
        return self

    def log_chunk(self, results: dict[str, CleanResult]) -> None:
        """One chunk's results (sensor -> CleanResult, in the session's sensor order)."""
        out = self.out
        for s in results:
            i = self.names.index(s)
            res = results[s]
            sk = res.skeletons
            cid = out.sensor_class(s, i)
            out.send_skeletons(out.entity(s, "body"), sk.t_ns, sk.positions, sk.valid, cid)
            raw = res.raw_positions if res.raw_positions is not None else sk.positions
            if res.raw_positions is not None:
                fin = np.isfinite(res.raw_positions).all(axis=2)
                out.send_skeletons(f"/raw/{s}/subject", sk.t_ns, res.raw_positions, fin, cid, radius=0.012)
            out.send_rejected(out.entity(s, "rejected"), sk.t_ns, raw, _raw_order(res, sk.reason))
            rej = ((sk.reason != Reason.OK) & (sk.reason != Reason.MISSING)).sum(axis=1).astype(np.float64)
            out.send_scalars(out.entity("rejected_per_frame", s), sk.t_ns, rej, color=sensor_color(cid), name=s)
            if not self._fig5a_done:
                _fig5a(out, s, res, self.joint)
        self._fig5a_done = True

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> bool:
        if et is None:
            self.out.rec.send_blueprint(stage_blueprint(self.joint, self.names[0] if self.names else ""),
                                        make_active=False, make_default=True)
        return self.out.__exit__(et, ev, tb)


def write_clean_rrd(path: str | Path, session_id: str, results: dict[str, CleanResult], joint: str = "KneeLeft",
                    session: SessionInfo | None = None) -> None:
    """Write ``clean.rrd`` for one session (see module doc). ``results`` from ``clean_session``."""
    names = list(results)
    js = results[names[0]].skeletons.joint_set if names else None
    with CleanRrd(path, session_id, names, js, joint, session) as out:
        out.log_chunk(results)


def stage_blueprint(joint: str = "KneeLeft", fig5a_sensor: str = "") -> rrb.Blueprint:
    """clean.rrd's own layout: raw | cleaned | Fig. 5a (of one sensor: each sensor's cloud is in
    its own camera frame, so several would overlap meaninglessly), rejected joints per frame below."""
    fig5a = f"/clean/fig5a/{fig5a_sensor}/**" if fig5a_sensor else "/clean/fig5a/**"
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/raw", name="raw subject (camera frames)", eye_controls=CAMERA_EYE),
                rrb.Spatial3DView(origin="/clean", name="cleaned (red = rejected)", eye_controls=CAMERA_EYE,
                                  contents=["/clean/**", "- /clean/fig5a/**", "- /clean/rejected_per_frame/**"]),
                rrb.Spatial3DView(origin="/clean", name=f"Fig. 5a: {joint}, {fig5a_sensor}".rstrip(", "),
                                  contents=[fig5a]),
            ),
            rrb.TimeSeriesView(origin="/clean/rejected_per_frame", name="rejected joints per frame"),
            row_shares=[3, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def _raw_order(res: CleanResult, values: np.ndarray) -> np.ndarray:
    """Per-joint values in the raw (as reported) joint order: the legs of relabelled frames swap back."""
    sk = res.skeletons
    out = values.copy()
    sw = (sk.correction & 2) != 0  # Correction.LEG_SWAP
    if sw.any():
        inv = np.argsort(sk.joint_set.leg_mirror)
        out[sw] = out[sw][:, inv]
    return out
