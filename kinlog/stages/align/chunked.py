"""Align a long session in time chunks with bounded memory (``AlignParams.chunk_s``).

:class:`ChunkedAlign` first estimates what holds for the whole session - the reference, the
mirroring, the clocks and the rigid transforms - from passes that keep only what the
estimators need (:mod:`.chunked_estimate`), then :meth:`ChunkedAlign.chunks` applies them one
chunk at a time: read the chunk's frames with the overlap the interpolation and the leg-swap
consensus need, resample onto the reference's frames of the core, fix the leg swaps against
the other sensors' consensus, transform into the reference frame, and hand the core over (the
caller writes it before the next chunk is read). :meth:`ChunkedAlign.result` gives the
calibrations and the summary once every chunk was applied.

Given the clocks and transforms (a re-align with a session's own calibrations) this is exactly
the whole-session computation: resampling and the leg-swap consensus are local in time. What
is estimated differs within the tolerances stated in docs/align.md ("Long sessions").
Positions in metres, times int64 ns; ``sensors`` lists the reference first.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from kinlog.stages.align.chunked_estimate import (
    Source,
    choose,
    estimate_clocks,
    fit_subsample,
    oriented,
    read_window,
    refit_after_leg_swaps,
    resample_onto,
    subsample,
)
from kinlog.stages.align.params import AlignParams
from kinlog.stages.align.result import AlignResult, Decisions, Tally, residuals, summarize
from kinlog.stages.align.session import (
    _absolute_facing,
    _check_inputs,
    _given_transforms,
    _leg_swaps_round,
    _relative_facing,
)
from kinlog.stages.align.transforms import fit_all, transformed
from kinlog.stages.chunks import FAR_CLOCKS_S, Chunk, plan_chunks
from kinlog.types import Calibration, Skeletons

__all__ = ["ChunkOut", "ChunkedAlign", "Source"]


@dataclass(frozen=True, eq=False)
class ChunkOut:
    """One applied chunk.

    Attributes:
        chunk: the chunk (its core is what this holds).
        aligned: sensor -> Skeletons of the core's reference frames, in the reference frame.
        residual_rms_m: sensor -> float64 (n_core_frames,), per-frame RMS distance to the
            reference over the joints valid in both, m (NaN where none).
    """

    chunk: Chunk
    aligned: dict[str, Skeletons]
    residual_rms_m: dict[str, np.ndarray]


class ChunkedAlign:
    """A long session's alignment, estimated on construction, applied chunk by chunk.

    src: the session's cleaned skeletons by time window; params, calibrations,
    use_calibration_clocks: as :func:`kinlog.stages.align.align_session`. Raises what it raises.

    Attributes (after construction): reference, sensors (the reference first), joint_set,
    choice, clocks, transforms, level_positions (float64 (n, n_joints, 3) per sensor: a subsample of the aligned
    joints in the reference frame, for the viewers' levelling).
    """

    def __init__(self, src: Source, params: AlignParams, calibrations: dict[str, Calibration] | None = None, *,
                 use_calibration_clocks: bool = False) -> None:
        self.src = src
        plan = plan_chunks(src.start_ns, src.end_ns, params.chunk_s)
        sub = subsample(src, plan)
        self.choice = choose(sub, params.reference, calibrations)
        params = dataclasses.replace(params, reference=self.choice.name)
        _check_inputs(sub.frames, params)
        self.params = params
        self.reference = ref = params.reference
        self.given, given_method = _given_transforms(sub.frames, ref, calibrations)
        self.sensors = sensors = sorted(sub.frames, key=lambda s: (s != ref, s))
        self.joint_set = sub.frames[ref].joint_set
        _native, self.scores, self.mirrored = _absolute_facing(sub.frames, sensors, params.facing)
        del _native
        self.t_ns = sub.t_ns
        sub.frames.clear()
        self.clocks = estimate_clocks(src, sensors, self.mirrored, params, calibrations, use_calibration_clocks,
                                      self.t_ns)
        self.plan = plan
        rs = fit_subsample(src, plan, sensors, self.mirrored, self.clocks, params.resample.max_gap_s,
                           src.n_frames.get(ref, self.t_ns[ref].size))
        self.relation = _relative_facing(dict(rs), rs, sensors, self.scores, self.mirrored, params, self.given)
        fitted = fit_all(rs, ref, sensors, params.rigid, self.given, given_method)
        self.transforms, self.fits, self.methods = refit_after_leg_swaps(rs, sensors, fitted, params, self.given,
                                                                         given_method)
        self.level_positions = [transformed(rs.pop(s), self.transforms[s], ref).positions for s in sensors]
        self.leg_swaps = {s: np.zeros(self.t_ns[s].size, dtype=bool) for s in sensors}
        self.tallies = {s: Tally() for s in sensors}

    def lead_s(self) -> float:
        """Seconds read beyond a core on each side: the interpolation's gap, grown by the
        leg-swap rounds (each round's consensus reaches one gap further on either side)."""
        return self.params.resample.max_gap_s * (2 * self.params.facing.leg_swap_rounds + 3) + 0.2

    def chunks(self) -> Iterator[ChunkOut]:
        """Each chunk applied, in time order (consume each before asking for the next)."""
        for ch in self.plan:
            yield self._apply(ch)

    def _apply(self, ch: Chunk) -> ChunkOut:
        """One chunk: read, orient, resample, fix leg swaps, transform; tallies the core."""
        ref, sensors, p = self.reference, self.sensors, self.params
        gap = p.resample.max_gap_s
        raw = self.src.read(read_window(ch, self.clocks, sensors, self.lead_s()))
        native = oriented(raw, self.mirrored)
        ref_t = native[ref].t_ns
        rs = {s: resample_onto(native[s], ref_t, self.clocks[s], gap, exact=(s == ref)) for s in sensors}
        legs = {s: np.zeros(native[s].n_frames, dtype=bool) for s in sensors}
        rounds = p.facing.leg_swap_rounds if p.facing.detect_leg_swaps and len(sensors) >= 3 else 0
        t0 = int(self.t_ns[ref][0])
        for _ in range(rounds):
            if ref_t.size == 0 or not _leg_swaps_round(native, rs, sensors, self.transforms, self.clocks, p, legs, t0):
                break
            rs = {s: resample_onto(native[s], ref_t, self.clocks[s], gap, exact=(s == ref)) for s in sensors}
        core = ch.core_slice(ref_t)
        aligned = {s: transformed(rs.pop(s).take(core), self.transforms[s], ref) for s in sensors}
        resid: dict[str, np.ndarray] = {}
        for s in sensors:
            _rms_j, resid[s], _ok = residuals(aligned[s], aligned[ref])
            own = ch.core(np.rint(self.clocks[s].to_reference(native[s].t_ns)).astype(np.int64))
            idx = np.searchsorted(self.t_ns[s], native[s].t_ns[own])
            self.leg_swaps[s][idx] = legs[s][own]
            self.tallies[s].add(raw[s].take(ch.core_slice(raw[s].t_ns)), aligned[s], resid[s])
            self.tallies[s].add_joints(aligned[s], aligned[ref])
        return ChunkOut(ch, aligned, resid)

    def result(self) -> AlignResult:
        """Calibrations and summary (after every chunk was applied); ``aligned`` and
        ``residual_rms_m`` are empty (they went out chunk by chunk)."""
        dec = Decisions(scores=self.scores, mirrored=self.mirrored, relation=self.relation, clocks=self.clocks,
                        transforms=self.transforms, fits=self.fits, methods=self.methods, leg_swaps=self.leg_swaps)
        rms = {s: t.rms_joints() for s, t in self.tallies.items()}
        calibs, summary = summarize(self.sensors, self.t_ns, self.tallies, rms, self.choice,
                                    self.params.resample.max_gap_s, dec)
        summary["chunks"] = {"chunk_s": self.params.chunk_s, "n_chunks": len(self.plan)}
        return AlignResult(aligned={}, calibrations=calibs, reference=self.reference, summary=summary,
                           clocks=self.clocks, leg_swaps=self.leg_swaps, mirror_scores=self.scores,
                           native_t_ns=self.t_ns)


def is_chunked(starts_ns: dict[str, int], ends_ns: dict[str, int], chunk_s: float) -> bool:
    """Whether a session whose sensors' timestamps span [starts_ns[s], ends_ns[s]] (int ns,
    log time) is aligned in more than one chunk. Not when the sensors' first timestamps lie
    more than ``FAR_CLOCKS_S`` apart: their clocks are far apart (device clocks, PCs
    without NTP), so a chunk of log time would not hold the same moments of every sensor;
    such a session is aligned whole (memory then grows with its length)."""
    if not starts_ns or chunk_s <= 0:
        return False
    if (max(starts_ns.values()) - min(starts_ns.values())) / 1e9 > FAR_CLOCKS_S:
        return False
    return len(plan_chunks(min(starts_ns.values()), max(ends_ns.values()), chunk_s)) > 1
