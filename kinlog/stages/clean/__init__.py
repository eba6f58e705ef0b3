"""The clean stage: the paper's outlier detection (Sec. III.B, Algorithm 1) per sensor and joint.

Order of the steps for one sensor (each beyond-the-paper step switchable, see ``CleanParams``;
steps 2-6 are the registered checks of :mod:`kinlog.stages.clean.checks`, run in its order):

1. subject selection (``subject.py``);
2. tracking state: NOT_TRACKED positions (and INFERRED ones, by mode) -> TRACKING_STATE;
3. leg-swap correction: relabel the legs of swapped frames, set ``Correction.LEG_SWAP``;
4. spatial region (paper step 2) -> REGION;
5. velocity spikes -> VELOCITY; body structure -> STRUCTURE; bone-length consistency ->
   BONE_LENGTH (structure after velocity so a single-frame pelvis spike does not condemn the legs);
6. gait-phase template (``phase.py``): an INFERRED sample off its joint's usual path relative
   to the pelvis at that gait phase (built from TRACKED samples; where the joint is hidden in
   most strides, its mirrored left/right twin half a stride later) -> PHASE; the residual of
   every sample is kept;
7. K-means per (sensor, joint) over the samples still accepted, batched over all series of
   the session, and the paper's two rules -> SMALL_CLUSTER, SIGMA3;
8. confirmation: a SMALL_CLUSTER, SIGMA3, VELOCITY, BONE_LENGTH or STRUCTURE call whose phase
   residual is below ``phase.confirm_m`` is reinstated (the sample lies on its joint's path);
9. the Table I rule: > 1/3 of a joint's reported samples rejected -> the joint is unusable,
   every frame of it invalid with reason UNUSABLE_JOINT.

A second, cross-view pass (``crossview.py``, ``cross_view_pass``) runs after a first align:
a joint-frame far from the other sensors' consensus at that time -> CROSS_VIEW.

Everything is numpy in, numpy out; no file or viewer I/O here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinlog.joints import JointSet
from kinlog.stages.clean.arrays import finite3, rep3
from kinlog.stages.clean.checks import Series, run_checks
from kinlog.stages.clean.crossview import cross_view_pass
from kinlog.stages.clean.kmeans import KMeansResult, kmeans_batched, simplified_silhouette
from kinlog.stages.clean.params import CleanParams, CrossViewParams, params_from_dict
from kinlog.stages.clean.region import lateral_axis
from kinlog.stages.clean.rules import cluster_rules, unusable_joints
from kinlog.stages.clean.subject import select_subject, subject_arrays
from kinlog.types import RawBodies, Reason, Skeletons

log = logging.getLogger(__name__)

__all__ = ["CleanParams", "CleanResult", "CrossViewParams", "clean_sensor", "clean_session", "cross_view_pass",
           "params_from_dict"]

REASON_NAMES = {int(r): r.name.lower() for r in Reason}


@dataclass(frozen=True, eq=False)
class ClusterInfo:
    """The clustering of one sensor's joints (for the Fig. 5a view).

    Attributes:
        k: int (n_joints,), K used per joint (0 where not clustered).
        labels: int64 (n_frames, n_joints), cluster per frame, -1 where not clustered.
        centres: float64 (n_joints, K_max, 3); thresholds: float64 (n_joints, K_max) metres
            (mu + 3 sigma; NaN for small/empty clusters); counts: int64 (n_joints, K_max).
    """

    k: np.ndarray
    labels: np.ndarray
    centres: np.ndarray
    thresholds: np.ndarray
    counts: np.ndarray


@dataclass(frozen=True, eq=False)
class CleanResult:
    """One sensor's cleaned subject series.

    Attributes:
        skeletons: exactly one frame per raw frame (``t_ns`` = raw host times, frame = the
            sensor's name); rejected joint-frames NaN, valid False, with a Reason.
        unusable: bool (n_joints,), the paper's Table I rule (later stages must not use them).
        summary: JSON-able dict: chosen body and why, counts by reason per joint, leg swaps.
        clusters: the K-means result per joint (None when K-means is off).
        raw_positions: float64 (n_frames, n_joints, 3), the subject's positions as reported
            (before leg relabelling), for the side-by-side view.
        input_positions: float64 (n_frames, n_joints, 3), after leg relabelling and before any
            rejection: what the rules judged (rejected samples keep their value here).
    """

    skeletons: Skeletons
    unusable: np.ndarray
    summary: dict[str, Any]
    clusters: ClusterInfo | None = None
    raw_positions: np.ndarray | None = field(default=None, repr=False)
    input_positions: np.ndarray | None = field(default=None, repr=False)


def _prepare(raw: RawBodies, params: CleanParams) -> Series:
    """Steps 1-6 for one sensor: the subject, then every registered check in order
    (:mod:`kinlog.stages.clean.checks`)."""
    js = raw.joint_set
    warn: list[str] = []
    subj = select_subject(raw, params.subject)
    if raw.n_frames == 0:
        warn.append("no frames")
    elif subj.chosen_id == 0:
        warn.append(subj.info.get("why", "no subject"))
    pos, state = subject_arrays(raw, subj)
    raw_pos = pos.copy()
    reported = finite3(pos)
    pos[~reported] = np.nan
    reason = np.where(reported, Reason.OK, Reason.MISSING).astype(np.uint8)
    correction = np.zeros(raw.n_frames, dtype=np.uint8)
    # the body's lateral axis, once per sensor (robust medians over the session; see region.py);
    # a leg swap relabels hips, which the axis' median is robust to, so it stays valid after
    lat = lateral_axis(pos, js) if raw.n_frames else np.full((0, 3), np.nan)
    series = Series(raw, subj, raw_pos, pos, state, reason, reported, correction, lat, warn)
    run_checks(series, params)
    return series


# calls of the noisier checks that the phase residual may overturn (PhaseParams.confirm_m)
CONFIRMED_REASONS = (Reason.SMALL_CLUSTER, Reason.SIGMA3, Reason.VELOCITY, Reason.BONE_LENGTH, Reason.STRUCTURE)


def _confirm(p: Series, params: CleanParams) -> int:
    """Reinstate calls in CONFIRMED_REASONS whose phase residual is below ``confirm_m``
    (in place); returns how many."""
    if p.phase_resid is None or not params.phase.confirm_m > 0:
        return 0
    codes = np.array([int(c) for c in CONFIRMED_REASONS], dtype=p.reason.dtype)
    with np.errstate(invalid="ignore"):
        back = np.isin(p.reason, codes) & (p.phase_resid < params.phase.confirm_m)
    p.reason[back] = Reason.OK
    return int(back.sum())


def _cluster_all(preps: list[Series], params: CleanParams) -> list[ClusterInfo | None]:
    """Batched K-means + the paper's rules over every (sensor, joint) series (in place on reasons)."""
    kp = params.kmeans
    if not kp.enabled or not preps:
        return [None] * len(preps)
    n_max = max(p.raw.n_frames for p in preps)
    series = []
    for p in preps:
        x = np.full((len(p.raw.joint_set), n_max, 3), np.nan)
        x[:, : p.raw.n_frames] = p.pos.transpose(1, 0, 2)
        m = np.zeros((len(p.raw.joint_set), n_max), dtype=bool)
        m[:, : p.raw.n_frames] = (p.reason == Reason.OK).T
        series.append((x, m))
    x = np.concatenate([s[0] for s in series])
    mask = np.concatenate([s[1] for s in series])
    s = x.shape[0]
    n_pts = mask.sum(axis=1)
    ks = [kp.k] if kp.k_mode == "fixed" else list(range(kp.k_range[0], kp.k_range[1] + 1))
    # series with fewer points than K (or min_points) are not clustered: they become unusable
    best_k = np.zeros(s, dtype=np.int64)
    best_sil = np.full(s, -np.inf)
    k_max = max(ks)
    labels = np.full(mask.shape, -1, dtype=np.int64)
    centres = np.full((s, k_max, 3), np.nan)
    counts = np.zeros((s, k_max), dtype=np.int64)
    for k in ks:
        use = n_pts >= max(k, params.min_points)
        mk = mask & use[:, None]
        res = kmeans_batched(np.where(rep3(mk), x, 0.0), mk, k, seed=kp.seed, max_iter=kp.max_iter, tol=kp.tol_m,
                             float32=kp.float32)
        if len(ks) == 1:
            pick = use
        else:
            sil = simplified_silhouette(x, mk, res)
            pick = use & np.isfinite(sil) & (sil > best_sil)
            best_sil = np.where(pick, sil, best_sil)
        labels[pick] = res.labels[pick]
        centres[pick] = np.nan
        centres[pick, :k] = res.centres[pick]
        counts[pick] = 0
        counts[pick, :k] = res.counts[pick]
        best_k[pick] = k
    clustered = best_k > 0
    res_all = KMeansResult(labels=labels, centres=np.where(np.isfinite(centres), centres, 0.0),
                           counts=counts, n_iter=0)
    cm = mask & clustered[:, None]
    reason_k, thr = cluster_rules(x, cm, res_all, np.maximum(best_k, 1),
                                  small_cluster_div=kp.small_cluster_div, sigma_k=kp.sigma_k)
    out: list[ClusterInfo | None] = []
    row = 0
    for p in preps:
        nj, nf = len(p.raw.joint_set), p.raw.n_frames
        sl = slice(row, row + nj)
        rk = reason_k[sl, :nf].T
        hit = rk != Reason.OK
        p.reason[hit] = rk[hit]
        out.append(ClusterInfo(k=best_k[sl].copy(), labels=np.where(cm[sl, :nf], labels[sl, :nf], -1).T.copy(),
                               centres=np.where(clustered[sl, None, None], centres[sl], np.nan), thresholds=thr[sl],
                               counts=counts[sl]))
        row += nj
    return out


def _finish(p: Series, clusters: ClusterInfo | None, params: CleanParams) -> CleanResult:
    js: JointSet = p.raw.joint_set
    n_confirmed = _confirm(p, params)
    reason = p.reason
    counts_before = _reason_counts(reason, js)
    if params.unusable:
        min_pts = max(params.min_points, params.kmeans.k if params.kmeans.enabled else 1)
        unusable = unusable_joints(reason, p.reported, params.unusable_fraction, min_pts)
        if p.raw.n_frames == 0:
            unusable[:] = True
    else:
        unusable = np.zeros(len(js), dtype=bool)
    for j in np.flatnonzero(unusable):
        n_rep = int(p.reported[:, j].sum())
        why = "never reported" if n_rep == 0 else (
            f"only {n_rep} samples" if n_rep < params.min_points else
            f"{counts_before[js.joints[j]]['rejected']} of {n_rep} samples rejected (> {params.unusable_fraction:.3g})")
        if n_rep < params.min_points or n_rep == 0:
            p.warnings.append(f"joint {js.joints[j]} unusable: {why}")
    reason = reason.copy()
    reason[:, unusable] = Reason.UNUSABLE_JOINT
    valid = reason == Reason.OK
    pos = np.where(rep3(valid), p.pos, np.nan)
    sk = Skeletons(sensor=p.raw.sensor, t_ns=p.raw.t_ns.astype(np.int64).copy(), positions=pos, valid=valid,
                   reason=reason, state=p.state, correction=p.correction, body_id=p.subject.body_id.copy(),
                   frame=p.raw.sensor, joint_set=js)
    for w in p.warnings:
        log.warning("%s: %s", p.raw.sensor, w)
    summary = {
        "sensor": p.raw.sensor,
        "frames": p.raw.n_frames,
        "subject": p.subject.info,
        "leg_swap_frames": p.leg_swap_frames,
        "phase_reinstated": n_confirmed,
        # samples judged against a mirrored twin's template, and the PHASE calls among them
        "phase_mirror_samples": int(p.phase_info.get("mirror_samples", 0)),
        "phase_mirror_calls": int(p.phase_info.get("mirror_calls", 0)),
        "unusable": [js.joints[j] for j in np.flatnonzero(unusable)],
        "joints": counts_before,
        "k": {js.joints[j]: int(clusters.k[j]) for j in range(len(js))} if clusters is not None else {},
        "warnings": list(p.warnings),
    }
    return CleanResult(skeletons=sk, unusable=unusable, summary=summary, clusters=clusters, raw_positions=p.raw_pos,
                       input_positions=p.pos)


def _reason_counts(reason: np.ndarray, js: JointSet) -> dict[str, dict[str, int]]:
    """Per joint: counts by reason name, plus ``reported`` and ``rejected`` totals."""
    out: dict[str, dict[str, int]] = {}
    n_codes = max(int(r) for r in Reason) + 1
    for j, name in enumerate(js.joints):
        c = np.bincount(reason[:, j], minlength=n_codes)
        d = {REASON_NAMES[i]: int(c[i]) for i in range(n_codes) if c[i] and i in REASON_NAMES}
        d["rejected"] = int(c.sum() - c[Reason.OK] - c[Reason.MISSING])
        d["reported"] = int(c.sum() - c[Reason.MISSING])
        out[name] = d
    return out


def clean_session(raws: dict[str, RawBodies], params: CleanParams | None = None) -> dict[str, CleanResult]:
    """Clean every sensor of a session; K-means runs batched over all (sensor, joint) series.

    Args:
        raws: sensor name -> RawBodies (sensor frame, host timestamps).
        params: CleanParams (default: ``CleanParams()``).

    Returns:
        sensor name -> CleanResult, in the input order. Never raises on bad data: a sensor with
        no frames or no body, a joint never tracked, fewer points than K, everything outside
        the region: a logged warning and the affected joints marked unusable.
    """
    params = params if params is not None else CleanParams()
    names = list(raws)
    preps = [_prepare(raws[s], params) for s in names]
    clusters = _cluster_all(preps, params)
    return {s: _finish(p, c, params) for s, p, c in zip(names, preps, clusters, strict=True)}


def clean_sensor(raw: RawBodies, params: CleanParams | None = None) -> CleanResult:
    """Clean one sensor (``clean_session`` with a single sensor)."""
    return clean_session({raw.sensor: raw}, params)[raw.sensor]
