"""The wide CSV export: one row per frame, for spreadsheets and ``pandas.read_csv``.

Columns: ``frame`` (1-based index), ``time_s`` (seconds from the first frame), ``time_ns``
(the recording's clock, int64 ns), ``coord_frame`` (the coordinate frame: ``lab`` or the
reference sensor), then ``<Joint>_x_<unit>``, ``<Joint>_y_<unit>``, ``<Joint>_z_<unit>`` per
joint in joint-set order (``SpineBase_x_m``...), then ``knee_flexion_left_deg`` and
``knee_flexion_right_deg``: knee flexion in the clinical convention (0 deg straight, flexion
positive, hyperextension negative; ``kinlog.metrics.gait.knee_flexion``, signed with the
series' walking direction, unsigned when none is found; the same in every frame, as an
angle). A joint set without hip/knee/ankle roles has no knee columns. A missing joint or angle
has empty fields (pandas reads NaN). No comment lines: the frame's transform and the source are in the sidecar
``<file>.json`` that export writes beside it.
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from kinlog.joints import ROLES
from kinlog.metrics.gait import knee_flexion
from kinlog.types import Skeletons

SCALE = {"m": 1.0, "mm": 1000.0}


KNEE_COLUMNS = ("knee_flexion_left_deg", "knee_flexion_right_deg")


def _has_knees(sk: Skeletons) -> bool:
    roles = ROLES.get(sk.joint_set.name, {})
    return all(f"{r}_{s}" in roles for r in ("hip", "knee", "ankle") for s in "lr")


def wide_columns(sk: Skeletons, units: str) -> list[str]:
    return ["frame", "time_s", "time_ns", "coord_frame"] + [
        f"{j}_{a}_{units}" for j in sk.joint_set.joints for a in "xyz"] + (
        list(KNEE_COLUMNS) if _has_knees(sk) else [])


def knee_columns(sk: Skeletons) -> np.ndarray:
    """float64 (n_frames, 2): left and right clinical knee flexion, deg (NaN where missing);
    (n_frames, 0) for a joint set without knee roles."""
    if not _has_knees(sk) or sk.n_frames == 0:
        return np.zeros((sk.n_frames, 0))
    pos = np.where(sk.valid[..., None], sk.positions, np.nan)
    return np.stack([knee_flexion(pos, sk.joint_set, s) for s in ("left", "right")], axis=1)


def write_csv_wide(fh: io.TextIOBase, sk: Skeletons, units: str = "m") -> int:
    """Write one series in the wide form; returns the number of data rows."""
    scale = SCALE[units]
    w = csv.writer(fh, lineterminator="\n")
    w.writerow(wide_columns(sk, units))
    pos = np.where(sk.valid[..., None], sk.positions * scale, np.nan).reshape(sk.n_frames, -1)
    pos = np.concatenate([pos, knee_columns(sk)], axis=1)
    t0 = int(sk.t_ns[0]) if sk.n_frames else 0
    for f in range(sk.n_frames):
        t = int(sk.t_ns[f])
        w.writerow([f + 1, repr((t - t0) / 1e9), t, sk.frame]
                   + ["" if math.isnan(v) else repr(v) for v in pos[f].tolist()])
    return sk.n_frames
