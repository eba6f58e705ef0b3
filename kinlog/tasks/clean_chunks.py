"""The clean stage's I/O loop over a session longer than one chunk (``CleanParams.chunk_s``).

Pass 1, chunk by chunk: read the chunk's window of raw.mcap (core plus ``CLEAN_OVERLAP_S`` each
side), clean it (:mod:`kinlog.stages.clean.chunked`: everything but the Table I rule), keep the
core's frames in a spill file (a temporary directory beside the output, removed at the end)
and count them. Then the session's unusable joints from the counts. Pass 2, chunk by chunk:
load the core (and, for the cross-view pass, the neighbouring cores' frames within its
overlap), apply the unusable joints, run the cross-view pass, write the core to clean.mcap
and clean.rrd. In memory: the cores the cross-view window touches (three while the overlap
is shorter than a chunk), one without the pass.
"""

from __future__ import annotations

import dataclasses
import pickle
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.io import McapOut, Recording, codec, read_raw
from kinlog.joints import KINECT_V2, JointSet
from kinlog.stages.chunks import Chunk, plan_chunks
from kinlog.stages.clean import CleanParams, CleanResult, clean_session, cross_view_pass
from kinlog.stages.clean.chunked import Tally, concat, core_of, window_params, with_unusable
from kinlog.types import Calibration, RawBodies

# seconds read before and after each core: the temporal windows (velocity, the leg swap's
# continuity) need a few frames; two seconds also give the phase templates and K-means a
# margin of data around the core
CLEAN_OVERLAP_S = 2.0


def session_span(rec: Recording, sensors: list[str]) -> tuple[int, int]:
    """(first, last) log time, ns, over the raw body channels of ``sensors``."""
    chans = [rec.channels[codec.raw_topic(s)] for s in sensors]
    return min(c.start_ns for c in chans), max(c.end_ns for c in chans)


def chunk_plan(rec: Recording, sensors: list[str], params: CleanParams) -> list[Chunk]:
    """The clean stage's chunks of ``rec``: one chunk when no sensor's own recording is longer
    than ``chunk_s`` (host clocks far apart make the session's log-time span long while each
    sensor's data, and the memory it needs, stays short: such a session is cleaned whole, as
    before chunking existed)."""
    if not sensors:
        return plan_chunks(0, 0, 0.0)
    start, end = session_span(rec, sensors)
    chans = [rec.channels[codec.raw_topic(s)] for s in sensors]
    longest = max(c.end_ns + 1 - c.start_ns for c in chans)
    if longest <= int(round(params.chunk_s * 1e9)):
        return plan_chunks(start, end, 0.0)
    return plan_chunks(start, end, params.chunk_s, lead_s=CLEAN_OVERLAP_S, trail_s=CLEAN_OVERLAP_S)


def empty_raw(sensor: str, joint_set: JointSet = KINECT_V2) -> RawBodies:
    """A sensor's series with no frames (in its own joint set)."""
    z = np.zeros(0, dtype=np.int64)
    return RawBodies(sensor, z, z.copy(), np.zeros(0, dtype=np.int16), np.zeros((0, 0), dtype=np.uint64),
                     np.zeros((0, 0, len(joint_set), 3)), np.zeros((0, 0, len(joint_set)), dtype=np.uint8), joint_set)


def joint_sets(rec: Recording, sensors: list[str]) -> dict[str, JointSet]:
    """Each sensor's joint set, from its first frame (one small read per sensor)."""
    out = {}
    for s in sensors:
        t0 = rec.channels[codec.raw_topic(s)].start_ns
        out[s] = read_raw(rec, [s], window=(t0, t0 + 1))[s].joint_set
    return out


def cross_view_overlap_s(cals: dict[str, Calibration], span_s: float) -> float:
    """Seconds the cross-view pass needs around a core: its window of frames and the
    resampling's brackets (``CLEAN_OVERLAP_S``) plus the largest clock difference between the
    sensors over the session (offset and drift)."""
    worst = max((abs(c.clock_offset_ns) * 1e-9 + abs(c.clock_drift) * span_s for c in cals.values()), default=0.0)
    return CLEAN_OVERLAP_S + 2.0 * worst


class Spill:
    """Per-chunk core results on disk (pickles in a private temporary directory)."""

    def __init__(self, near: Path) -> None:
        self._dir = tempfile.TemporaryDirectory(prefix=".clean-chunks-", dir=near)
        self.path = Path(self._dir.name)

    def put(self, i: int, results: dict[str, CleanResult]) -> None:
        with open(self.path / f"{i}.pkl", "wb") as f:
            pickle.dump(results, f, protocol=pickle.HIGHEST_PROTOCOL)

    def get(self, i: int) -> dict[str, CleanResult]:
        with open(self.path / f"{i}.pkl", "rb") as f:
            out: dict[str, CleanResult] = pickle.load(f)  # our own file, written above
            return out

    def close(self) -> None:
        self._dir.cleanup()


def _window_raws(rec: Recording, live: list[str], empty: dict[str, RawBodies],
                 chunk: Chunk) -> dict[str, RawBodies]:
    """Every sensor's raw frames in the chunk's window (``empty[s]`` for sensor ``s`` without
    frames there, or without frames at all: not in ``live``); in ``empty``'s order."""
    raws = read_raw(rec, live, window=chunk.window) if live else {}
    return {s: raws[s] if s in raws and raws[s].n_frames else e for s, e in empty.items()}


def first_pass(rec: Recording, live: list[str], empty: dict[str, RawBodies], params: CleanParams,
               chunks: list[Chunk], spill: Spill, *, views: bool) -> dict[str, Tally]:
    """Clean every chunk's window, spill its core, count it; the sensors' tallies. ``views``:
    keep what only the .rrd shows (the raw positions; the judged ones of the first chunk, for
    its Fig. 5a), else spill without them."""
    wp = window_params(params)
    tallies: dict[str, Tally] = {}
    for ch in chunks:
        raws = _window_raws(rec, live, empty, ch)
        results = clean_session(raws, wp)
        cores = {}
        for s, res in results.items():
            core = core_of(res, ch.core_slice(res.skeletons.t_ns))
            tallies.setdefault(s, Tally.empty(s, tuple(res.skeletons.joint_set.joints))).add(core, res)
            cores[s] = dataclasses.replace(core, raw_positions=core.raw_positions if views else None,
                                           input_positions=core.input_positions if views and ch.index == 0 else None)
        spill.put(ch.index, cores)
        del raws, results
    return tallies


def second_pass(chunks: list[Chunk], spill: Spill, tallies: dict[str, Tally], params: CleanParams,
                cals: dict[str, Calibration] | None) -> Iterator[dict[str, CleanResult]]:
    """Each chunk's final core results (unusable joints applied, cross-view pass run when
    ``cals`` is given), in chunk order."""
    unusable = {s: t.unusable(params) for s, t in tallies.items()}
    span_s = (chunks[-1].stop_ns - chunks[0].start_ns) * 1e-9
    ov = int(round(cross_view_overlap_s(cals, span_s) * 1e9)) if cals is not None else 0
    loaded: dict[int, dict[str, CleanResult]] = {}
    for ch in chunks:
        lo, hi = ch.start_ns - ov, ch.stop_ns + ov
        # the cores the window [lo, hi) touches (just this one without the cross-view pass)
        need = [c.index for c in chunks if c.index == ch.index or (cals is not None and c.stop_ns > lo
                                                                      and c.start_ns < hi)]
        for i in [k for k in loaded if k not in need]:
            del loaded[i]
        for i in need:
            if i not in loaded:
                loaded[i] = {s: with_unusable(r, unusable[s]) for s, r in spill.get(i).items()}
        if cals is None:
            yield loaded[ch.index]
            continue
        window = {s: concat([loaded[i][s] for i in need], lo, hi) for s in loaded[ch.index]}
        live = {s: r for s, r in window.items() if r.skeletons.n_frames}
        updated, info = cross_view_pass(live, cals, params.cross_view) if live else ({}, {})
        out = {}
        for s, r in window.items():
            u = updated.get(s, r)
            sl = ch.core_slice(u.skeletons.t_ns)
            core = dataclasses.replace(core_of(u, sl), clusters=loaded[ch.index][s].clusters)
            if s in updated:
                tallies[s].add_cross_view(core, info[s].rule[sl], u)
            out[s] = core
        yield out


def run_chunks(rec: Recording, live: list[str], empty: dict[str, RawBodies], params: CleanParams,
               chunks: list[Chunk], cals: dict[str, Calibration] | None, out: McapOut,
               rrd: Any | None) -> dict[str, dict[str, Any]]:
    """Both passes over the sensors of ``empty`` (each one's series without frames; ``live``:
    those with frames in the file); each chunk's cores written to ``out`` (and logged to ``rrd``, a
    ``viz.clean.CleanRrd``) in chunk order. Returns sensor -> summary."""
    spill = Spill(Path(out.path).parent)
    try:
        tallies = first_pass(rec, live, empty, params, chunks, spill, views=rrd is not None)
        for cores in second_pass(chunks, spill, tallies, params, cals):
            for res in cores.values():
                if res.skeletons.n_frames:
                    out.write_skeletons("clean", res.skeletons)
            if rrd is not None:
                rrd.log_chunk(cores)
    finally:
        spill.close()
    return {s: tallies[s].summary(params, len(chunks)) for s in empty}
