"""kinlog's long CSV format: one row per joint sample, for sources kinlog has no importer for.

Format (UTF-8, comma separated, header required)::

    # joint_set=kinect_v2                      <- optional comment lines, '#' first
    time_ns,sensor,body,joint,x,y,z,state[,device_time_ns]
    0,kinect1,72057594037932889,SpineBase,0.3288345,0.09444381,3.55808,2

- ``time_ns``: int64 host timestamp of the frame, nanoseconds. Rows of one sensor with the
  same ``time_ns`` are one frame; frames are sorted by time.
- ``sensor``: sensor name (``kinect1``...); ``body``: non-negative integer tracking id;
  bodies of a frame keep their order of first appearance.
- ``joint``: a joint name of the declared joint set (``kinlog.joints``: ``kinect_v2`` or
  ``azure_kinect``). The set is the ``joint_set`` argument, else a ``# joint_set=NAME``
  comment, else the set that holds the first joint name.
- ``x, y, z``: metres, in the sensor's frame; all three empty (or ``nan``) = joint missing.
  Joints of a body that have no row are missing too (NaN, NOT_TRACKED).
- ``state``: 0/1/2 or NOT_TRACKED/INFERRED/TRACKED.
- ``device_time_ns`` (optional column): the sensor's own clock; default = ``time_ns``.
- ``frame`` (optional column, written by ``kinlog export``): the coordinate frame of x, y, z
  (the sensor for raw and clean rows, the reference sensor or ``lab`` otherwise). The importer
  does not use it: imported positions are taken as the sensor's own frame.

``kinlog export --format csv --csv-form long`` writes this format without comment lines (a
plain ``pandas.read_csv`` reads it), with the ``frame`` column last.
- A row with empty ``body`` and ``joint`` marks a frame without bodies.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinlog.adapters._common import (
    BadFrames,
    format_error,
    pack_frames,
    read_source_text,
)
from kinlog.errors import SchemaError
from kinlog.joints import JOINT_SETS, JointSet, joint_set
from kinlog.types import RawBodies, SensorInfo, Skeletons, TrackingState

COLUMNS = ("time_ns", "sensor", "body", "joint", "x", "y", "z", "state")
OPTIONAL = ("device_time_ns", "frame")
_STATES = {s.name: int(s) for s in TrackingState} | {str(int(s)): int(s) for s in TrackingState}
_SENSOR = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(frozen=True, eq=False)
class CsvFile:
    """A parsed long CSV: sensor -> RawBodies and SensorInfo, plus bad frames."""

    raws: dict[str, RawBodies]
    infos: dict[str, SensorInfo]
    bad: BadFrames
    joint_set: JointSet


class _Bad(ValueError):
    pass


def _float(v: str, col: str) -> float:
    v = v.strip()
    if v == "":
        return math.nan
    try:
        return float(v)
    except ValueError:
        raise _Bad(f"non-numeric {col} {v!r}") from None


def _int(v: str, col: str, lo: int = -(2**63), hi: int = 2**63 - 1) -> int:
    v = v.strip()
    if not v.lstrip("-").isdigit():
        raise _Bad(f"{col} {v!r} is not an integer")
    n = int(v)
    if not lo <= n <= hi:  # timestamps are int64 ns, body ids uint64
        raise _Bad(f"{col} {v} is out of range [{lo}, {hi}]")
    return n


def read_csv_long(path: str | Path, *, joint_set_name: str | None = None, skip_bad_frames: bool = False) -> CsvFile:
    """Parse a long CSV (see module doc) into RawBodies per sensor.

    Raises:
        InputError: unreadable file.
        FormatError: missing header, unknown column or joint name, non-numeric value,
            duplicate joint sample: ``file:line: ...``. With ``skip_bad_frames`` the frame of a
            bad row is left out and counted (a row whose time or sensor is unreadable is dropped).
        SchemaError: unknown joint set name.
    """
    path = Path(path)
    src = str(path)
    text = read_source_text(path, "utf-8", "CSV text")
    lines = text.splitlines(keepends=True)
    declared, k = _declared_joint_set(lines, joint_set_name)
    reader = csv.reader(io.StringIO("".join(lines[k:])))
    header = _header(reader, src, k)
    bad = BadFrames(src)
    rows = _Rows(joint_set(declared) if declared else None, header)
    bad_keys: set[tuple[str, int]] = set()
    for row in reader:
        line = k + reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        try:
            rows.add(row, line)
        except _Bad as err:
            if not skip_bad_frames:
                raise format_error(src, line, str(err)) from None
            key = rows.key
            if key is None:
                bad.add(-1, line, f"{err}; row dropped")
            elif key not in bad_keys:
                bad_keys.add(key)
                bad.add(-1, line, f"{err}; frame {key[0]} time_ns={key[1]} left out")
    for key in bad_keys:
        rows.frames.pop(key, None)
    if not rows.frames:
        raise format_error(src, 0, "no frames (only a header?)")
    return _assemble(rows.frames, rows.js or joint_set("kinect_v2"), src, bad)


def _declared_joint_set(lines: list[str], joint_set_name: str | None) -> tuple[str | None, int]:
    """(joint set name: ``joint_set_name``, else the first ``# joint_set=NAME`` comment, else
    None; the number of leading comment lines)."""
    declared = joint_set_name
    k = 0
    while k < len(lines) and lines[k].lstrip().startswith("#"):
        m = re.search(r"joint_set\s*=\s*([A-Za-z0-9_]+)", lines[k])
        if m and declared is None:
            declared = m.group(1)
        k += 1
    return declared, k


def _header(reader: Iterator[list[str]], src: str, k: int) -> list[str]:
    """The column names of the header line (line ``k + 1`` of ``src``), stripped.

    Raises FormatError for a missing header, missing or unknown columns.
    """
    try:
        header = next(reader)
    except StopIteration:
        raise format_error(src, k + 1, f"no header line (expected {','.join(COLUMNS)})") from None
    header = [h.strip() for h in header]
    missing = [c for c in COLUMNS if c not in header]
    unknown = [c for c in header if c not in COLUMNS + OPTIONAL]
    if missing or unknown:
        what = (f"missing column(s) {', '.join(missing)}" if missing else "") + (
            ("; " if missing and unknown else "") + f"unknown column(s) {', '.join(unknown)}" if unknown else "")
        raise format_error(src, k + 1, f"bad header ({what}); expected {','.join(COLUMNS)}[,device_time_ns]")
    return header


class _Rows:
    """Rows gathered into frames, one row at a time.

    ``frames``: (sensor, time_ns) -> {"dev": int, "line": int, "bodies": {body_id: {joint:
    ((x, y, z) m, state)}}}; ``js``: the joint set (found from the first joint name when not
    declared); ``key``: the frame of the row last added (None when its sensor or time was
    unreadable), for the caller's bad-frame accounting.
    """

    def __init__(self, js: JointSet | None, header: list[str]) -> None:
        self.js = js
        self.n_fields = len(header)
        self.col = {c: header.index(c) for c in header}
        self.frames: dict[tuple[str, int], dict] = {}
        self.key: tuple[str, int] | None = None

    def add(self, row: list[str], line: int) -> None:
        """Add one non-empty row (line number ``line``). Raises _Bad with what is wrong."""
        col = self.col
        self.key = None
        if max(col["sensor"], col["time_ns"]) >= len(row):
            raise _Bad(f"{len(row)} fields, expected {self.n_fields}")
        sensor = row[col["sensor"]].strip()
        if not _SENSOR.match(sensor):
            raise _Bad(f"sensor name {sensor!r} is empty or has characters other than letters, digits, _.-")
        t = _int(row[col["time_ns"]], "time_ns")
        self.key = (sensor, t)  # from here on a bad row costs its frame
        if len(row) != self.n_fields:
            raise _Bad(f"{len(row)} fields, expected {self.n_fields}")
        dev = _int(row[col["device_time_ns"]], "device_time_ns") if "device_time_ns" in col else t
        fr = self.frames.setdefault(self.key, {"dev": dev, "line": line, "bodies": {}})
        if fr["dev"] != dev:
            raise _Bad(f"device_time_ns {dev} differs from {fr['dev']} earlier in the same frame")
        body, joint = row[col["body"]].strip(), row[col["joint"]].strip()
        if body == "" and joint == "":
            return  # a frame without bodies
        bid = _int(body, "body", 0, 2**64 - 1)
        if bid < 0:
            raise _Bad(f"body {bid} is negative")
        if self.js is None:
            self.js = next((s for s in JOINT_SETS.values() if s.has(joint)), None)
            if self.js is None:
                raise _Bad(f"unknown joint name {joint!r} (not in any joint set: {', '.join(JOINT_SETS)})")
        if not self.js.has(joint):
            raise _Bad(f"unknown joint name {joint!r} for joint set {self.js.name}")
        xyz = (_float(row[col["x"]], "x"), _float(row[col["y"]], "y"), _float(row[col["z"]], "z"))
        if sum(math.isnan(v) for v in xyz) not in (0, 3):
            raise _Bad("x, y, z must be all given or all empty")
        st = row[col["state"]].strip().upper()
        if st not in _STATES:
            raise _Bad(f"state {st!r} is not 0, 1, 2 or NOT_TRACKED/INFERRED/TRACKED")
        joints = fr["bodies"].setdefault(bid, {})
        if joint in joints:
            raise _Bad(f"joint {joint} of body {bid} given twice in frame time_ns={t} of {sensor}")
        joints[joint] = (xyz, _STATES[st])


def _assemble(frames: dict, js: JointSet, src: str, bad: BadFrames) -> CsvFile:
    nj = len(js)
    by_sensor: dict[str, list[int]] = {}
    for s, t in frames:
        by_sensor.setdefault(s, []).append(t)
    raws, infos = {}, {}
    for s in sorted(by_sensor, key=lambda n: [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", n)]):
        ts = sorted(by_sensor[s])
        out = []
        for t in ts:
            bodies = []
            for bid, joints in frames[(s, t)]["bodies"].items():
                p = np.full((nj, 3), np.nan)
                st = np.zeros(nj, dtype=np.uint8)
                for name, (xyz, state) in joints.items():
                    j = js.index(name)
                    p[j] = xyz
                    st[j] = state
                bodies.append((bid, p, st))
            out.append(bodies)
        dev = [frames[(s, t)]["dev"] for t in ts]
        raws[s] = pack_frames(s, np.array(ts, dtype=np.int64), np.array(dev, dtype=np.int64), out, js)
        d = np.diff(np.array(ts, dtype=np.int64))
        rate = float(1e9 / np.median(d.astype(np.float64))) if d.size else 30.0
        infos[s] = SensorInfo(sensor=s, model="unknown", nominal_rate_hz=round(rate, 3), joint_set=js,
                              source=Path(src).name)
    return CsvFile(raws, infos, bad, js)


# --- writing (the export side of the same format) ---------------------------------


def _num(v: float) -> str:
    # repr of a Python float round-trips float64 exactly; NaN is written as an empty field
    return "" if math.isnan(v) else repr(float(v))


def raw_rows(raw: RawBodies) -> Iterable[list[str]]:
    """Rows (with ``device_time_ns``) of every body of every frame; a body-less frame gets one row."""
    names = raw.joint_set.joints
    for f in range(raw.n_frames):
        t, dev = str(int(raw.t_ns[f])), str(int(raw.device_t_ns[f]))
        nb = int(raw.body_count[f])
        if nb == 0:
            yield [t, raw.sensor, "", "", "", "", "", "", dev]
        for b in range(nb):
            bid = str(int(raw.body_id[f, b]))
            for j, name in enumerate(names):
                x, y, z = raw.positions[f, b, j]
                yield [t, raw.sensor, bid, name, _num(x), _num(y), _num(z), str(int(raw.state[f, b, j])), dev]


def skeleton_rows(sk: Skeletons) -> Iterable[list[str]]:
    """Rows of a one-body series (clean/aligned/fused); invalid joints have empty x, y, z."""
    names = sk.joint_set.joints
    for f in range(sk.n_frames):
        t = str(int(sk.t_ns[f]))
        bid = str(int(sk.body_id[f]))
        for j, name in enumerate(names):
            x, y, z = sk.positions[f, j] if sk.valid[f, j] else (math.nan, math.nan, math.nan)
            yield [t, sk.sensor, bid, name, _num(x), _num(y), _num(z), str(int(sk.state[f, j]))]


def write_csv_long(fh: io.TextIOBase, raws: Iterable[RawBodies] = (), skeletons: Iterable[Skeletons] = ()) -> int:
    """Write raw and/or skeleton series in the long format; returns the number of data rows.

    No comment lines; a last ``frame`` column names each row's coordinate frame (a raw
    series' is its sensor's).

    Raises SchemaError when the series have different joint sets.
    """
    raws, skeletons = list(raws), list(skeletons)
    sets = {r.joint_set.name for r in raws} | {s.joint_set.name for s in skeletons}
    if len(sets) > 1:
        raise SchemaError(f"export csv: series of different joint sets ({', '.join(sorted(sets))})")
    w = csv.writer(fh, lineterminator="\n")
    with_dev = bool(raws)
    w.writerow(list(COLUMNS) + (["device_time_ns"] if with_dev else []) + ["frame"])
    n = 0
    for r in raws:
        for row in raw_rows(r):
            w.writerow(row + [r.sensor])
            n += 1
    for s in skeletons:
        for row in skeleton_rows(s):
            w.writerow(row + ([row[0]] if with_dev else []) + [s.frame])  # no device clock: host time
            n += 1
    return n
