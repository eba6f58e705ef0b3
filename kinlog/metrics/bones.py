"""Bone lengths and their spread (the paper's Table I), on any joint set.

Bones are named ``JointA-JointB`` in Kinect v2 names. The paper's 11 Table I bones keep the
paper's spelling (``SpineMid-SpineBase``, the joint set says ``SpineBase-SpineMid``); every
other bone of the joint set keeps the joint set's parent-child spelling. For the Azure Kinect
joint set, joints with a Kinect v2 twin (``kinlog.joints.V2_TO_AZURE``) are named by the twin;
the others (clavicles, face) keep their Azure names.

Pure numpy: no I/O.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from kinlog.joints import PAPER_TABLE1_BONES, V2_TO_AZURE, JointSet

_AZURE_TO_V2 = {v: k for k, v in V2_TO_AZURE.items()}


def _v2_name(js: JointSet, joint: str) -> str:
    return _AZURE_TO_V2.get(joint, joint) if js.name == "azure_kinect" else joint


def _set_name(js: JointSet, v2_joint: str) -> str | None:
    """The joint set's name of a Kinect v2 joint name, or None when the set has no twin."""
    name = V2_TO_AZURE.get(v2_joint) if js.name == "azure_kinect" else v2_joint
    return name if name is not None and js.has(name) else None


def bone_table(js: JointSet) -> list[tuple[str, int, int]]:
    """Every bone to report: (name, joint index a, joint index b).

    The paper's Table I bones come first, in the paper's row order and spelling (those the
    joint set can express), then every other bone of the joint set in its own order.
    """
    return list(_bone_table(js))


@lru_cache(maxsize=16)
def _bone_table(js: JointSet) -> tuple[tuple[str, int, int], ...]:
    # a report asks for the table of its one or two joint sets hundreds of times
    out: list[tuple[str, int, int]] = []
    seen: set[frozenset[int]] = set()
    for name in PAPER_TABLE1_BONES:
        a, b = name.split("-")
        ja, jb = _set_name(js, a), _set_name(js, b)
        if ja is None or jb is None:
            continue
        ia, ib = js.index(ja), js.index(jb)
        out.append((name, ia, ib))
        seen.add(frozenset((ia, ib)))
    for (a, b), (ia, ib) in zip(js.bones, js.bone_index, strict=True):
        key = frozenset((int(ia), int(ib)))
        if key in seen:
            continue
        seen.add(key)
        out.append((f"{_v2_name(js, a)}-{_v2_name(js, b)}", int(ia), int(ib)))
    return tuple(out)


def table1_bones(js: JointSet) -> list[str]:
    """Names of the paper's Table I bones the joint set has (paper order)."""
    names = {n for n, _, _ in _bone_table(js)}
    return [b for b in PAPER_TABLE1_BONES if b in names]


def bone_lengths(positions: np.ndarray, js: JointSet, valid: np.ndarray | None = None) -> tuple[list[str], np.ndarray]:
    """Length of every bone in every frame.

    Args:
        positions: float64 (n_frames, n_joints, 3), metres, any frame.
        js: the joint set of ``positions``.
        valid: optional bool (n_frames, n_joints); joints not valid count as missing (NaN
            positions always count as missing).

    Returns:
        (names, lengths): names as in ``bone_table``; lengths float64 (n_frames, n_bones) in
        metres, NaN where either joint of the bone has no value.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if valid is not None:
        pos = np.where(np.asarray(valid, dtype=bool)[..., None], pos, np.nan)
    table = bone_table(js)
    ia = np.array([a for _, a, _ in table], dtype=np.intp)
    ib = np.array([b for _, _, b in table], dtype=np.intp)
    lengths = np.linalg.norm(pos[:, ia] - pos[:, ib], axis=-1)
    return [n for n, _, _ in table], lengths


def nanstd(values: np.ndarray, axis: int = 0, min_count: int = 2) -> np.ndarray:
    """Population standard deviation (ddof 0) over ``axis`` ignoring NaN.

    NaN where fewer than ``min_count`` samples have a value (no warning).
    """
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    n = ok.sum(axis=axis)
    filled = np.where(ok, v, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = filled.sum(axis=axis) / n
        dev = np.where(ok, v - np.expand_dims(mean, axis), 0.0)
        std = np.sqrt((dev**2).sum(axis=axis) / n)
    return np.where(n >= min_count, std, np.nan)


def bone_length_std(positions: np.ndarray, js: JointSet, valid: np.ndarray | None = None) -> dict[str, float]:
    """Standard deviation (m, ddof 0) of each bone's length over the frames where it has a value.

    NaN for a bone with fewer than two frames where both its joints have a value.
    """
    names, lengths = bone_lengths(positions, js, valid)
    std = nanstd(lengths, axis=0)
    return {n: float(s) for n, s in zip(names, std, strict=True)}
