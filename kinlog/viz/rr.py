"""Rerun logging shared by every stage.

One application id for the project, one recording id per session (the session id of the
provenance, so the ``.rrd`` files of one session open as one recording), one entity prefix
per stage (``/raw``, ``/clean``, ``/aligned``, ``/fused``, ``/report``, ``/truth``).

Time: every series is on the duration timeline ``session_time`` (ns since the session's
first raw frame, the same origin in every stage) and, when the raw host clock is a Unix
wall clock, also on the timestamp timeline ``wall_clock``. Never on a timestamp timeline of
session-relative times (that reads 1970).

Skeletons are ``Points3D`` with ``keypoint_ids`` and one class id per skeleton: the static
annotation context on each stage root (``log_topology``) names the joints (shown on hover, not drawn:
``show_labels=False``), draws the bones as keypoint connections in the class's colour (one
colour per sensor everywhere) and names the reasons of rejected joints. Whole sequences are
sent with ``send_columns``.

Stages never import rerun; the command layer opens a ``RrdOut`` and calls these helpers.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr

from kinlog.io.atomic import atomic_path
from kinlog.joints import JointSet
from kinlog.types import Reason
from kinlog.viz.session import SessionInfo

APP_ID = "kinlog"
TIMELINE = "session_time"  # duration since the session's start
WALL_TIMELINE = "wall_clock"  # the capture's wall clock, where the raw host clock is one

# one colour per sensor (RGBA), fused in magenta, truth in green, rejected in red. The fused
# skeleton is not white: the web viewer follows the browser's theme, and white vanishes on a
# light one (seen in a headless-Chromium screenshot)
SENSOR_COLORS = (
    (31, 119, 180, 255), (255, 127, 14, 255), (148, 103, 189, 255), (23, 190, 207, 255),
    (188, 189, 34, 255), (140, 86, 75, 255), (227, 119, 194, 255), (127, 127, 127, 255),
)
FUSED_COLOR = (230, 0, 230, 255)
TRUTH_COLOR = (44, 160, 44, 255)
REJECT_COLOR = (214, 39, 40, 255)

# class ids of the annotation context: sensor i is class i; the rest far above any rig size
FUSED_CLASS = 1000
TRUTH_CLASS = 1001
REJECT_CLASS = 2000  # + kinlog.types.Reason code


def sensor_color(index: int) -> tuple[int, int, int, int]:
    return SENSOR_COLORS[index % len(SENSOR_COLORS)]


def reject_class(reason: int | np.ndarray) -> int | np.ndarray:
    """Class id of a rejected joint-frame with that Reason code."""
    return REJECT_CLASS + reason


def disable_analytics_env() -> None:
    """Make sure nothing phones home from tests or CI (the SDK itself sends no analytics)."""
    os.environ.setdefault("RERUN_ANALYTICS", "false")


class RrdOut:
    """An ``.rrd`` file being written for one stage of one session; a context manager.

    Written to a temporary beside the target and renamed when the block completes. With a
    ``SessionInfo`` the recording is named after the session and carries its subject,
    session id and pipeline as properties, and ``session_time`` starts at the session's start.
    """

    def __init__(self, path: str | Path, session_id: str, stage: str, session: SessionInfo | None = None) -> None:
        disable_analytics_env()
        self.path = Path(path)
        self.stage = stage
        self.prefix = f"/{stage}"
        self.session = session or SessionInfo(name=session_id, session_id=session_id)
        self._ctx = atomic_path(self.path, overwrite=True)
        self.rec = rr.RecordingStream(APP_ID, recording_id=session_id, send_properties=False)

    def __enter__(self) -> RrdOut:
        tmp = self._ctx.__enter__()
        self.rec.save(tmp)
        self._send_properties()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> bool:
        # a failure to flush is an error of the block: the temporary is removed, nothing committed
        try:
            self.rec.flush()
            self.rec.disconnect()
        except BaseException as err:
            self._ctx.__exit__(type(err), err, err.__traceback__)
            raise
        return bool(self._ctx.__exit__(et, ev, tb))

    # -- helpers ----------------------------------------------------------------------

    def _send_properties(self) -> None:
        s = self.session
        self.rec.send_recording_name(s.name)
        if s.wall_clock:
            self.rec.send_recording_start_time_nanos(int(s.start_ns))
        self.rec.send_property("session", rr.AnyValues(
            subject=s.subject, session_id=s.session_id, pipeline=s.pipeline, stage=self.stage))

    def entity(self, *parts: str) -> str:
        return "/".join([self.prefix, *[p.strip("/") for p in parts if p]])

    def sensor_class(self, sensor: str, fallback: int) -> int:
        """The class id (= colour index) of a sensor: its place among the session's sensors."""
        return self.session.sensor_index(sensor, fallback)

    def sensor_color(self, sensor: str, fallback: int) -> tuple[int, int, int, int]:
        return sensor_color(self.sensor_class(sensor, fallback))

    def log_topology(self, js: JointSet, sensors: Sequence[str] = (), roots: Sequence[str] | None = None) -> None:
        """Static AnnotationContext on each of ``roots`` (default: the stage's prefix).

        One context per stage root, so the files of a session never write the same static
        entity (streamed together, such duplicates lost their classes in the 0.41 viewer). One
        class per sensor (its colour, its name), the fused and the true skeleton, and one class
        per rejection reason; every class names the joints as keypoints, the skeleton classes
        draw the bones as keypoint connections."""
        names = list(self.session.sensors) + [s for s in sensors if s not in self.session.sensors]
        if not names:
            names = list(sensors)
        kp = [rr.AnnotationInfo(id=i, label=n) for i, n in enumerate(js.joints)]
        bones = [tuple(map(int, b)) for b in js.bone_index]

        def cls(cid: int, label: str, color: Sequence[int], connect: bool) -> rr.ClassDescription:
            return rr.ClassDescription(info=rr.AnnotationInfo(id=cid, label=label, color=tuple(color)),
                                       keypoint_annotations=kp, keypoint_connections=bones if connect else [])

        classes = [cls(i, n, sensor_color(i), True) for i, n in enumerate(names)]
        classes += [cls(FUSED_CLASS, "fused", FUSED_COLOR, True), cls(TRUTH_CLASS, "truth", TRUTH_COLOR, True)]
        classes += [cls(int(reject_class(int(r))), f"rejected: {r.name.lower().replace('_', ' ')}", REJECT_COLOR,
                        False) for r in Reason if r not in (Reason.OK, Reason.MISSING)]
        ctx = rr.AnnotationContext(classes)
        for root in roots or [self.prefix]:
            self.rec.log(root, ctx, static=True)

    def log_view_coordinates(self, root: str, coords: rr.AsComponents) -> None:
        """Static ViewCoordinates on a 3D root (which way is up in views of it)."""
        self.rec.log(root, coords, static=True)

    def send_skeletons(
        self,
        path: str,
        t_ns: np.ndarray,
        positions: np.ndarray,
        valid: np.ndarray,
        class_id: int,
        radius: float = 0.015,
    ) -> None:
        """Valid joints per frame as one column send; the bones come from the class's keypoint
        connections (no separate line strips).

        positions: float64 (n_frames, n_joints, 3), metres; valid: bool (n_frames, n_joints);
        class_id: the skeleton's class in the annotation context (its colour and bones).
        """
        t_ns = np.asarray(t_ns, dtype=np.int64)
        if t_ns.size == 0:
            return
        valid = np.asarray(valid, dtype=bool) & np.isfinite(positions).all(axis=2)
        lengths = valid.sum(axis=1)
        pts = positions[valid].astype(np.float32)
        kid = np.broadcast_to(np.arange(positions.shape[1]), valid.shape)[valid].astype(np.uint16)
        # the class id goes with every point: a static class id beside temporal keypoints draws
        # no keypoint connections in the 0.41 viewer (checked in a screenshot)
        cid = np.full(len(pts), class_id, dtype=np.uint16)
        self.rec.send_columns(
            path, indexes=self.indexes(t_ns),
            columns=rr.Points3D.columns(positions=pts, keypoint_ids=kid, class_ids=cid).partition(lengths),
        )
        self.rec.log(path, rr.Points3D.from_fields(radii=[radius], show_labels=False), static=True)

    def send_rejected(self, path: str, t_ns: np.ndarray, positions: np.ndarray, reason: np.ndarray,
                      radius: float = 0.02) -> None:
        """Rejected joint-frames: red points whose class names the reason (shown on hover).

        positions: float64 (n_frames, n_joints, 3) where the joints were reported; reason: uint8
        (n_frames, n_joints) Reason codes (OK and MISSING are not drawn).
        """
        t_ns = np.asarray(t_ns, dtype=np.int64)
        reason = np.asarray(reason)
        shown = (reason != Reason.OK) & (reason != Reason.MISSING) & np.isfinite(positions).all(axis=2)
        if t_ns.size == 0 or not shown.any():
            return
        kid = np.broadcast_to(np.arange(positions.shape[1]), shown.shape)[shown].astype(np.uint16)
        cid = reject_class(reason[shown].astype(np.uint16))
        self.rec.send_columns(
            path, indexes=self.indexes(t_ns),
            columns=rr.Points3D.columns(positions=positions[shown].astype(np.float32), keypoint_ids=kid,
                                        class_ids=cid).partition(shown.sum(axis=1)),
        )
        self.rec.log(path, rr.Points3D.from_fields(radii=[radius], show_labels=False), static=True)

    def send_scalars(self, path: str, t_ns: np.ndarray, values: np.ndarray, color: Sequence[int] | None = None,
                     name: str | None = None) -> None:
        """A time series (NaN samples are dropped)."""
        values = np.asarray(values, dtype=np.float64)
        ok = np.isfinite(values)
        if not ok.any():
            return
        self.rec.send_columns(
            path, indexes=self.indexes(np.asarray(t_ns)[ok]), columns=rr.Scalars.columns(scalars=values[ok]),
        )
        if color is not None or name is not None:
            self.rec.log(path, rr.SeriesLines(colors=[color] if color else None, names=[name] if name else None),
                         static=True)

    def log_static(self, path: str, archetype: rr.AsComponents) -> None:
        self.rec.log(path, archetype, static=True)

    def indexes(self, t_ns: np.ndarray) -> list[rr.TimeColumn]:
        """The time columns of samples at host/reference times ``t_ns`` (int64 ns): session time,
        and the wall clock when the session has one."""
        t = np.asarray(t_ns, dtype=np.int64)
        cols = [rr.TimeColumn(TIMELINE, duration=(t - np.int64(self.session.start_ns)).astype("timedelta64[ns]"))]
        if self.session.wall_clock:
            cols.append(rr.TimeColumn(WALL_TIMELINE, timestamp=t.astype("datetime64[ns]")))
        return cols
