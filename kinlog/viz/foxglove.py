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
from typing import Any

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
            upd.entities.append(_entity_pb(sk, color, int(t), world[k], valid[k], bones))
    return sorted(by_time.items())


# --- the same scene as bytes, built for whole series ---------------------------------------
#
# A frame's SceneEntity is a head (timestamp, frame_id, id, lifetime), one ``spheres`` entry per
# valid joint and one ``lines`` entry; every sphere and line point has the same bytes but for its
# three coordinates, as long as no coordinate is exactly zero (protobuf omits a zero double).
# So the constant bytes come from protobuf itself (a template serialized with marker values) and
# the coordinates are written into copies of it with numpy; a frame with a zero coordinate is
# built with protobuf as in ``scene_updates``. The result is byte for byte
# ``SerializeToString(deterministic=True)`` of ``scene_updates``' messages (tests/viz/).

_MARK = (1.5, 2.5, 3.5)  # marker coordinates of the templates (not a colour, size or orientation value)


def _len_field(number: int, payload: bytes) -> bytes:
    from kinlog.io.wire import WT_LEN, tag, varint

    return tag(number, WT_LEN) + varint(len(payload)) + payload


def _template(serialized: bytes) -> tuple[np.ndarray, list[int]]:
    """(template bytes as uint8, byte offset of each marker coordinate)."""
    import struct

    offs = [serialized.find(struct.pack("<d", v)) for v in _MARK]
    if any(o < 0 or serialized.count(struct.pack("<d", v)) != 1 for o, v in zip(offs, _MARK, strict=True)):
        raise AssertionError("foxglove template: marker coordinates not found once each")  # pragma: no cover
    return np.frombuffer(serialized, dtype=np.uint8), offs


def _fill(template: tuple[np.ndarray, list[int]], points: np.ndarray) -> bytes:
    """Copies of the template, one per row of ``points`` float64 (n, 3), the coordinates written in."""
    tmpl, offs = template
    out = np.empty((len(points), tmpl.size), dtype=np.uint8)
    out[:] = tmpl
    for axis, off in enumerate(offs):
        out[:, off:off + 8] = np.ascontiguousarray(points[:, axis], dtype="<f8").view(np.uint8).reshape(-1, 8)
    return out.tobytes()


class _EntityBytes:
    """The constant pieces of one skeleton's entities (its name and colour)."""

    def __init__(self, name: str, color: Sequence[int]) -> None:
        from foxglove_schemas_protobuf.Color_pb2 import Color
        from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
        from foxglove_schemas_protobuf.Point3_pb2 import Point3
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
        from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive

        self.name = name
        self.color = Color(r=color[0] / 255, g=color[1] / 255, b=color[2] / 255, a=color[3] / 255)
        sphere = SpherePrimitive(color=self.color)
        sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z = _MARK
        sphere.pose.orientation.w = 1.0
        sphere.size.x = sphere.size.y = sphere.size.z = JOINT_SIZE_M
        self.sphere = _template(_len_field(SceneEntity.SPHERES_FIELD_NUMBER,
                                           sphere.SerializeToString(deterministic=True)))
        mark = Point3(x=_MARK[0], y=_MARK[1], z=_MARK[2])
        point = mark.SerializeToString(deterministic=True)
        self.point = _template(_len_field(LinePrimitive.POINTS_FIELD_NUMBER, point))
        line = LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=BONE_THICKNESS_M)
        line.pose.orientation.w = 1.0
        self.line_head = line.SerializeToString(deterministic=True)  # fields 1-3; the points (5) follow
        self.line_tail = _len_field(LinePrimitive.COLOR_FIELD_NUMBER, self.color.SerializeToString(deterministic=True))
        self.lines_field = SceneEntity.LINES_FIELD_NUMBER

    def head(self, t: int) -> bytes:
        """timestamp, frame_id, id, lifetime (fields 1-4; frame_locked false is not written)."""
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

        ent = SceneEntity(id=self.name, frame_id=WORLD, frame_locked=False)
        ent.timestamp.FromNanoseconds(t)
        ent.lifetime.FromNanoseconds(LIFETIME_NS)
        return ent.SerializeToString(deterministic=True)


def _entity_pb(sk: SceneSkeleton, color: Any, t: int, world: np.ndarray, valid: np.ndarray,
               bones: np.ndarray) -> Any:
    """One frame's SceneEntity built with protobuf (world (j, 3), valid (j,))."""
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

    ent = SceneEntity(id=sk.name, frame_id=WORLD, frame_locked=False)
    ent.timestamp.FromNanoseconds(t)
    ent.lifetime.FromNanoseconds(LIFETIME_NS)
    for p in world[valid]:
        s = ent.spheres.add(color=color)
        s.pose.position.x, s.pose.position.y, s.pose.position.z = (float(v) for v in p)
        s.pose.orientation.w = 1.0
        s.size.x = s.size.y = s.size.z = JOINT_SIZE_M
    ok = valid[bones[:, 0]] & valid[bones[:, 1]]
    if ok.any():
        line = ent.lines.add(type=LinePrimitive.LINE_LIST, thickness=BONE_THICKNESS_M, color=color)
        line.pose.orientation.w = 1.0
        for p in world[bones[ok].ravel()]:
            q = line.points.add()
            q.x, q.y, q.z = (float(v) for v in p)
    return ent


def _skeleton_entities(sk: SceneSkeleton, bones: np.ndarray, rot: np.ndarray,
                       trans: np.ndarray) -> list[tuple[int, bytes]]:
    """(frame time, serialized SceneEntity) of every frame of ``sk`` with a valid joint."""
    enc = _EntityBytes(sk.name, sk.color)
    world = np.asarray(sk.positions, dtype=np.float64) @ rot.T + trans
    valid = np.asarray(sk.valid, dtype=bool) & np.isfinite(world).all(axis=2)
    spheres = _fill(enc.sphere, world[valid])
    s_size = enc.sphere[0].size
    s_end = np.cumsum(valid.sum(axis=1)) * s_size
    ok = valid[:, bones[:, 0]] & valid[:, bones[:, 1]]  # (n, n_bones)
    fk, bi = np.nonzero(ok)
    points = _fill(enc.point, world[fk[:, None], bones[bi]].reshape(-1, 3))
    p_size = enc.point[0].size
    p_end = np.cumsum(2 * ok.sum(axis=1)) * p_size
    zero = ((world == 0.0) & valid[..., None]).any(axis=(1, 2))
    out = []
    s0 = p0 = 0
    for k, t in enumerate(np.asarray(sk.t_ns, dtype=np.int64).tolist()):
        s1, p1 = int(s_end[k]), int(p_end[k])
        if s1 > s0:
            if zero[k]:
                data = _entity_pb(sk, enc.color, t, world[k], valid[k], bones).SerializeToString(deterministic=True)
            else:
                parts = [enc.head(t), spheres[s0:s1]]
                if p1 > p0:
                    line = b"".join((enc.line_head, points[p0:p1], enc.line_tail))
                    parts.append(_len_field(enc.lines_field, line))
                data = b"".join(parts)
            out.append((t, data))
        s0, p0 = s1, p1
    return out


def scene_bytes(skeletons: Sequence[SceneSkeleton], bones: np.ndarray, level: Level) -> list[tuple[int, bytes]]:
    """``scene_updates`` serialized (deterministic protobuf bytes of each SceneUpdate), built
    for whole series: (log time ns, bytes) per distinct frame time, time-ordered.

    bones: int (n_bones, 2) joint index pairs.
    """
    from kinlog.io.wire import varint

    rot, trans = _to_world(level)
    bones = np.asarray(bones, dtype=np.intp).reshape(-1, 2)
    by_time: dict[int, list[bytes]] = {}
    for sk in skeletons:
        for t, ent in _skeleton_entities(sk, bones, rot, trans):
            by_time.setdefault(t, []).append(ent)
    tag = b"\x12"  # SceneUpdate.entities = 2, length-delimited
    return [(t, b"".join(tag + varint(len(e)) + e for e in ents)) for t, ents in sorted(by_time.items())]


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
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    scene = scene_bytes(skeletons, js.bone_index, level)
    if scene:
        out.write(SCENE_TOPIC, scene, SceneUpdate)  # type: ignore[attr-defined]
        out.write(TF_TOPIC, frame_transforms(calibrations, level, scene[0][0]))  # type: ignore[attr-defined]
    return "written"
