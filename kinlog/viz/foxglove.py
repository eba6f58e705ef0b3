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
from itertools import chain
from typing import Any, NamedTuple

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
# the coordinates are written into copies of it with numpy; the variable bytes (the timestamp's
# varints, the length prefixes) are computed for every frame at once, and each SceneUpdate is one
# join of slices of those buffers. A frame with a zero coordinate (or a negative time) is built
# with protobuf as in ``scene_updates``. The result is byte for byte
# ``SerializeToString(deterministic=True)`` of ``scene_updates``' messages (tests/viz/).

_MARK = (1.5, 2.5, 3.5)  # marker coordinates of the templates (not a colour, size or orientation value)
_ENTRY_TAG = 0x12  # SceneUpdate.entities = 2, length-delimited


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


def _fill(template: tuple[np.ndarray, list[int]], points: np.ndarray) -> np.ndarray:
    """Copies of the template, one per row of ``points`` float64 (n, 3), the coordinates
    written in: uint8 (n * template size,)."""
    tmpl, offs = template
    out = np.empty((len(points), tmpl.size), dtype=np.uint8)
    out[:] = tmpl
    for axis, off in enumerate(offs):
        out[:, off:off + 8] = np.ascontiguousarray(points[:, axis], dtype="<f8").view(np.uint8).reshape(-1, 8)
    return out.reshape(-1)


def _varints(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Protobuf varints of non-negative ints v (n,): (uint8 (n, 10) bytes, int64 (n,) lengths)."""
    v = np.asarray(v).astype(np.uint64)
    out = np.empty((v.size, 10), dtype=np.uint8)
    n = np.ones(v.size, dtype=np.int64)
    for i in range(10):
        rest = v >> np.uint64(7 * i + 7)
        more = rest != 0
        out[:, i] = ((v >> np.uint64(7 * i)) & np.uint64(0x7F)).astype(np.uint8) | (more.astype(np.uint8) << 7)
        n += more
    return out, n


def _const(data: bytes, n: int, present: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The same bytes in each of n rows (length 0 where ``present`` is False), as :func:`_ragged` takes."""
    rows = np.broadcast_to(np.frombuffer(data, dtype=np.uint8), (n, len(data)))
    size = np.full(n, len(data), dtype=np.int64)
    return rows, size if present is None else np.where(present, size, 0)


def _ragged(pieces: list[tuple[np.ndarray, np.ndarray]]) -> tuple[bytes, list[int]]:
    """Per row the concatenation of the pieces' first ``length`` bytes, all rows in one buffer.

    pieces: (uint8 (n, w), int64 (n,) lengths <= w) each. Returns (the buffer, the n + 1 row
    offsets into it)."""
    rows = np.hstack([r for r, _size in pieces])
    keep = np.hstack([np.arange(r.shape[1])[None, :] < size[:, None] for r, size in pieces])
    offs = np.zeros(rows.shape[0] + 1, dtype=np.int64)
    np.cumsum(keep.sum(axis=1), out=offs[1:])
    return rows[keep].tobytes(), offs.tolist()


class _EntityBytes:
    """The constant pieces of one skeleton's entities (its name and colour)."""

    def __init__(self, name: str, color: Sequence[int]) -> None:
        from foxglove_schemas_protobuf.Color_pb2 import Color
        from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
        from foxglove_schemas_protobuf.Point3_pb2 import Point3
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
        from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive

        from kinlog.io.wire import WT_LEN, tag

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
        self.lines_tag = tag(SceneEntity.LINES_FIELD_NUMBER, WT_LEN)
        # the head after its timestamp (field 1): frame_id, id, lifetime (frame_locked false is not written)
        ent = SceneEntity(id=self.name, frame_id=WORLD, frame_locked=False)
        ent.lifetime.FromNanoseconds(LIFETIME_NS)
        self.head_rest = ent.SerializeToString(deterministic=True)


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


def _prefixes(enc: _EntityBytes, t: np.ndarray, body: np.ndarray, n_points: np.ndarray,
              ) -> tuple[tuple[bytes, list[int]], tuple[bytes, list[int]]]:
    """The variable bytes of m entities: before the spheres (the SceneUpdate entry's tag and
    length, the head) and between the spheres and the line points (the lines field's tag and
    length, the line's head; nothing without points). t: int64 (m,) >= 0 times; body: sphere
    plus point bytes of each; n_points: line points of each. Returns both as :func:`_ragged`."""
    m = t.size
    sec, nsec = np.divmod(t, 1_000_000_000)
    (vs, ls), (vn, ln) = _varints(sec), _varints(nsec)
    ls = np.where(sec != 0, ls, 0)  # protobuf omits a zero field
    ln = np.where(nsec != 0, ln, 0)
    ts_len = (ls > 0) + ls + (ln > 0) + ln
    vts, lts = _varints(ts_len)
    lines = n_points > 0
    line_len = len(enc.line_head) + n_points * enc.point[0].size + len(enc.line_tail)
    vll, lll = _varints(line_len)
    lines_len = np.where(lines, len(enc.lines_tag) + lll + line_len, 0)
    entity_len = 1 + lts + ts_len + len(enc.head_rest) + body - n_points * enc.point[0].size + lines_len
    ve, le = _varints(entity_len)
    before = _ragged([_const(bytes([_ENTRY_TAG]), m), (ve, le), _const(b"\x0a", m), (vts, lts),
                      _const(b"\x08", m, sec != 0), (vs, ls), _const(b"\x10", m, nsec != 0), (vn, ln),
                      _const(enc.head_rest, m)])
    between = _ragged([_const(enc.lines_tag, m, lines), (vll, np.where(lines, lll, 0)),
                       _const(enc.line_head, m, lines)])
    return before, between


class _Entities(NamedTuple):
    """One skeleton's entries of SceneUpdates (the entities field's tag and length, then the
    serialized SceneEntity), m frames with a valid joint: entry k is the concatenation of
    ``before[b_off[k]:b_off[k + 1]]``, ``spheres[s_off[k]:s_off[k + 1]]``, ``between[...]``
    (``m_off``), ``points[...]`` (``p_off``) and ``tails[k]``, or ``protobuf[k]`` when that
    frame was built with protobuf."""

    t: np.ndarray  # int64 (m,) frame times
    before: memoryview
    b_off: list[int]
    spheres: memoryview
    s_off: list[int]
    between: memoryview
    m_off: list[int]
    points: memoryview
    p_off: list[int]
    tails: list[bytes]
    protobuf: dict[int, bytes]

    def pieces(self, k: int) -> tuple[Any, ...]:
        """The pieces whose concatenation is entry k."""
        whole = self.protobuf.get(k)
        if whole is not None:
            return (whole,)
        return (self.before[self.b_off[k]:self.b_off[k + 1]], self.spheres[self.s_off[k]:self.s_off[k + 1]],
                self.between[self.m_off[k]:self.m_off[k + 1]], self.points[self.p_off[k]:self.p_off[k + 1]],
                self.tails[k])


def _skeleton_entities(sk: SceneSkeleton, bones: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> _Entities:
    """Every frame of ``sk`` with a valid joint as an entry of a SceneUpdate."""
    enc = _EntityBytes(sk.name, sk.color)
    world = np.asarray(sk.positions, dtype=np.float64) @ rot.T + trans
    valid = np.asarray(sk.valid, dtype=bool) & np.isfinite(world).all(axis=2)
    keep = np.flatnonzero(valid.any(axis=1))
    ok = valid[:, bones[:, 0]] & valid[:, bones[:, 1]]  # (n, n_bones)
    fk, bi = np.nonzero(ok)
    s_end = np.cumsum(valid.sum(axis=1))[keep] * enc.sphere[0].size
    n_points = 2 * ok.sum(axis=1)
    p_end = np.cumsum(n_points)[keep] * enc.point[0].size
    n_points = n_points[keep]
    t = np.asarray(sk.t_ns, dtype=np.int64)[keep]
    body = np.diff(s_end, prepend=0) + np.diff(p_end, prepend=0)
    (b_buf, b_off), (m_buf, m_off) = _prefixes(enc, np.maximum(t, 0), body, n_points)
    protobuf = {}
    for k in np.flatnonzero(((world == 0.0) & valid[..., None]).any(axis=(1, 2))[keep] | (t < 0)).tolist():
        f = int(keep[k])
        data = _entity_pb(sk, enc.color, int(t[k]), world[f], valid[f], bones).SerializeToString(deterministic=True)
        protobuf[k] = _len_field(2, data)
    tail = (b"", enc.line_tail)
    # the joints in row-major order, as boolean and fancy indexing give them (np.take: faster)
    flat = world.reshape(-1, 3)
    spheres = _fill(enc.sphere, np.take(flat, np.flatnonzero(valid), axis=0)).data
    points = _fill(enc.point, np.take(flat, (fk[:, None] * world.shape[1] + bones[bi]).ravel(), axis=0)).data
    return _Entities(t, memoryview(b_buf), b_off, spheres, [0, *s_end.tolist()], memoryview(m_buf), m_off, points,
                     [0, *p_end.tolist()], [tail[int(h)] for h in (n_points > 0).tolist()], protobuf)


def scene_bytes(skeletons: Sequence[SceneSkeleton], bones: np.ndarray, level: Level) -> list[tuple[int, bytes]]:
    """``scene_updates`` serialized (deterministic protobuf bytes of each SceneUpdate), built
    for whole series: (log time ns, bytes) per distinct frame time, time-ordered.

    bones: int (n_bones, 2) joint index pairs.
    """
    rot, trans = _to_world(level)
    bones = np.asarray(bones, dtype=np.intp).reshape(-1, 2)
    ents = [_skeleton_entities(sk, bones, rot, trans) for sk in skeletons]
    if not any(e.t.size for e in ents):
        return []
    t_all = np.concatenate([e.t for e in ents])
    owner = np.concatenate([np.full(e.t.size, i) for i, e in enumerate(ents)])
    local = np.concatenate([np.arange(e.t.size) for e in ents])
    order = np.argsort(t_all, kind="stable")  # by time; at one time in skeleton order, as scene_updates
    t_sorted = t_all[order]
    cut = np.flatnonzero(np.diff(t_sorted)) + 1
    bounds = [0, *cut.tolist(), t_sorted.size]
    who, at = owner[order].tolist(), local[order].tolist()
    # one SceneUpdate at a time: its pieces (memoryview slices) are freed as soon as it is joined
    return [(t, b"".join(chain.from_iterable([ents[who[j]].pieces(at[j]) for j in range(a, b)])))
            for t, a, b in zip(t_sorted[bounds[:-1]].tolist(), bounds[:-1], bounds[1:], strict=True)]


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
