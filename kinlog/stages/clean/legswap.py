"""Per-frame leg-swap detection and correction (beyond the paper): a frame whose legs match the
previous frame's better mirrored is relabelled.

Positions float64 (n_frames, n_joints, 3) in the sensor frame (metres).
"""

from __future__ import annotations

import numpy as np

from kinlog.joints import JointSet
from kinlog.stages.clean.params import LegSwapParams
from kinlog.stages.clean.region import lateral_axis


def leg_pairs(js: JointSet) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) indices of the joints ``leg_mirror`` swaps."""
    lm = js.leg_mirror
    left = np.array([i for i in range(len(js)) if lm[i] != i and ("Left" in js.joints[i] or "_LEFT" in js.joints[i])],
                    dtype=np.intp)
    return left, lm[left]


def leg_swap_frames(pos: np.ndarray, ok: np.ndarray, js: JointSet, params: LegSwapParams,
                    lat: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames whose leg labels are swapped (to be relabelled with ``joints.leg_mirror``).

    Score per frame: ``sum over leg pairs of ((left - right) . lateral)``, the lateral axis
    being the session's robust shoulder/hip axis (``region.lateral_axis``), which a whole-body
    mirror flips together with the legs, so a mirrored skeleton keeps a positive score. A frame
    is swapped when its score is below ``-min_score_m``; a frame with
    ``|score| <= min_score_m`` (ambiguous: legs crossing in depth, missing joints) takes the
    labelling under which its legs are closer to the previous frame's (already decided) legs.

    Returns:
        (bool (n,) swapped frames, float64 (n,) score in metres, NaN where not computable)
    """
    n = pos.shape[0]
    left, right = leg_pairs(js)
    swapped = np.zeros(n, dtype=bool)
    score = np.full(n, np.nan)
    if left.size == 0 or n == 0:
        return swapped, score
    lat = lateral_axis(pos, js) if lat is None else lat
    both = ok[:, left] & ok[:, right]
    diff = pos[:, left] - pos[:, right]
    with np.errstate(invalid="ignore"):
        proj = (diff * lat[:, None]).sum(axis=2)
    proj = np.where(both, proj, 0.0)
    cnt = both.sum(axis=1)
    score = np.where(cnt > 0, proj.sum(axis=1), np.nan)
    with np.errstate(invalid="ignore"):
        swapped = score < -params.min_score_m
        ambiguous = ~(np.abs(score) > params.min_score_m)
    if ambiguous.any() and (~ambiguous).any():
        # continuity: compare the leg joints with the previous frame, as-is vs swapped
        legs = np.concatenate([left, right])
        mir = np.concatenate([right, left])
        for t in np.flatnonzero(ambiguous):
            if t == 0:
                continue
            prev = pos[t - 1][js.leg_mirror] if swapped[t - 1] else pos[t - 1]
            keep = _mean_finite(np.linalg.norm(pos[t, legs] - prev[legs], axis=1))
            swap = _mean_finite(np.linalg.norm(pos[t, mir] - prev[legs], axis=1))
            if np.isfinite(keep) and np.isfinite(swap):
                swapped[t] = swap < keep
            else:
                swapped[t] = swapped[t - 1]
    return swapped, score


def _mean_finite(v: np.ndarray) -> float:
    f = np.isfinite(v)
    return float(v[f].mean()) if f.any() else float("nan")


def apply_leg_swap(pos: np.ndarray, state: np.ndarray, swapped: np.ndarray,
                   js: JointSet) -> tuple[np.ndarray, np.ndarray]:
    """Relabel the legs of the swapped frames (new arrays)."""
    pos = pos.copy()
    state = state.copy()
    lm = js.leg_mirror
    pos[swapped] = pos[swapped][:, lm]
    state[swapped] = state[swapped][:, lm]
    return pos, state
