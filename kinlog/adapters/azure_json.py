"""JSON of the Azure Kinect Body Tracking SDK's offline processor -> RawBodies (one sensor).

The sample ``body-tracking-samples/offline_processor`` (microsoft/Azure-Kinect-Samples) writes::

    {"k4abt_sdk_version": "...", "source_file": "...",
     "joint_names": ["PELVIS", "SPINE_NAVEL", ...],          # 32, k4abt_joint_id_t order
     "bone_list": [["SPINE_CHEST", "SPINE_NAVEL"], ...],
     "frames": [{"timestamp_usec": 33322, "frame_id": 0, "num_bodies": 1,
                 "bodies": [{"body_id": 1,
                             "joint_positions": [[x, y, z], ...],        # 32, millimetres
                             "joint_orientations": [[w, x, y, z], ...]}]}]}

Mapping onto kinlog:

- positions: millimetres -> metres (``/ 1000``), and the Azure depth-camera axes (x right,
  y down, z forward) are turned into kinlog's Kinect camera convention (x left, y up,
  z forward) by a 180 degree rotation about z: ``(x, y, z)_kinlog = (-x, -y, z) / 1000``.
  (Both frames are right-handed; the rotation keeps lengths and handedness.)
- joint order: the file's ``joint_names`` must be the 32 Azure Kinect joints; they are
  re-ordered into kinlog's ``AZURE_KINECT`` set if listed in another order.
- tracking state: the offline processor does not write confidences; then every joint is
  TRACKED. When a body carries ``"confidence_level": [..32..]`` (numbers 0-3 or the names
  NONE/LOW/MEDIUM/HIGH, as some forks write it) it maps: NONE (0) -> NOT_TRACKED,
  LOW (1, "predicted"/occluded joint) -> INFERRED, MEDIUM (2) and HIGH (3) -> TRACKED.
- timestamps: ``timestamp_usec`` is the device timestamp (``k4abt_frame_get_device_timestamp_usec``);
  the file has no host clock, so the host timestamp is the device timestamp too.
- ``joint_orientations`` are dropped (kinlog stores positions only).
"""

from __future__ import annotations

import bisect
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.adapters._common import (
    BadFrames,
    format_error,
    pack_frames,
    read_source_text,
)
from kinlog.joints import AZURE_KINECT
from kinlog.types import RawBodies, SensorInfo, TrackingState

CONFIDENCE_TO_STATE: dict[str, int] = {
    "NONE": TrackingState.NOT_TRACKED,
    "LOW": TrackingState.INFERRED,
    "MEDIUM": TrackingState.TRACKED,
    "HIGH": TrackingState.TRACKED,
}
_CONF_BY_NUMBER = ("NONE", "LOW", "MEDIUM", "HIGH")
# spellings seen in the wild for the same joint
_ALIASES = {"SPINE_NAVAL": "SPINE_NAVEL"}
# Azure depth camera (x right, y down, z forward) -> kinlog camera convention (x left, y up)
AXES = np.array([-1.0, -1.0, 1.0])


@dataclass(frozen=True, eq=False)
class AzureFile:
    """One parsed offline-processor JSON file: its RawBodies, bad frames and SDK version."""

    raw: RawBodies
    info: SensorInfo
    bad: BadFrames
    sdk_version: str


class _LineIndex:
    """Line numbers of character offsets (1-based), for messages about a frame."""

    def __init__(self, text: str) -> None:
        self._starts = [0] + [m.end() for m in re.finditer("\n", text)]
        self._frames = [m.start() for m in re.finditer(r'"timestamp_usec"', text)]

    def line(self, offset: int) -> int:
        return bisect.bisect_right(self._starts, offset)

    def frame_line(self, k: int) -> int:
        """Line of the k-th frame's ``timestamp_usec`` key (0 when unknown)."""
        return self.line(self._frames[k]) if k < len(self._frames) else 0


def _salvage_frames(text: str) -> tuple[list[Any], int]:
    """Complete frame objects at the start of a truncated file's ``"frames"`` array, and the
    character offset where the first incomplete one starts."""
    m = re.search(r'"frames"\s*:\s*\[', text)
    if m is None:
        return [], 0
    dec = json.JSONDecoder()
    i, out = m.end(), list[Any]()
    while True:
        while i < len(text) and text[i] in " \t\r\n,":
            i += 1
        if i >= len(text) or text[i] == "]":
            return out, i
        try:
            obj, i = dec.raw_decode(text, i)
        except json.JSONDecodeError:
            return out, i
        out.append(obj)


def _state(conf: Any, nj: int) -> np.ndarray:
    if conf is None:
        return np.full(nj, TrackingState.TRACKED, dtype=np.uint8)
    if not isinstance(conf, list) or len(conf) != nj:
        raise ValueError(f"confidence_level must be a list of {nj} levels")
    out = np.empty(nj, dtype=np.uint8)
    for j, c in enumerate(conf):
        name = _CONF_BY_NUMBER[c] if isinstance(c, int) and 0 <= c < 4 else str(c).upper().removeprefix(
            "K4ABT_JOINT_CONFIDENCE_")
        if name not in CONFIDENCE_TO_STATE:
            raise ValueError(f"unknown confidence level {c!r} (NONE, LOW, MEDIUM, HIGH or 0-3)")
        out[j] = CONFIDENCE_TO_STATE[name]
    return out


def _body(b: Any, order: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    if not isinstance(b, dict):
        raise ValueError("a body is not a JSON object")
    if "body_id" not in b or "joint_positions" not in b:
        raise ValueError("a body lacks body_id or joint_positions")
    bid = b["body_id"]
    if not isinstance(bid, int) or isinstance(bid, bool) or bid < 0:
        raise ValueError(f"body_id {bid!r} is not a non-negative integer")
    jp = b["joint_positions"]
    nj = len(order)
    if not isinstance(jp, list) or len(jp) != nj:
        raise ValueError(f"joint_positions has {len(jp) if isinstance(jp, list) else 'no'} joints, expected {nj}")
    for j, row in enumerate(jp):
        if not isinstance(row, list) or len(row) != 3:
            raise ValueError(f"joint_positions[{j}] is not an [x, y, z] triple")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row):
            raise ValueError(f"joint_positions[{j}] holds a non-numeric value {row!r}")
    p = np.array(jp, dtype=np.float64)
    if not np.isfinite(p).all():
        raise ValueError("joint_positions holds a non-finite value")
    st = _state(b.get("confidence_level"), nj)
    pos = np.empty((nj, 3))
    state = np.empty(nj, dtype=np.uint8)
    pos[order] = p * AXES / 1000.0
    state[order] = st
    return bid, pos, state


def _order(names: Any, src: str) -> np.ndarray:
    """file joint index -> kinlog AZURE_KINECT index."""
    if names is None:
        return np.arange(len(AZURE_KINECT))
    if not isinstance(names, list):
        raise format_error(src, 0, "joint_names is not a list")
    idx = []
    for n in names:
        n = _ALIASES.get(str(n).upper(), str(n).upper())
        if not AZURE_KINECT.has(n):
            raise format_error(src, 0, f"unknown joint name {n!r} in joint_names (joint set azure_kinect)")
        idx.append(AZURE_KINECT.index(n))
    if sorted(idx) != list(range(len(AZURE_KINECT))):
        raise format_error(src, 0, f"joint_names must list the {len(AZURE_KINECT)} Azure Kinect joints once each")
    return np.asarray(idx, dtype=np.intp)


def read_azure_json(path: str | Path, sensor: str = "kinect1", *, skip_bad_frames: bool = False) -> AzureFile:
    """Parse one offline-processor JSON file into one sensor's RawBodies (see module doc).

    Raises:
        InputError: unreadable file.
        FormatError: malformed JSON or content, with file and line; with ``skip_bad_frames``
            bad frames (and the incomplete tail of a truncated file) are left out and counted.
    """
    path = Path(path)
    src = str(path)
    text = read_source_text(path, "utf-8", "JSON text")
    lines = _LineIndex(text)
    bad = BadFrames(src)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        if not skip_bad_frames:
            raise format_error(src, err.lineno, f"invalid JSON ({err.msg}; truncated file?)") from None
        frames, stop = _salvage_frames(text)
        bad.add(len(frames), lines.line(stop), f"invalid JSON from here on ({err.msg}); the rest is left out")
        doc = {"frames": frames}
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise format_error(src, 1, 'expected a JSON object with a "frames" list (Azure Kinect offline processor)')
    order = _order(doc.get("joint_names"), src)
    kept: list[list[tuple[int, np.ndarray, np.ndarray]]] = []
    times: list[int] = []
    for k, fr in enumerate(doc["frames"]):
        try:
            if not isinstance(fr, dict) or "timestamp_usec" not in fr:
                raise ValueError("frame lacks timestamp_usec")
            ts = fr["timestamp_usec"]
            if not isinstance(ts, int) or isinstance(ts, bool) or ts < 0:
                raise ValueError(f"timestamp_usec {ts!r} is not a non-negative integer")
            bodies = fr.get("bodies", [])
            if not isinstance(bodies, list):
                raise ValueError("bodies is not a list")
            if "num_bodies" in fr and fr["num_bodies"] != len(bodies):
                raise ValueError(f"num_bodies is {fr['num_bodies']} but {len(bodies)} bodies follow")
            out = [_body(b, order) for b in bodies]
            if times and ts * 1000 <= times[-1]:
                raise ValueError(f"timestamp_usec {ts} does not increase")
        except ValueError as err:
            line = lines.frame_line(k)
            if not skip_bad_frames:
                raise format_error(src, line, f"frame {k}: {err}") from None
            bad.add(k, line, str(err))
            continue
        kept.append(out)
        times.append(ts * 1000)
    t = np.asarray(times, dtype=np.int64)
    raw = pack_frames(sensor, t, t.copy(), kept, AZURE_KINECT)
    rate = float(1e9 / np.median(np.diff(t))) if t.size > 1 else 30.0
    info = SensorInfo(sensor=sensor, model="azure_kinect", serial="", nominal_rate_hz=round(rate, 3),
                      joint_set=AZURE_KINECT, source=path.name)
    return AzureFile(raw, info, bad, str(doc.get("k4abt_sdk_version", "")))


# Azure joints without a Kinect v2 twin, written from this v2 joint with confidence NONE (the
# importer makes them NOT_TRACKED): a test session from a v2 source carries no invented anatomy
_FILL_FROM_V2 = {"CLAVICLE_LEFT": "SpineShoulder", "CLAVICLE_RIGHT": "SpineShoulder", "NOSE": "Head",
                 "EYE_LEFT": "Head", "EAR_LEFT": "Head", "EYE_RIGHT": "Head", "EAR_RIGHT": "Head"}
_STATE_TO_CONFIDENCE: dict[int, int] = {TrackingState.NOT_TRACKED: 0, TrackingState.INFERRED: 1,
                                        TrackingState.TRACKED: 2}


def azure_json_document(raw: RawBodies, *, timestamps_ns: np.ndarray | None = None,
                        source_file: str = "") -> dict[str, Any]:
    """One sensor's raw bodies as an offline-processor JSON document (the inverse of
    :func:`read_azure_json`), e.g. to test the importer and the clock search on simulated rigs.

    raw: RawBodies in the ``azure_kinect`` or ``kinect_v2`` joint set (v2 joints are written
    as their Azure twins, ``V2_TO_AZURE``; the Azure-only joints repeat a neighbour with
    confidence NONE). timestamps_ns: int64 (n_frames,) to write as ``timestamp_usec`` (rounded
    to microseconds; default ``raw.device_t_ns``, the device clock). Positions are written in
    mm in the Azure depth-camera axes; a missing joint (NaN) is written at the origin with
    confidence NONE; every body carries ``confidence_level`` (TRACKED -> MEDIUM, INFERRED ->
    LOW, NOT_TRACKED -> NONE).
    """
    from kinlog.joints import KINECT_V2, V2_TO_AZURE

    names = AZURE_KINECT.joints
    if raw.joint_set.name == AZURE_KINECT.name:
        src = np.arange(len(names))
    elif raw.joint_set.name == KINECT_V2.name:
        back = {a: v for v, a in V2_TO_AZURE.items()}
        src = np.array([KINECT_V2.index(back.get(n) or _FILL_FROM_V2[n]) for n in names])
    else:
        raise ValueError(f"joint set {raw.joint_set.name}: only azure_kinect or kinect_v2 can be written")
    own = np.array([n in V2_TO_AZURE.values() for n in names]) if raw.joint_set.name == KINECT_V2.name \
        else np.ones(len(names), dtype=bool)
    t = np.asarray(raw.device_t_ns if timestamps_ns is None else timestamps_ns, dtype=np.int64)
    usec = np.rint(t / 1000.0).astype(np.int64)
    frames = []
    for i in range(raw.n_frames):
        bodies = []
        for b in range(int(raw.body_count[i])):
            p = raw.positions[i, b][src] / AXES * 1000.0
            st = raw.state[i, b][src]
            missing = ~np.isfinite(p).all(axis=1) | ~own
            conf = np.where(missing, 0, [_STATE_TO_CONFIDENCE.get(int(x), 0) for x in st])
            p = np.where(missing[:, None], 0.0, p)
            bodies.append({"body_id": int(raw.body_id[i, b]),
                           "joint_positions": [[float(v) for v in row] for row in np.round(p, 4)],
                           "confidence_level": [int(c) for c in conf]})
        frames.append({"timestamp_usec": int(usec[i]), "frame_id": i, "num_bodies": len(bodies), "bodies": bodies})
    return {"k4abt_sdk_version": "kinlog-export", "source_file": source_file, "joint_names": list(names),
            "bone_list": [list(b) for b in AZURE_KINECT.bones], "frames": frames}
