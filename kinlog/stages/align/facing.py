"""Facing: whole-recording mirror detection and per-frame leg-swap detection.

A Kinect behind the subject reports the body as if it faced the sensor: left and right are
exchanged for the whole recording. That is detected per sensor, absolutely, by comparing two
forward directions in the sensor's own frame:

- from the labels: ``cross(up, right)`` with ``right`` the left->right shoulder and hip
  vectors (anatomical frame: forward x left = up, so forward = up x right);
- without the labels: the feet point forward of the ankles, and the knees lie in front of
  the hip-ankle line (knees flex forward), whichever leg is which.

``up`` comes from the spine (pelvis -> chest/head), which has no side. A negative median
cosine between the two means the labels are mirrored. Per-frame leg swaps are found after
the transform against the consensus of the other sensors (:func:`leg_swap_frames`).
"""

from __future__ import annotations

import warnings

import numpy as np

from kinlog.joints import JointSet, role
from kinlog.types import Correction, Skeletons


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, np.nan)


def _horizontal(v: np.ndarray, up: np.ndarray) -> np.ndarray:
    return v - (v * up).sum(-1, keepdims=True) * up


def mirror_score(sk: Skeletons) -> tuple[float, int]:
    """(score, frames used): median cosine between label-based and label-free forward.

    score > 0: labels consistent with the anatomy; < 0: mirrored; NaN when no frame has the
    joints needed. Works in the sensor's own frame (no transform needed).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: joints never seen
        return _mirror_score(sk)


def _mirror_score(sk: Skeletons) -> tuple[float, int]:
    """(score, frames used): median cosine between label-based and label-free forward.

    score > 0: labels consistent with the anatomy; < 0: mirrored; NaN when no frame has the
    joints needed. Works in the sensor's own frame (no transform needed).
    """
    js = sk.joint_set
    p = np.where(sk.valid[..., None], sk.positions, np.nan)
    r = {k: role(js, k) for k in ("pelvis", "chest", "head", "shoulder_l", "shoulder_r", "hip_l", "hip_r",
                                  "knee_l", "knee_r", "ankle_l", "ankle_r", "foot_l", "foot_r")}
    spine = np.nanmean(np.stack([_unit(p[:, r["chest"]] - p[:, r["pelvis"]]),
                                 _unit(p[:, r["head"]] - p[:, r["pelvis"]])]), axis=0)
    # one up for the recording (the torso leans, the floor does not)
    up = np.nanmedian(spine, axis=0)
    if not np.isfinite(up).all():
        return float("nan"), 0
    up = up / np.linalg.norm(up)
    right = np.nansum(np.stack([_unit(p[:, r["shoulder_r"]] - p[:, r["shoulder_l"]]),
                                _unit(p[:, r["hip_r"]] - p[:, r["hip_l"]])]), axis=0)
    f_lab = _unit(_horizontal(np.cross(up, right), up))
    anat = np.zeros((sk.n_frames, 3))
    for side in ("l", "r"):
        hip, knee, ankle, foot = (p[:, r[f"{j}_{side}"]] for j in ("hip", "knee", "ankle", "foot"))
        anat += np.nan_to_num(foot - ankle)
        axis = _unit(ankle - hip)
        off = (knee - hip) - ((knee - hip) * axis).sum(-1, keepdims=True) * axis  # knee off the hip-ankle line
        anat += np.nan_to_num(off)
    f_anat = _unit(_horizontal(anat, up))
    cos = (f_lab * f_anat).sum(-1)
    cos = cos[np.isfinite(cos)]
    if cos.size == 0:
        return float("nan"), 0
    return float(np.median(cos)), int(cos.size)


def relabel(sk: Skeletons, perm: np.ndarray, frames: np.ndarray | None, flag: Correction) -> Skeletons:
    """Apply a joint permutation (``js.mirror`` / ``js.leg_mirror``) to some frames (all if None)."""
    sel = np.ones(sk.n_frames, dtype=bool) if frames is None else np.asarray(frames, dtype=bool)
    if not sel.any():
        return sk
    rows = None if sel.all() else np.flatnonzero(sel)

    def perm_arr(a: np.ndarray) -> np.ndarray:
        if rows is None:  # every frame (np.take: the same elements as indexing, faster)
            return np.take(a, perm, axis=1)
        out = a.copy()
        out[rows] = np.take(np.take(a, rows, axis=0), perm, axis=1)
        return out

    corr = sk.correction.copy()
    corr[sel] ^= np.uint8(flag)  # relabelling twice undoes it
    return sk.with_(positions=perm_arr(sk.positions), valid=perm_arr(sk.valid), reason=perm_arr(sk.reason),
                    state=perm_arr(sk.state), correction=corr)


def leg_joints(js: JointSet) -> np.ndarray:
    """Indices of the joints ``leg_mirror`` moves (hips, knees, ankles, feet)."""
    return np.flatnonzero(js.leg_mirror != np.arange(len(js)))


def leg_swap_frames(own: np.ndarray, own_valid: np.ndarray, consensus: np.ndarray, js: JointSet,
                    margin_m: float, ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames whose legs match the consensus clearly better when swapped.

    own: float64 (n, n_joints, 3) one sensor's joints in the reference frame; own_valid bool
    (n, n_joints); consensus: float64 (n, n_joints, 3) the other sensors' consensus (NaN
    where none). Returns (swap bool (n,), d_keep (n,), d_swap (n,)) with the mean leg-joint
    distances (m) to the consensus as labelled and swapped (NaN where not comparable).
    """
    legs = leg_joints(js)
    perm = js.leg_mirror
    p = np.where(own_valid[..., None], own, np.nan)
    c = consensus[:, legs]
    d_keep = np.linalg.norm(p[:, legs] - c, axis=2)
    d_swap = np.linalg.norm(p[:, perm[legs]] - c, axis=2)
    both = np.isfinite(d_keep) & np.isfinite(d_swap)
    n = both.sum(axis=1)
    k = np.where(n >= 4, np.where(both, d_keep, 0).sum(1) / np.maximum(n, 1), np.nan)
    s = np.where(n >= 4, np.where(both, d_swap, 0).sum(1) / np.maximum(n, 1), np.nan)
    with np.errstate(invalid="ignore"):
        swap = (s < k - margin_m) & (s < ratio * k)
    return np.asarray(swap, dtype=bool), k, s
