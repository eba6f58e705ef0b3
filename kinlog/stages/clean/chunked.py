"""The clean stage over a long session in time chunks (pure numpy; the I/O loop is
``kinlog.tasks.clean_chunks``).

What is computed where (``docs/clean.md``, "Chunks"):

- per chunk, on the chunk's window (its core plus ``lead``/``trail`` overlap): everything
  :func:`kinlog.stages.clean.clean_session` does except the Table I rule: the subject choice,
  the treadmill centre and lateral axis, the checks (the per-frame ones: tracking, region,
  structure, bone; the windowed ones: velocity/temporal, leg swap, whose windows the overlap
  covers), the phase templates, the batched K-means and its two rules, and the confirmation.
  The fitted quantities (subject, centre, axis, median bone lengths, phase templates, K-means
  centres and 3-sigma thresholds) are thus fitted per chunk of ``chunk_s`` (+ overlap)
  seconds; only the core's frames are kept.
- over the session: the Table I rule (a joint with more than ``unusable_fraction`` of its
  reported samples rejected, or fewer than ``min_points`` reported, is unusable in every frame),
  from the per-joint counts :class:`Tally` accumulates over the cores (a few integers per
  sensor and joint), applied to every chunk afterwards (:func:`with_unusable`).

A session no longer than one chunk never comes here (the task runs ``clean_session`` on it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinlog.stages.clean import REASON_NAMES, CleanParams, CleanResult
from kinlog.stages.clean.arrays import rep3
from kinlog.types import Reason, Skeletons

N_CODES = max(int(r) for r in Reason) + 1


def window_params(params: CleanParams) -> CleanParams:
    """The parameters a chunk's window is cleaned with: the Table I rule off (it is the
    session's, applied by :func:`with_unusable`)."""
    return dataclasses.replace(params, unusable=False)


def core_of(res: CleanResult, sl: slice) -> CleanResult:
    """The frames ``sl`` (a slice of the window's frames: the chunk's core) of one sensor's
    window result; the clusters keep the window's centres and thresholds, their labels cut."""
    sk = res.skeletons
    cut = sk.take(sl)
    cl = res.clusters
    if cl is not None:
        cl = dataclasses.replace(cl, labels=cl.labels[sl])
    return dataclasses.replace(res, skeletons=cut, clusters=cl,
                               raw_positions=None if res.raw_positions is None else res.raw_positions[sl],
                               input_positions=None if res.input_positions is None else res.input_positions[sl])


@dataclass
class Tally:
    """One sensor's session counts, accumulated chunk by chunk (small: O(n_joints)).

    Attributes:
        counts: int64 (n_joints, N_CODES), samples per joint and Reason code (before the Table
            I rule and the cross-view pass); cv_counts: int64 (n_joints,), CROSS_VIEW calls.
        frames, leg_swap_frames, phase_reinstated, phase_mirror_samples, phase_mirror_calls:
            session totals of the per-chunk summaries.
        subjects: the chosen body per chunk (the per-chunk summary's ``subject``).
        k: K per joint of the first chunk with K-means; warnings: every chunk's, once each.
    """

    sensor: str
    joints: tuple[str, ...]
    counts: np.ndarray
    frames: int = 0
    leg_swap_frames: int = 0
    phase_reinstated: int = 0
    phase_mirror_samples: int = 0
    phase_mirror_calls: int = 0
    subjects: list[dict[str, Any]] = field(default_factory=list)
    k: dict[str, int] | None = None
    warnings: list[str] = field(default_factory=list)
    cross_view: dict[str, Any] | None = None
    cv_counts: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @classmethod
    def empty(cls, sensor: str, joints: tuple[str, ...]) -> Tally:
        return cls(sensor, joints, np.zeros((len(joints), N_CODES), dtype=np.int64),
                   cv_counts=np.zeros(len(joints), dtype=np.int64))

    def add(self, core: CleanResult, window: CleanResult) -> None:
        """Count one chunk: ``core`` its core's frames, ``window`` the whole window's result.
        Reason counts and leg swaps are the core's exactly; the phase counts of the window's
        summary (not kept per frame) are scaled by the core's share of the window's frames."""
        sk = core.skeletons
        for j in range(len(self.joints)):
            self.counts[j] += np.bincount(sk.reason[:, j], minlength=N_CODES)[:N_CODES]
        self.frames += sk.n_frames
        self.leg_swap_frames += int(((sk.correction & 2) != 0).sum())  # Correction.LEG_SWAP
        s = window.summary
        share = sk.n_frames / max(window.skeletons.n_frames, 1)
        self.phase_reinstated += round(share * int(s.get("phase_reinstated", 0)))
        self.phase_mirror_samples += round(share * int(s.get("phase_mirror_samples", 0)))
        self.phase_mirror_calls += round(share * int(s.get("phase_mirror_calls", 0)))
        self.subjects.append(s.get("subject", {}))
        if self.k is None and s.get("k"):
            self.k = dict(s["k"])
        self.warnings += [w for w in s.get("warnings", []) if w not in self.warnings]

    def add_cross_view(self, core: CleanResult, rule: np.ndarray, window: CleanResult) -> None:
        """Count one chunk's CROSS_VIEW calls and deciding rules (``rule``: int8 (n_core,
        n_joints), ``CrossViewInfo.rule`` of the core's frames) and merge the window's
        ``cross_view`` summary (thresholds; leg swaps scaled by the core's share)."""
        from kinlog.stages.clean.two_others import Rule

        f = core.skeletons.reason == Reason.CROSS_VIEW
        self.cv_counts += f.sum(axis=0)
        cv = window.summary.get("cross_view", {})
        if self.cross_view is None:
            self.cross_view = {"calls": 0, "leg_swap_frames": 0, "threshold_mm": dict(cv.get("threshold_mm", {})),
                               "not_judged": list(cv.get("not_judged", [])),
                               "rules": {rl.name.lower(): {"decided": 0, "calls": 0} for rl in Rule if rl != Rule.NONE}}
        share = core.skeletons.n_frames / max(window.skeletons.n_frames, 1)
        self.cross_view["calls"] += int(f.sum())
        self.cross_view["leg_swap_frames"] += round(share * int(cv.get("leg_swap_frames", 0)))
        judged_now = set(self.joints) - set(cv.get("not_judged", []))
        self.cross_view["not_judged"] = [j for j in self.cross_view["not_judged"] if j not in judged_now]
        for rl in Rule:
            if rl != Rule.NONE:
                d = self.cross_view["rules"][rl.name.lower()]
                d["decided"] += int((rule == rl).sum())
                d["calls"] += int((f & (rule == rl)).sum())

    def unusable(self, params: CleanParams) -> np.ndarray:
        """bool (n_joints,): the Table I rule over the session's counts (as ``_finish`` applies
        it to a whole session: before the cross-view pass)."""
        nj = len(self.joints)
        if not params.unusable:
            return np.zeros(nj, dtype=bool)
        if self.frames == 0:
            return np.ones(nj, dtype=bool)
        c = self.counts
        n_rep = c.sum(axis=1) - c[:, int(Reason.MISSING)]
        rejected = n_rep - c[:, int(Reason.OK)]
        min_pts = max(params.min_points, params.kmeans.k if params.kmeans.enabled else 1)
        return (rejected / np.maximum(n_rep, 1) > params.unusable_fraction) | (n_rep < min_pts)

    def joint_counts(self) -> dict[str, dict[str, int]]:
        """Per joint: counts by reason name, ``reported`` and ``rejected`` (the summary's ``joints``)."""
        out: dict[str, dict[str, int]] = {}
        for j, name in enumerate(self.joints):
            c = self.counts[j]
            d = {REASON_NAMES[i]: int(c[i]) for i in range(N_CODES) if c[i] and i in REASON_NAMES}
            d["rejected"] = int(c.sum() - c[Reason.OK] - c[Reason.MISSING])
            d["reported"] = int(c.sum() - c[Reason.MISSING])
            if self.cv_counts[j]:  # as cross_view_pass counts them: rejected, not re-reported
                d["cross_view"] = int(self.cv_counts[j])
                d["rejected"] += int(self.cv_counts[j])
            out[name] = d
        return out

    def summary(self, params: CleanParams, n_chunks: int) -> dict[str, Any]:
        """The sensor's summary in ``_finish``'s shape; ``subject`` is the first chunk's choice,
        with every chunk's chosen id under ``chunk_ids``; ``chunks``: how many chunks."""
        unusable = self.unusable(params)
        subject = dict(self.subjects[0]) if self.subjects else {}
        subject["chunk_ids"] = [int(s.get("chosen_id", 0)) for s in self.subjects]
        out: dict[str, Any] = {
            "sensor": self.sensor, "frames": self.frames, "subject": subject,
            "leg_swap_frames": self.leg_swap_frames, "phase_reinstated": self.phase_reinstated,
            "phase_mirror_samples": self.phase_mirror_samples, "phase_mirror_calls": self.phase_mirror_calls,
            "unusable": [self.joints[j] for j in np.flatnonzero(unusable)],
            "joints": self.joint_counts(), "k": self.k or {}, "warnings": list(self.warnings), "chunks": n_chunks,
        }
        if self.cross_view is not None:
            out["cross_view"] = self.cross_view
        return out


def with_unusable(res: CleanResult, unusable: np.ndarray) -> CleanResult:
    """``res`` with the session's unusable joints (bool (n_joints,)) invalid in every frame,
    reason UNUSABLE_JOINT, positions NaN (what ``_finish`` does to a whole session)."""
    sk = res.skeletons
    reason = sk.reason.copy()
    reason[:, unusable] = Reason.UNUSABLE_JOINT
    valid = reason == Reason.OK
    pos = np.where(rep3(valid), sk.positions, np.nan)
    return dataclasses.replace(res, skeletons=sk.with_(positions=pos, valid=valid, reason=reason),
                               unusable=unusable.copy())


def concat(parts: list[CleanResult], lo_ns: int, hi_ns: int) -> CleanResult:
    """One sensor's consecutive core results joined, cut to the frames with ``lo_ns <= t_ns <
    hi_ns`` (int64 ns); the clusters are dropped (per chunk, not per frame), the unusable flags
    and summary are the first part's."""
    sks = [p.skeletons for p in parts]
    t = np.concatenate([sk.t_ns for sk in sks])
    keep = (t >= lo_ns) & (t < hi_ns)

    def cat(arrs: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(arrs)[keep]

    sk = Skeletons.concat(sks).take(keep)
    raw = None if any(p.raw_positions is None for p in parts) else cat([p.raw_positions for p in parts])  # type: ignore[misc]
    inp = None if any(p.input_positions is None for p in parts) else cat([p.input_positions for p in parts])  # type: ignore[misc]
    return dataclasses.replace(parts[0], skeletons=sk, clusters=None, raw_positions=raw, input_positions=inp)
