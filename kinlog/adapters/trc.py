"""TRC (OpenSim / Pose2Sim marker trajectories): write one skeleton series, read any TRC.

Layout (tab-separated)::

    PathFileType  4  (X/Y/Z)  <file name>  [kinlog key=value fields]
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    <rate>    <rate>      <n>        <markers>   m|mm   <rate>        1                   <n>
    Frame#  Time  <marker 1>  (two empty fields)  <marker 2> ...
            X1    Y1  Z1  X2 ...
    (blank line)
    1  0  x y z x y z ...

A missing marker is written ``NaN NaN NaN`` (OpenSim's TRCFileAdapter needs every field of a
row: empty trailing fields make a row one column short; Pose2Sim's pandas reader takes NaN
too). kinlog's own header values (frame, transform) are extra tab fields of line 1: OpenSim
keeps that line whole as its ``header`` metadata, and line 2 must hold exactly its 8 keys.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from kinlog.adapters._common import MarkerFile
from kinlog.errors import FormatError, InputError
from kinlog.types import Skeletons

KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate", "OrigDataStartFrame",
        "OrigNumFrames")
SCALE = {"m": 1.0, "mm": 1000.0, "cm": 100.0}


def _num(v: float) -> str:
    return "NaN" if math.isnan(v) else repr(float(v))


def trc_text(sk: Skeletons, rate_hz: float, units: str = "m", name: str = "kinlog.trc",
             meta: dict[str, str] | None = None) -> str:
    """The TRC text of one uniformly sampled series (times ``k / rate_hz`` from its first frame).

    ``meta``: key -> value written as ``key=value`` fields on line 1 (values without tabs).
    """
    scale = SCALE[units]
    n, nj = sk.n_frames, sk.n_joints
    markers = list(sk.joint_set.joints)
    extra = "".join(f"\t{k}={v}" for k, v in (meta or {}).items())
    out = io.StringIO()
    out.write(f"PathFileType\t4\t(X/Y/Z)\t{name}{extra}\n")
    out.write("\t".join(KEYS) + "\n")
    out.write(f"{rate_hz:.10g}\t{rate_hz:.10g}\t{n}\t{nj}\t{units}\t{rate_hz:.10g}\t1\t{n}\n")
    out.write("Frame#\tTime\t" + "\t\t\t".join(markers) + "\t\t\n")
    out.write("\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(nj)) + "\n")
    out.write("\n")
    pos = np.where(sk.valid[..., None], sk.positions * scale, np.nan)
    t0 = int(sk.t_ns[0]) if n else 0
    for f in range(n):
        cells = [str(f + 1), repr((int(sk.t_ns[f]) - t0) / 1e9)]
        cells += [_num(v) for v in pos[f].ravel().tolist()]
        out.write("\t".join(cells) + "\n")
    return out.getvalue()


TrcFile = MarkerFile  # the points as read (kinlog.adapters._common.MarkerFile)


def read_trc(path: str | Path) -> TrcFile:
    """Parse a TRC file (tab-separated, header as in the module doc).

    Raises InputError (missing/unreadable), FormatError naming the file and line for a bad
    header, a row with the wrong number of fields, a non-numeric value, or fewer rows than
    NumFrames (a truncated file).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: not a readable TRC text file ({err})") from err
    lines = text.splitlines()

    def bad(line: int, why: str) -> FormatError:
        return FormatError(f"{path}:{line}: {why}")

    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise bad(1, "not a TRC file (line 1 must start with PathFileType, then a 4-line header)")
    meta = dict(f.split("=", 1) for f in lines[0].split("\t")[4:] if "=" in f)
    keys = [k.strip() for k in lines[1].split("\t")]
    vals = [v.strip() for v in lines[2].split("\t")]
    hdr = dict(zip(keys, vals, strict=False))
    for k in ("DataRate", "NumFrames", "NumMarkers", "Units"):
        if k not in hdr:
            raise bad(2, f"header has no {k} (keys: {', '.join(k for k in keys if k) or 'none'})")
    try:
        rate, n_frames, n_markers = float(hdr["DataRate"]), int(hdr["NumFrames"]), int(hdr["NumMarkers"])
    except ValueError:
        raise bad(3, f"DataRate/NumFrames/NumMarkers not numbers: {hdr['DataRate']!r}, {hdr['NumFrames']!r}, "
                  f"{hdr['NumMarkers']!r}") from None
    units = hdr["Units"]
    if units not in SCALE:
        raise bad(3, f"unknown Units {units!r} (expected m, mm or cm)")
    if not rate > 0:
        raise bad(3, f"DataRate {rate} must be > 0")
    names = lines[3].split("\t")
    if names[:2] != ["Frame#", "Time"]:
        raise bad(4, "marker line must start with Frame#, Time")
    markers = [m.strip() for m in names[2:] if m.strip()]
    if len(markers) != n_markers:
        raise bad(4, f"{len(markers)} marker names, NumMarkers says {n_markers}")
    if len(set(markers)) != len(markers):
        raise bad(4, "duplicate marker names")
    first = 5
    while first < len(lines) and not lines[first].strip():
        first += 1
    width = 2 + 3 * n_markers
    t = np.empty(n_frames)
    pos = np.empty((n_frames, 3 * n_markers))
    row = 0
    for i in range(first, len(lines)):
        ln = lines[i]
        if not ln.strip():
            continue
        cells = ln.rstrip("\r").split("\t")
        if len(cells) > width and not any(c.strip() for c in cells[width:]):
            cells = cells[:width]
        if len(cells) != width:
            raise bad(i + 1, f"{len(cells)} fields, expected {width} (Frame#, Time and x, y, z of {n_markers} markers)")
        if row >= n_frames:
            raise bad(i + 1, f"more rows than NumFrames {n_frames}")
        try:
            t[row] = float(cells[1])
            pos[row] = [float(c) if c.strip() else math.nan for c in cells[2:]]
        except ValueError:
            raise bad(i + 1, "a field is not a number") from None
        row += 1
    if row != n_frames:
        raise bad(len(lines), f"{row} data rows, NumFrames says {n_frames} (truncated file?)")
    return TrcFile(markers, t, pos.reshape(n_frames, n_markers, 3), rate, units, meta)
