"""Marker-based motion capture (TRC, C3D) -> a ``Reference`` on a kinlog joint set.

The file's labels are mapped onto joints by a marker map (TOML; kinlog's default is
``kinlog/data/marker_map.toml``, documented there): per joint, candidates tried in order, each
a label or a list of labels whose mean is the joint. A file whose labels are exactly the
joints of a kinlog joint set (kinlog's own exports) is taken as that set, one to one.
Positions become metres; times are the file's own (TRC: its Time column; C3D: frame / rate
from frame 1); the frame is ``mocap``, or the one a kinlog export wrote into the file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.errors import FormatError, InputError, ParameterError, SchemaError
from kinlog.joints import JOINT_SETS, JointSet, joint_set
from kinlog.types import Reference

FORMATS = ("trc", "c3d")
SCALE = {"m": 1.0, "mm": 1000.0, "cm": 100.0}


@dataclass(frozen=True)
class MarkerMap:
    """``joints``: joint name -> candidates (each a tuple of labels; one label = that marker,
    several = their mean), in the order tried. ``source``: the TOML file it came from."""

    joint_set: JointSet
    joints: dict[str, tuple[tuple[str, ...], ...]]
    source: str


def load_marker_map(path: str | Path | None = None) -> MarkerMap:
    """The marker map in ``path`` (TOML), or kinlog's default.

    Raises InputError (missing/unreadable file), FormatError (bad TOML or layout), SchemaError
    (unknown joint set or joint name); each names the map file.
    """
    if path is None:
        ref = resources.files("kinlog") / "data" / "marker_map.toml"
        text, source = ref.read_text(encoding="utf-8"), "kinlog default marker map (kinlog/data/marker_map.toml)"
    else:
        p = Path(path)
        try:
            text, source = p.read_text(encoding="utf-8"), str(p)
        except FileNotFoundError:
            raise InputError(f"{p}: marker map not found") from None
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(f"{p}: marker map not readable ({err})") from err
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise FormatError(f"{source}: not valid TOML ({err})") from err
    try:
        js = joint_set(str(doc.get("joint_set", "kinect_v2")))
    except SchemaError as err:
        raise SchemaError(f"{source}: {err}") from None
    table = doc.get("joints")
    if not isinstance(table, dict) or not table:
        raise FormatError(f"{source}: needs a [joints] table (joint = [candidates...])")
    joints: dict[str, tuple[tuple[str, ...], ...]] = {}
    for name, cands in table.items():
        if not js.has(name):
            raise SchemaError(f"{source}: joint set {js.name} has no joint {name!r}")
        if isinstance(cands, str):
            cands = [cands]
        if not isinstance(cands, list) or not all(
                isinstance(c, str) or (isinstance(c, list) and c and all(isinstance(x, str) for x in c))
                for c in cands):
            raise FormatError(f"{source}: joint {name}: expected a list of labels or lists of labels")
        joints[name] = tuple((c,) if isinstance(c, str) else tuple(c) for c in cands)
    return MarkerMap(js, joints, source)


def _key(label: str) -> str:
    """A label as matched: without a ``Subject:`` prefix, case-folded."""
    return label.rsplit(":", 1)[-1].strip().casefold()


def map_markers(labels: list[str], positions: np.ndarray, mm: MarkerMap,
                source: str) -> tuple[JointSet, np.ndarray, np.ndarray, tuple[str, ...], list[str]]:
    """(joint set, positions (n, J, 3), valid (n, J), mapped_from per joint, unused labels).

    ``positions``: float64 (n, n_labels, 3), NaN where a marker is missing. Raises FormatError
    naming ``source`` when no label of the file is in the map.
    """
    n = positions.shape[0]
    keys = [_key(lb) for lb in labels]
    index = {k: i for i, k in reversed(list(enumerate(keys)))}
    own = next((js for js in JOINT_SETS.values() if set(keys) <= {j.casefold() for j in js.joints}), None)
    if own is not None:  # kinlog's own export: one to one
        js = own
        cands: dict[str, tuple[tuple[str, ...], ...]] = {j: ((j,),) for j in js.joints}
    else:
        js, cands = mm.joint_set, mm.joints
    out = np.full((n, len(js), 3), np.nan)
    mapped = [""] * len(js)
    used: set[int] = set()
    for name, options in cands.items():
        for c in options:
            idx = [index.get(x.casefold()) for x in c]
            if any(i is None for i in idx):
                continue
            ii = [int(i) for i in idx if i is not None]
            out[:, js.index(name)] = positions[:, ii].mean(axis=1)  # NaN unless all are present
            mapped[js.index(name)] = "+".join(labels[i] for i in ii)
            used.update(ii)
            break
    if not used:
        shown = ", ".join(labels[:12]) + (", ..." if len(labels) > 12 else "")
        msg = (f"{source}: none of the file's {len(labels)} markers ({shown}) is in the marker map "
               f"({mm.source}); give one with --marker-map")
        raise FormatError(msg)
    valid = np.isfinite(out).all(axis=2)
    out[~valid] = np.nan
    unused = [lb for i, lb in enumerate(labels) if i not in used]
    return js, out, valid, tuple(mapped), unused


def read_mocap(path: str | Path, fmt: str | None = None,
               marker_map: str | Path | None = None) -> tuple[Reference, dict[str, Any]]:
    """A TRC or C3D file as a Reference (metres, the file's clock), and a summary.

    ``fmt``: ``trc`` or ``c3d`` (default: from the suffix). Raises ParameterError (format),
    InputError/FormatError naming the file (missing, truncated, wrong columns, not a C3D, no
    known marker), SchemaError (marker map).
    """
    from kinlog.adapters.c3dfile import read_c3d
    from kinlog.adapters.trc import read_trc

    path = Path(path)
    fmt = (fmt or path.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ParameterError(f"{path}: format {fmt!r} unknown; expected trc or c3d")
    if not path.is_file():
        raise InputError(f"{path}: file not found" if not path.exists() else f"{path}: is not a file")
    mm = load_marker_map(marker_map)
    f = read_trc(path) if fmt == "trc" else read_c3d(path)
    if f.positions.shape[0] == 0:
        raise FormatError(f"{path}: no frames")
    t_ns = np.rint(f.t_s * 1e9).astype(np.int64)
    if (np.diff(t_ns) <= 0).any():
        k = int(np.flatnonzero(np.diff(t_ns) <= 0)[0])
        raise FormatError(f"{path}: time does not increase at frame {k + 2} ({f.t_s[k]} -> {f.t_s[k + 1]} s)")
    js, pos, valid, mapped, unused = map_markers(f.markers, f.positions / SCALE[f.units], mm, str(path))
    meta = {k.removeprefix("kinlog_"): v for k, v in f.meta.items()}
    frame = meta.get("frame", "mocap") or "mocap"
    ref = Reference(t_ns=t_ns, positions=pos, valid=valid, joint_set=js, frame=frame, rate_hz=float(f.rate_hz),
                    units=f.units, source=path.name, format=fmt, mapped_from=mapped,
                    file_markers=tuple(f.markers), file_metadata=meta)
    summary = {"format": fmt, "source": path.name, "frames": ref.n_frames, "rate_hz": ref.rate_hz,
               "units": f.units, "frame": frame, "joint_set": js.name, "marker_map": mm.source,
               "joints": {js.joints[j]: m for j, m in enumerate(mapped) if m},
               "joints_without_marker": [js.joints[j] for j, m in enumerate(mapped) if not m],
               "unused_markers": unused, "valid_fraction": float(valid[:, [bool(m) for m in mapped]].mean())}
    return ref, summary
