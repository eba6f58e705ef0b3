"""Subject selection: which of the several bodies a Kinect reports is the walking subject.

Rule (documented in docs/clean.md): the subject is the body id whose pelvis lies inside the
walking region (``SubjectParams``: depth range and lateral half-width in the sensor frame) in
the most frames; a tie goes to the id whose pelvis moves least (a person on a treadmill stays
put; a passer-by walks through). The treadmill centre is that body's median pelvis position.
Kinect gives a re-acquired body a new id, so in a frame where the chosen id is absent, the
body whose pelvis is within ``follow_radius_m`` of the centre (nearest first) is taken.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinlog.joints import ROLES, JointSet, role
from kinlog.stages.clean.params import SubjectParams
from kinlog.types import RawBodies


@dataclass(frozen=True, eq=False)
class Subject:
    """The chosen body per frame.

    Attributes:
        slot: int64 (n_frames,), body slot used in each frame, -1 when none.
        body_id: uint64 (n_frames,), its tracking id (0 when none).
        chosen_id: the primary body id (0 when the sensor never saw anyone).
        centre: float64 (3,), median pelvis of the subject in the sensor frame (NaN if none).
        info: JSON-able summary: chosen id, why, other ids and their frames in the region.
    """

    slot: np.ndarray
    body_id: np.ndarray
    chosen_id: int
    centre: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def pelvis_index(js: JointSet) -> int:
    """Index of the pelvis joint (SpineBase on Kinect v2)."""
    if js.name in ROLES:
        return role(js, "pelvis")
    return 0


def select_subject(raw: RawBodies, params: SubjectParams) -> Subject:
    """Pick the subject body in every frame of one sensor (see module doc)."""
    n = raw.n_frames
    slot = np.full(n, -1, dtype=np.int64)
    bid = np.zeros(n, dtype=np.uint64)
    nan3 = np.full(3, np.nan)
    if n == 0 or raw.max_bodies == 0:
        return Subject(slot, bid, 0, nan3, {"chosen_id": 0, "why": "no bodies in any frame", "candidates": {}})
    pj = pelvis_index(raw.joint_set)
    pel = raw.positions[:, :, pj, :]  # (n, B, 3)
    present = (raw.body_id != 0) & np.isfinite(pel).all(axis=2)
    b = raw.max_bodies
    present &= np.arange(b)[None, :] < np.maximum(raw.body_count.astype(np.int64), 0)[:, None]
    lo, hi = params.depth_m
    with np.errstate(invalid="ignore"):
        inside = present & (pel[..., 2] >= lo) & (pel[..., 2] <= hi) & (np.abs(pel[..., 0]) <= params.half_width_m)
    ids = np.unique(raw.body_id[present])
    if ids.size == 0:
        return Subject(slot, bid, 0, nan3, {"chosen_id": 0, "why": "no body with a pelvis in any frame",
                                            "candidates": {}})
    cand: dict[str, dict[str, float]] = {}
    best: tuple[int, float, int] | None = None
    for i in ids:
        m = inside & (raw.body_id == i)
        n_in = int(m.sum())
        p = pel[m]
        # pelvis spread (m): a treadmill walker stays within a few cm of one place
        spread = float(np.median(np.linalg.norm(p - np.median(p, axis=0), axis=1))) if n_in else float("inf")
        cand[str(int(i))] = {"frames_present": int((present & (raw.body_id == i)).sum()),
                             "frames_in_region": n_in, "pelvis_spread_m": round(spread, 4)}
        key = (n_in, -spread, int(i))
        if best is None or (key[0], key[1]) > (best[0], best[1]):
            best = key
    assert best is not None
    chosen = best[2]
    if best[0] == 0:
        return Subject(slot, bid, 0, nan3, {"chosen_id": 0, "why": "no body ever inside the walking region",
                                            "candidates": cand})
    own = inside & (raw.body_id == chosen)
    centre = np.median(pel[own], axis=0)
    # primary id where present (first matching slot), else nearest body within the follow radius
    has_own = own.any(axis=1)
    slot[has_own] = own[has_own].argmax(axis=1)
    dist = np.linalg.norm(np.where(present[..., None], pel, np.inf) - centre, axis=2)
    dist = np.where(present, dist, np.inf)
    near = dist.argmin(axis=1)
    ok_near = ~has_own & (dist[np.arange(n), near] <= params.follow_radius_m)
    slot[ok_near] = near[ok_near]
    have = slot >= 0
    bid[have] = raw.body_id[np.arange(n)[have], slot[have]]
    n_other = int(ok_near.sum())
    cand_in = cand[str(chosen)]["frames_in_region"]
    why = (f"body {chosen} had its pelvis inside the walking region in {cand_in} of {n} frames, "
           f"the most of {len(ids)} bodies")
    if len(ids) > 1:
        why += f" (pelvis spread {cand[str(chosen)]['pelvis_spread_m']:.3f} m)"
    if n_other:
        why += f"; {n_other} frames without it took another id within {params.follow_radius_m} m of its place"
    info = {"chosen_id": int(chosen), "why": why, "candidates": cand, "frames_other_id": n_other,
            "frames_with_subject": int(have.sum()), "centre_m": [round(float(v), 4) for v in centre]}
    return Subject(slot, bid, int(chosen), centre, info)


def subject_arrays(raw: RawBodies, subj: Subject) -> tuple[np.ndarray, np.ndarray]:
    """Positions float64 (n, J, 3) (NaN where no subject) and state uint8 (n, J) of the subject."""
    n, j = raw.n_frames, len(raw.joint_set)
    pos = np.full((n, j, 3), np.nan)
    st = np.zeros((n, j), dtype=np.uint8)
    have = subj.slot >= 0
    if have.any():
        rows = np.arange(n)[have]
        pos[have] = raw.positions[rows, subj.slot[have]]
        st[have] = raw.state[rows, subj.slot[have]]
    return pos, st
