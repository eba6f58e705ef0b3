"""Conversion between kinlog's numpy types and the protobuf messages of schemas/kinlog.proto.

Bulk helpers: ``encode_*`` turn a whole series into a list of (log_time_ns, message);
``decode_*`` turn a list of decoded messages into one set of arrays. The per-message loops
live here so that no stage loops over messages.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from google.protobuf.message import Message

from kinlog.errors import SchemaError
from kinlog.io import wire
from kinlog.joints import JointSet, joint_set
from kinlog.schemas import kinlog_pb2 as pb
from kinlog.types import (
    Calibration,
    FusionWeights,
    RawBodies,
    Reference,
    RigidTransform,
    SensorInfo,
    Skeletons,
    Truth,
)

# topic -> expected schema (message full name); the prefix decides.
SCHEMA_BY_KIND = {
    "body": "kinlog.BodyFrame",
    "info": "kinlog.SensorInfo",
    "clean": "kinlog.CleanBody",
    "aligned": "kinlog.CleanBody",
    "calibration": "kinlog.Calibration",
    "fused": "kinlog.FusedBody",
    "weights": "kinlog.FusionWeights",
    "truth_body": "kinlog.TruthBody",
    "truth_faults": "kinlog.TruthFaults",
    "truth_sensor": "kinlog.TruthSensor",
    "reference_body": "kinlog.ReferenceBody",
    "reference_info": "kinlog.ReferenceInfo",
}


PB_BY_KIND: dict[str, type[Message]] = {
    "body": pb.BodyFrame, "info": pb.SensorInfo, "clean": pb.CleanBody, "aligned": pb.CleanBody,
    "calibration": pb.Calibration, "fused": pb.FusedBody, "weights": pb.FusionWeights,
    "truth_body": pb.TruthBody, "truth_faults": pb.TruthFaults, "truth_sensor": pb.TruthSensor,
    "reference_body": pb.ReferenceBody, "reference_info": pb.ReferenceInfo,
}


def raw_topic(sensor: str) -> str:
    return f"/kinect/{sensor}/body"


def info_topic(sensor: str) -> str:
    return f"/kinect/{sensor}/info"


def stage_topic(prefix: str, sensor: str) -> str:
    """``/clean/<sensor>/body`` or ``/aligned/<sensor>/body``."""
    return f"/{prefix}/{sensor}/body"


def calibration_topic(sensor: str) -> str:
    return f"/calibration/{sensor}"


FUSED_TOPIC = "/fused/body"
WEIGHTS_TOPIC = "/fused/weights"
TRUTH_BODY_TOPIC = "/truth/body"
REFERENCE_TOPIC = "/reference/body"
REFERENCE_INFO_TOPIC = "/reference/info"


def truth_faults_topic(sensor: str) -> str:
    return f"/truth/{sensor}/faults"


def truth_sensor_topic(sensor: str) -> str:
    return f"/truth/{sensor}/pose"


def topic_kind(topic: str) -> tuple[str, str]:
    """(kind, sensor) of a kinlog topic; kind is a key of SCHEMA_BY_KIND or "" if unknown."""
    parts = topic.strip("/").split("/")
    if len(parts) == 3 and parts[0] == "kinect" and parts[2] in ("body", "info"):
        return parts[2], parts[1]
    if len(parts) == 3 and parts[0] in ("clean", "aligned") and parts[2] == "body":
        return parts[0], parts[1]
    if len(parts) == 2 and parts[0] == "calibration":
        return "calibration", parts[1]
    if topic == FUSED_TOPIC:
        return "fused", ""
    if topic == WEIGHTS_TOPIC:
        return "weights", ""
    if topic == TRUTH_BODY_TOPIC:
        return "truth_body", ""
    if topic == REFERENCE_TOPIC:
        return "reference_body", ""
    if topic == REFERENCE_INFO_TOPIC:
        return "reference_info", ""
    if len(parts) == 3 and parts[0] == "truth" and parts[2] == "faults":
        return "truth_faults", parts[1]
    if len(parts) == 3 and parts[0] == "truth" and parts[2] == "pose":
        return "truth_sensor", parts[1]
    return "", ""


def _joint_set(name: str, source: str) -> JointSet:
    """``joint_set(name)``; the SchemaError for an unknown name (a corrupt first message) names ``source``."""
    try:
        return joint_set(name)
    except SchemaError as err:
        if not source:
            raise
        raise SchemaError(f"{source}: {err}") from None


# --- transforms ---------------------------------------------------------------


def transform_to_pb(t: RigidTransform) -> pb.Transform:
    from scipy.spatial.transform import Rotation  # here, not at import: scipy costs the CLI 0.3 s

    q = Rotation.from_matrix(t.rotation).as_quat()  # x, y, z, w
    return pb.Transform(
        tx=float(t.translation[0]), ty=float(t.translation[1]), tz=float(t.translation[2]),
        qx=float(q[0]), qy=float(q[1]), qz=float(q[2]), qw=float(q[3]),
    )


def transform_from_pb(m: pb.Transform) -> RigidTransform:
    q = np.array([m.qx, m.qy, m.qz, m.qw])
    if not np.any(q):
        q = np.array([0.0, 0.0, 0.0, 1.0])
    from scipy.spatial.transform import Rotation

    return RigidTransform(Rotation.from_quat(q).as_matrix(), np.array([m.tx, m.ty, m.tz]))


# --- raw ----------------------------------------------------------------------


def _raw_layout(sensor: str, js_name: str, nj: int, bodies: int) -> wire.Layout:
    body = [*wire.fixed64_field(1, "bid"), *wire.doubles_field(2, "pos", 3 * nj), *wire.bytes_field(3, "st", nj)]
    segs = [*wire.string_field(1, sensor), *wire.fixed64_field(2, "dev"), *wire.fixed64_field(3, "host"),
            *wire.string_field(4, js_name)]
    for k in range(bodies):
        segs += wire.message_field(5, [wire.Seg(f"{x.name}{k}", x.dtype, x.count, x.const) for x in body])
    return wire.Layout(segs)


def encode_raw(raw: RawBodies) -> list[tuple[int, bytes]]:
    """One serialized BodyFrame per frame (log time = host time), built for the whole series."""
    nj = len(raw.joint_set)
    n = raw.n_frames
    data: list[bytes] = [b""] * n
    for b in np.unique(raw.body_count) if n else []:
        rows = np.flatnonzero(raw.body_count == b)
        lay = _raw_layout(raw.sensor, raw.joint_set.name, nj, int(b))
        vals: dict[str, np.ndarray] = {"dev": raw.device_t_ns[rows], "host": raw.t_ns[rows]}
        for k in range(int(b)):
            vals[f"bid{k}"] = raw.body_id[rows, k]
            vals[f"pos{k}"] = raw.positions[rows, k].reshape(len(rows), 3 * nj)
            vals[f"st{k}"] = raw.state[rows, k]
        for r, m in zip(rows.tolist(), lay.encode(len(rows), **vals), strict=True):
            data[r] = m
    return list(zip(raw.t_ns.tolist(), data, strict=True))


def decode_raw(sensor: str, datas: Sequence[bytes], source: str = "") -> RawBodies:
    """Assemble serialized BodyFrame messages (in log order) into padded RawBodies arrays."""
    n = len(datas)
    if n:
        first = pb.BodyFrame.FromString(datas[0])
        js = _joint_set(first.joint_set, source)
        nj = len(js)
        head = _raw_layout(first.sensor, js.name, nj, 0).size
        per = _raw_layout(first.sensor, js.name, nj, 1).size - head
        sizes = np.fromiter((len(d) for d in datas), dtype=np.int64, count=n)
        counts = (sizes - head) // per
        if ((sizes - head) % per == 0).all() and (counts >= 0).all():
            mb = int(counts.max())
            out = _empty_raw(sensor, n, mb, js)
            ok = True
            for b in np.unique(counts):
                rows = np.flatnonzero(counts == b)
                rec = _raw_layout(first.sensor, js.name, nj, int(b)).decode([datas[i] for i in rows.tolist()])
                if rec is None:
                    ok = False
                    break
                out.t_ns[rows] = rec["host"].astype(np.int64)
                out.device_t_ns[rows] = rec["dev"].astype(np.int64)
                out.body_count[rows] = b
                for k in range(int(b)):
                    out.body_id[rows, k] = rec[f"bid{k}"]
                    out.positions[rows, k] = rec[f"pos{k}"].reshape(len(rows), nj, 3)
                    out.state[rows, k] = rec[f"st{k}"]
            if ok:
                return out
    return _decode_raw_pb(sensor, [pb.BodyFrame.FromString(d) for d in datas], source)


def _empty_raw(sensor: str, n: int, mb: int, js: JointSet) -> RawBodies:
    nj = len(js)
    return RawBodies(sensor, np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int16),
                     np.zeros((n, mb), np.uint64), np.full((n, mb, nj, 3), np.nan),
                     np.zeros((n, mb, nj), np.uint8), js)


def _decode_raw_pb(sensor: str, msgs: Sequence[pb.BodyFrame], source: str = "") -> RawBodies:
    """The general path: messages from any protobuf writer (zero fields may be omitted)."""
    n = len(msgs)
    js = joint_set(msgs[0].joint_set) if n else joint_set("kinect_v2")
    nj = len(js)
    counts = np.fromiter((len(m.bodies) for m in msgs), dtype=np.int16, count=n)
    mb = int(counts.max()) if n else 0
    out = _empty_raw(sensor, n, mb, js)
    out.t_ns[:] = np.fromiter((m.host_time_ns for m in msgs), dtype=np.int64, count=n)
    out.device_t_ns[:] = np.fromiter((m.device_time_ns for m in msgs), dtype=np.int64, count=n)
    out.body_count[:] = counts
    flat = out.positions.reshape(n, mb, nj * 3)
    for f, m in enumerate(msgs):
        if m.joint_set != js.name:
            msg = f"{source}: {raw_topic(sensor)} switches joint set from {js.name} to {m.joint_set}"
            raise SchemaError(msg)
        for b, body in enumerate(m.bodies):
            p = body.position
            if len(p) != nj * 3 or len(body.tracking_state) != nj:
                msg = (f"{source}: {raw_topic(sensor)} frame {f} body {b} has {len(p)} coordinates and "
                       f"{len(body.tracking_state)} states, expected {nj * 3} and {nj} for {js.name}")
                raise SchemaError(msg)
            flat[f, b] = p
            out.state[f, b] = np.frombuffer(body.tracking_state, dtype=np.uint8)
            out.body_id[f, b] = body.body_id
    return out


def encode_info(info: SensorInfo, log_time: int) -> tuple[int, pb.SensorInfo]:
    m = pb.SensorInfo(
        sensor=info.sensor, model=info.model, serial=info.serial,
        nominal_rate_hz=info.nominal_rate_hz, joint_set=info.joint_set.name,
        joint_names=list(info.joint_set.joints), has_known_pose=info.known_pose is not None,
        source=info.source,
    )
    if info.known_pose is not None:
        m.known_pose.CopyFrom(transform_to_pb(info.known_pose))
    return log_time, m


def decode_info(m: pb.SensorInfo) -> SensorInfo:
    return SensorInfo(
        sensor=m.sensor, model=m.model, serial=m.serial, nominal_rate_hz=m.nominal_rate_hz,
        joint_set=joint_set(m.joint_set),
        known_pose=transform_from_pb(m.known_pose) if m.has_known_pose else None,
        source=m.source,
    )


# --- clean / aligned ------------------------------------------------------------


def _skel_layout(sensor: str, frame: str, js_name: str, nj: int) -> wire.Layout:
    return wire.Layout([
        *wire.string_field(1, sensor), *wire.fixed64_field(2, "t"), *wire.fixed64_field(3, "bid"),
        *wire.string_field(4, frame), *wire.string_field(5, js_name), *wire.doubles_field(6, "pos", 3 * nj),
        *wire.bytes_field(7, "valid", nj), *wire.bytes_field(8, "reason", nj), *wire.bytes_field(9, "state", nj),
        *wire.fixed32_field(10, "corr"),
    ])


def encode_skeletons(sk: Skeletons) -> list[tuple[int, bytes]]:
    n, nj = sk.n_frames, sk.n_joints
    lay = _skel_layout(sk.sensor, sk.frame, sk.joint_set.name, nj)
    data = lay.encode(n, t=sk.t_ns, bid=sk.body_id, pos=sk.positions.reshape(n, nj * 3),
                      valid=sk.valid.astype(np.uint8), reason=sk.reason, state=sk.state, corr=sk.correction)
    return list(zip(sk.t_ns.tolist(), data, strict=True))


def decode_skeletons(sensor: str, datas: Sequence[bytes], source: str = "") -> Skeletons:
    n = len(datas)
    if n:
        first = pb.CleanBody.FromString(datas[0])
        js = _joint_set(first.joint_set, source)
        nj = len(js)
        rec = _skel_layout(first.sensor, first.frame_id, js.name, nj).decode(datas)
        if rec is not None:
            return Skeletons(
                sensor=sensor, t_ns=rec["t"].astype(np.int64), positions=rec["pos"].reshape(n, nj, 3).copy(),
                valid=rec["valid"].astype(bool), reason=rec["reason"].copy(), state=rec["state"].copy(),
                correction=rec["corr"].astype(np.uint8), body_id=rec["bid"].copy(), frame=first.frame_id,
                joint_set=js,
            )
    return _decode_skeletons_pb(sensor, [pb.CleanBody.FromString(d) for d in datas], source)


def _decode_skeletons_pb(sensor: str, msgs: Sequence[pb.CleanBody], source: str = "") -> Skeletons:
    n = len(msgs)
    js: JointSet = joint_set(msgs[0].joint_set) if n else joint_set("kinect_v2")
    nj = len(js)
    frame = msgs[0].frame_id if n else sensor
    pos = np.empty((n, nj * 3))
    for f, m in enumerate(msgs):
        if len(m.position) != nj * 3:
            msg = f"{source}: {sensor} frame {f} has {len(m.position)} coordinates, expected {nj * 3}"
            raise SchemaError(msg)
        pos[f] = m.position
    def _bytes(field: str) -> np.ndarray:
        buf = b"".join(getattr(m, field) for m in msgs)
        if len(buf) != n * nj:
            msg = f"{source}: {sensor} field {field} has {len(buf)} bytes, expected {n * nj}"
            raise SchemaError(msg)
        return np.frombuffer(buf, dtype=np.uint8).reshape(n, nj).copy()
    return Skeletons(
        sensor=sensor,
        t_ns=np.fromiter((m.time_ns for m in msgs), dtype=np.int64, count=n),
        positions=pos.reshape(n, nj, 3),
        valid=_bytes("valid").astype(bool),
        reason=_bytes("reason"),
        state=_bytes("tracking_state"),
        correction=np.fromiter((m.correction for m in msgs), dtype=np.uint8, count=n),
        body_id=np.fromiter((m.body_id for m in msgs), dtype=np.uint64, count=n),
        frame=frame,
        joint_set=js,
    )


# --- calibration -----------------------------------------------------------------


def encode_calibration(c: Calibration, log_time: int) -> tuple[int, pb.Calibration]:
    m = pb.Calibration(
        sensor=c.sensor, reference=c.reference, transform=transform_to_pb(c.transform),
        rms_residual_m=np.asarray(c.rms_residual_m, dtype=float), method=c.method,
        clock_offset_ns=int(c.clock_offset_ns), clock_drift=float(c.clock_drift),
        clock_offset_std_ns=float(c.clock_offset_std_ns), mirrored=bool(c.mirrored),
        n_pairs=int(c.n_pairs),
    )
    for k, v in c.extra.items():
        m.extra[k] = float(v)
    return log_time, m


def decode_calibration(m: pb.Calibration) -> Calibration:
    return Calibration(
        sensor=m.sensor, reference=m.reference, transform=transform_from_pb(m.transform),
        rms_residual_m=np.array(m.rms_residual_m, dtype=float), method=m.method,
        clock_offset_ns=int(m.clock_offset_ns), clock_drift=float(m.clock_drift),
        clock_offset_std_ns=float(m.clock_offset_std_ns), mirrored=bool(m.mirrored),
        n_pairs=int(m.n_pairs), extra=dict(m.extra),
    )


# --- fused ---------------------------------------------------------------------------


def _fused_layout(frame: str, js_name: str, method: str, nj: int) -> wire.Layout:
    return wire.Layout([
        *wire.fixed64_field(1, "t"), *wire.string_field(2, frame), *wire.string_field(3, js_name),
        *wire.string_field(4, method), *wire.doubles_field(5, "pos", 3 * nj), *wire.bytes_field(6, "valid", nj),
        *wire.bytes_field(7, "ns", nj),
    ])


def encode_fused(sk: Skeletons, method: str, n_sensors: np.ndarray) -> list[tuple[int, bytes]]:
    """``n_sensors``: uint8 (n_frames, n_joints), sensors that contributed per joint."""
    n, nj = sk.n_frames, sk.n_joints
    lay = _fused_layout(sk.frame, sk.joint_set.name, method, nj)
    data = lay.encode(n, t=sk.t_ns, pos=sk.positions.reshape(n, nj * 3), valid=sk.valid.astype(np.uint8),
                      ns=np.asarray(n_sensors, dtype=np.uint8))
    return list(zip(sk.t_ns.tolist(), data, strict=True))


def decode_fused(datas: Sequence[bytes], source: str = "") -> tuple[Skeletons, str, np.ndarray]:
    """(fused series, method, n_sensors uint8 (n_frames, n_joints))."""
    n = len(datas)
    first = pb.FusedBody.FromString(datas[0]) if n else pb.FusedBody(joint_set="kinect_v2")
    js = _joint_set(first.joint_set, source)
    nj = len(js)
    rec = _fused_layout(first.frame_id, js.name, first.method, nj).decode(datas)
    if rec is not None:
        t, pos = rec["t"].astype(np.int64), rec["pos"].reshape(n, nj, 3).copy()
        valid, ns = rec["valid"].astype(bool), rec["ns"].copy()
    else:
        msgs = [pb.FusedBody.FromString(d) for d in datas]
        flat = np.empty((n, nj * 3))
        for f, m in enumerate(msgs):
            flat[f] = m.position
        pos = flat.reshape(n, nj, 3)
        t = np.fromiter((m.time_ns for m in msgs), dtype=np.int64, count=n)
        valid = np.frombuffer(b"".join(m.valid for m in msgs), dtype=np.uint8).reshape(n, nj).astype(bool)
        ns = np.frombuffer(b"".join(m.n_sensors for m in msgs), dtype=np.uint8).reshape(n, nj).copy()
    sk = Skeletons(
        sensor="fused", t_ns=t, positions=pos, valid=valid,
        reason=np.where(valid, 0, 1).astype(np.uint8),
        state=np.where(valid, 2, 0).astype(np.uint8),
        correction=np.zeros(n, dtype=np.uint8), body_id=np.zeros(n, dtype=np.uint64),
        frame=first.frame_id, joint_set=js,
    )
    return sk, first.method, ns


def _weights_layout(sensors: Sequence[str], nj: int) -> wire.Layout:
    segs = [*wire.fixed64_field(1, "t")]
    for s in sensors:
        segs += wire.string_field(2, s)
    k = len(sensors) * nj
    return wire.Layout([*segs, *wire.doubles_field(3, "w", k), *wire.doubles_field(4, "v", k)])


def encode_weights(w: FusionWeights) -> list[tuple[int, bytes]]:
    n = w.t_ns.shape[0]
    nj = w.weights.shape[2] if w.weights.ndim == 3 else 0
    lay = _weights_layout(w.sensors, nj)
    data = lay.encode(n, t=w.t_ns, w=w.weights.reshape(n, -1), v=w.variances.reshape(n, -1))
    return list(zip(w.t_ns.tolist(), data, strict=True))


def decode_weights(datas: Sequence[bytes]) -> FusionWeights:
    """The weights of the messages; no message (a time window with none) is an empty series
    (0 frames, 0 sensors, 0 joints)."""
    n = len(datas)
    if n == 0:
        z = np.zeros((0, 0, 0))
        return FusionWeights(sensors=(), t_ns=np.zeros(0, dtype=np.int64), weights=z, variances=z.copy())
    first = pb.FusionWeights.FromString(datas[0])
    sensors = tuple(first.sensors)
    ns = len(sensors)
    nj = len(first.weight) // ns if ns else 0
    rec = _weights_layout(sensors, nj).decode(datas)
    if rec is not None:
        t, wf, vf = rec["t"].astype(np.int64), rec["w"].copy(), rec["v"].copy()
    else:
        msgs = [pb.FusionWeights.FromString(d) for d in datas]
        wf = np.empty((n, ns * nj))
        vf = np.empty_like(wf)
        for f, m in enumerate(msgs):
            wf[f] = m.weight
            vf[f] = m.variance
        t = np.fromiter((m.time_ns for m in msgs), dtype=np.int64, count=n)
    return FusionWeights(sensors=sensors, t_ns=t, weights=wf.reshape(n, ns, nj), variances=vf.reshape(n, ns, nj))


# --- truth ---------------------------------------------------------------------------


def _truth_body_layout(js_name: str, nj: int) -> wire.Layout:
    return wire.Layout([*wire.fixed64_field(1, "t"), *wire.string_field(2, js_name),
                        *wire.doubles_field(3, "pos", 3 * nj)])


def _truth_faults_layout(sensor: str, nj: int) -> wire.Layout:
    return wire.Layout([
        *wire.string_field(1, sensor), *wire.fixed64_field(2, "host"), *wire.fixed64_field(3, "true"),
        *wire.bytes_field(4, "jf", nj, "<u2"), *wire.fixed32_field(5, "ff"),
    ])


def encode_truth(truth: Truth) -> dict[str, list[tuple[int, object]]]:
    """topic -> (log time, message or bytes) for every /truth channel."""
    js = truth.joint_set
    nj = len(js)
    n = truth.t_ns.shape[0]
    body = _truth_body_layout(js.name, nj).encode(n, t=truth.t_ns, pos=truth.world.reshape(n, -1))
    out: dict[str, list[tuple[int, object]]] = {TRUTH_BODY_TOPIC: list(zip(truth.t_ns.tolist(), body, strict=True))}
    t0 = int(truth.t_ns[0]) if n else 0
    for s, pose in truth.poses.items():
        out[truth_sensor_topic(s)] = [(t0, pb.TruthSensor(
            sensor=s, pose=transform_to_pb(pose), clock_offset_ns=int(truth.clock_offset_ns[s]),
            clock_drift=float(truth.clock_drift[s])))]
    for s, faults in truth.faults.items():
        host = np.asarray(truth.host_t_ns[s], dtype=np.int64)
        k = host.shape[0]
        data = _truth_faults_layout(s, nj).encode(k, host=host, true=truth.true_t_ns[s], jf=faults,
                                                  ff=truth.frame_faults[s])
        out[truth_faults_topic(s)] = list(zip(host.tolist(), data, strict=True))
    return out


def decode_truth(body: Sequence[bytes], sensors: dict[str, pb.TruthSensor],
                 faults: dict[str, Sequence[bytes]]) -> Truth:
    n = len(body)
    first = pb.TruthBody.FromString(body[0]) if n else pb.TruthBody(joint_set="kinect_v2")
    js = joint_set(first.joint_set)
    nj = len(js)
    rec = _truth_body_layout(js.name, nj).decode(body)
    if rec is not None:
        t, world = rec["t"].astype(np.int64), rec["pos"].reshape(n, nj, 3).copy()
    else:
        msgs = [pb.TruthBody.FromString(d) for d in body]
        flat = np.empty((n, nj * 3))
        for f, m in enumerate(msgs):
            flat[f] = m.position
        t, world = np.fromiter((m.time_ns for m in msgs), dtype=np.int64, count=n), flat.reshape(n, nj, 3)
    jf, ff, tt, ht = {}, {}, {}, {}
    for s, datas in faults.items():
        k = len(datas)
        r = _truth_faults_layout(s, nj).decode(datas)
        if r is not None:
            jf[s], ff[s] = r["jf"].astype(np.uint16), r["ff"].astype(np.uint16)
            tt[s], ht[s] = r["true"].astype(np.int64), r["host"].astype(np.int64)
            continue
        fmsgs = [pb.TruthFaults.FromString(d) for d in datas]
        jf[s] = np.frombuffer(b"".join(m.joint_faults for m in fmsgs), dtype="<u2").reshape(k, nj).astype(np.uint16)
        ff[s] = np.fromiter((m.frame_faults for m in fmsgs), dtype=np.uint16, count=k)
        tt[s] = np.fromiter((m.true_time_ns for m in fmsgs), dtype=np.int64, count=k)
        ht[s] = np.fromiter((m.host_time_ns for m in fmsgs), dtype=np.int64, count=k)
    return Truth(
        t_ns=t, world=world,
        poses={s: transform_from_pb(m.pose) for s, m in sensors.items()},
        clock_offset_ns={s: int(m.clock_offset_ns) for s, m in sensors.items()},
        clock_drift={s: float(m.clock_drift) for s, m in sensors.items()},
        faults=jf, frame_faults=ff, true_t_ns=tt, host_t_ns=ht, joint_set=js,
    )


# --- reference (mocap) -------------------------------------------------------------


def _reference_layout(frame: str, js_name: str, nj: int) -> wire.Layout:
    return wire.Layout([*wire.fixed64_field(1, "t"), *wire.string_field(2, frame), *wire.string_field(3, js_name),
                        *wire.doubles_field(4, "pos", 3 * nj), *wire.bytes_field(5, "valid", nj)])


def encode_reference(ref: Reference) -> dict[str, list[tuple[int, object]]]:
    """topic -> (log time, message or bytes) for ``/reference/info`` and ``/reference/body``."""
    n, nj = ref.n_frames, len(ref.joint_set)
    pos = np.where(ref.valid[..., None], ref.positions, np.nan).reshape(n, 3 * nj)
    body = _reference_layout(ref.frame, ref.joint_set.name, nj).encode(
        n, t=ref.t_ns, pos=pos, valid=ref.valid.astype(np.uint8))
    info = pb.ReferenceInfo(source=ref.source, format=ref.format, rate_hz=float(ref.rate_hz), units=ref.units,
                            joint_set=ref.joint_set.name, joint_names=list(ref.joint_set.joints),
                            mapped_from=list(ref.mapped_from), file_markers=list(ref.file_markers),
                            frame_id=ref.frame)
    for k, v in ref.file_metadata.items():
        info.file_metadata[k] = str(v)
    t0 = int(ref.t_ns[0]) if n else 0
    return {REFERENCE_INFO_TOPIC: [(t0, info)], REFERENCE_TOPIC: list(zip(ref.t_ns.tolist(), body, strict=True))}


def decode_reference(body: Sequence[bytes], info: pb.ReferenceInfo, source: str = "") -> Reference:
    """A Reference from the serialized ``/reference/body`` messages and the decoded info."""
    n = len(body)
    js = _joint_set(info.joint_set, source)
    nj = len(js)
    first = pb.ReferenceBody.FromString(body[0]) if n else pb.ReferenceBody(frame_id=info.frame_id)
    rec = _reference_layout(first.frame_id, js.name, nj).decode(body)
    if rec is not None:
        t, pos, valid = rec["t"].astype(np.int64), rec["pos"].reshape(n, nj, 3).copy(), rec["valid"].astype(bool)
    else:
        msgs = [pb.ReferenceBody.FromString(d) for d in body]
        flat = np.empty((n, nj * 3))
        for f, m in enumerate(msgs):
            if len(m.position) != 3 * nj or len(m.valid) != nj:
                raise SchemaError(f"{source}: /reference/body frame {f} has {len(m.position)} coordinates, "
                                  f"expected {3 * nj} ({js.name})")
            flat[f] = m.position
        t = np.fromiter((m.time_ns for m in msgs), dtype=np.int64, count=n)
        pos = flat.reshape(n, nj, 3)
        valid = np.frombuffer(b"".join(m.valid for m in msgs), dtype=np.uint8).reshape(n, nj).astype(bool)
    pos[~valid] = np.nan
    return Reference(t_ns=t, positions=pos, valid=valid, joint_set=js, frame=first.frame_id or info.frame_id,
                     rate_hz=float(info.rate_hz), units=info.units, source=info.source, format=info.format,
                     mapped_from=tuple(info.mapped_from), file_markers=tuple(info.file_markers),
                     file_metadata=dict(info.file_metadata))
