"""Foxglove channels beside kinlog's own, so Foxglove's 3D panel shows the skeletons with no kinlog schema.

- ``/foxglove/scene`` (``foxglove.SceneUpdate``), one message per frame: per skeleton one
  ``SceneEntity`` (id = ``fused`` or the sensor name, ``frame_id`` ``world``) with a sphere per
  valid joint and a ``LINE_LIST`` of its bones, in the skeleton's kinlog colour;
- ``/foxglove/tf`` (``foxglove.FrameTransform``), once per sensor: ``world`` -> the sensor.

``world`` is the levelled reference frame of the rerun views (``kinlog.viz.level``) in
Foxglove's z-up convention: x = the reference camera's forward made horizontal, y = its left,
z = up, the floor at z = 0. Messages come from the optional ``foxglove-schemas-protobuf``
package (``pip install 'kinlog[foxglove]'``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from kinlog.types import Calibration
from kinlog.viz.level import Level

SCENE_TOPIC = "/foxglove/scene"
TF_TOPIC = "/foxglove/tf"
WORLD = "world"
# the levelled frame (x left, y up, z forward) -> Foxglove's world (x forward, y left, z up)
LUF_TO_FLU = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
JOINT_SIZE_M = 0.04
BONE_THICKNESS_M = 0.012
LIFETIME_NS = 200_000_000  # a skeleton not updated for 0.2 s disappears


def available() -> bool:
    """Whether the optional ``foxglove-schemas-protobuf`` package is installed."""
    try:
        import foxglove_schemas_protobuf  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class SceneSkeleton:
    """One skeleton series for the scene: t_ns int64 (n,), positions float64 (n, j, 3) in the
    reference frame (metres), valid bool (n, j), color RGBA 0..255."""

    name: str
    t_ns: np.ndarray
    positions: np.ndarray
    valid: np.ndarray
    color: Sequence[int]


def _to_world(level: Level) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, translation) of reference frame -> Foxglove world."""
    return LUF_TO_FLU @ level.rotation, LUF_TO_FLU @ level.translation


def scene_updates(skeletons: Sequence[SceneSkeleton], bones: np.ndarray, level: Level) -> list[tuple[int, object]]:
    """(log time ns, SceneUpdate) per distinct frame time of the skeletons, time-ordered.

    bones: int (n_bones, 2) joint index pairs.
    """
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    rot, trans = _to_world(level)
    by_time: dict[int, SceneUpdate] = {}
    bones = np.asarray(bones, dtype=np.intp)
    for sk in skeletons:
        color = Color(r=sk.color[0] / 255, g=sk.color[1] / 255, b=sk.color[2] / 255, a=sk.color[3] / 255)
        world = np.asarray(sk.positions, dtype=np.float64) @ rot.T + trans
        valid = np.asarray(sk.valid, dtype=bool) & np.isfinite(world).all(axis=2)
        for k, t in enumerate(np.asarray(sk.t_ns, dtype=np.int64)):
            if not valid[k].any():
                continue
            upd = by_time.setdefault(int(t), SceneUpdate())
            ent = upd.entities.add(id=sk.name, frame_id=WORLD, frame_locked=False)
            ent.timestamp.FromNanoseconds(int(t))
            ent.lifetime.FromNanoseconds(LIFETIME_NS)
            for p in world[k][valid[k]]:
                s = ent.spheres.add(color=color)
                s.pose.position.x, s.pose.position.y, s.pose.position.z = (float(v) for v in p)
                s.pose.orientation.w = 1.0
                s.size.x = s.size.y = s.size.z = JOINT_SIZE_M
            ok = valid[k][bones[:, 0]] & valid[k][bones[:, 1]]
            if ok.any():
                line = ent.lines.add(type=LinePrimitive.LINE_LIST, thickness=BONE_THICKNESS_M, color=color)
                line.pose.orientation.w = 1.0
                for p in world[k][bones[ok].ravel()]:
                    q = line.points.add()
                    q.x, q.y, q.z = (float(v) for v in p)
    return sorted(by_time.items())


def frame_transforms(calibrations: Mapping[str, Calibration], level: Level, t_ns: int) -> list[tuple[int, object]]:
    """(log time, FrameTransform world -> sensor) per sensor, all at ``t_ns``."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    rot, trans = _to_world(level)
    out: list[tuple[int, object]] = []
    for s, cal in calibrations.items():
        # sensor (Kinect camera frame) -> world; the child frame keeps the Kinect's axes
        r = rot @ cal.transform.rotation
        t = rot @ np.asarray(cal.transform.translation) + trans
        q = Rotation.from_matrix(r).as_quat()  # x, y, z, w
        msg = FrameTransform(parent_frame_id=WORLD, child_frame_id=s)
        msg.timestamp.FromNanoseconds(int(t_ns))
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in t)
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = (float(v) for v in q)
        out.append((int(t_ns), msg))
    return out


NOT_INSTALLED = "not written: foxglove-schemas-protobuf is not installed (pip install 'kinlog[foxglove]')"


def write_channels(out: object, aligned: Mapping[str, object], calibrations: Mapping[str, Calibration],
                   skeletons: Sequence[SceneSkeleton]) -> str:
    """Write ``/foxglove/scene`` and ``/foxglove/tf`` into an open ``kinlog.io.McapOut``.

    aligned: sensor -> Skeletons on the reference timeline (the levelling is estimated from
    them, as for the rerun views); skeletons: what the scene draws. Returns what was done
    (for the stage summary): "written" or why not.
    """
    if not available():
        return NOT_INSTALLED
    from kinlog.viz.level import camera_up_axes, estimate_level

    first = next(iter(aligned.values()), None)
    if first is None or not skeletons:
        return "not written: no skeletons"
    js = first.joint_set  # type: ignore[attr-defined]
    level = estimate_level([sk.positions for sk in aligned.values()], list(js.joints),  # type: ignore[attr-defined]
                           camera_up_axes(calibrations))
    scene = scene_updates(skeletons, js.bone_index, level)
    if scene:
        out.write(SCENE_TOPIC, scene)  # type: ignore[attr-defined]
        out.write(TF_TOPIC, frame_transforms(calibrations, level, scene[0][0]))  # type: ignore[attr-defined]
    return "written"
