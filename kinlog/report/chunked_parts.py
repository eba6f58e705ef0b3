"""The chunked report's chunks measured one at a time or in worker processes, folded in order.

Each chunk's part is what ``chunked_build._chunk`` accumulates from an empty state over that
chunk alone (its decimators keep every point); ``fold`` adds a part to the running state the
way ``_chunk`` would have added that chunk: every statistic combines once per chunk, in chunk
order, so the state after folding every part equals the state of today's loop bit for bit
(``Moments.empty() + m`` is ``m``; tests/report/test_report_workers.py compares them).

What a chunk's measures depend on besides its window, and how a part stays exact: the reference
sensor and joint set (taken from the first chunk that has them) and the files that failed to
read in an earlier chunk (not read again). A worker knows only its own earlier chunks, so a
part records what it used; when that is not what the parent's fold has reached (a file broke
in a chunk another worker read, or a window without the reference), the parent measures that
chunk again itself. Memory: a part is one chunk's accumulators plus its decimated points (a
few MB); the parent folds the parts as they arrive, in order.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import sys
from dataclasses import dataclass
from typing import Any

from kinlog.report.chunked import Reader, SquareSum
from kinlog.report.chunked_build import _chunk, _State
from kinlog.report.decimate import Decimator
from kinlog.report.workers import ordered_map
from kinlog.stages.chunks import Chunk


@dataclass
class Part:
    """One chunk's measures and what they were measured with."""

    st: _State
    broken_before: frozenset[str]  # files not read because an earlier chunk failed on them
    missing: list[str]  # what this chunk's reads added to ``Reader.missing``
    broken: set[str]  # files that failed in this chunk
    fused_method: str  # read_fused's method of this chunk ("" when not read)


def measure_part(reader: Reader, chunk: Chunk, sensors: list[str], params: dict[str, Any],
                 ref: str | None = None, js: Any = None) -> Part:
    """The part of ``chunk`` (``reader`` updated as today's loop updates it). ``ref`` / ``js``:
    the reference sensor and joint set already chosen (None: this chunk's own)."""
    before, n_missing = frozenset(reader.broken), len(reader.missing)
    reader.fused_method = ""
    st = _State(dec_points=sys.maxsize)
    st.ref, st.js = ref, js
    _chunk(st, reader.read(chunk), chunk, sensors, params)
    if st.truth_like is not None:  # only its poses, clocks and joint count are used: do not ship the window
        t = st.truth_like
        st.truth_like = dataclasses.replace(t, t_ns=t.t_ns[:0], world=t.world[:0], faults={}, frame_faults={},
                                            true_t_ns={}, host_t_ns={})
    return Part(st, before, reader.missing[n_missing:], set(reader.broken) - before, reader.fused_method)


def _decimator(dec: Decimator | None, part: Decimator | None, points: int) -> Decimator | None:
    if part is None:
        return dec
    if dec is None:
        dec = Decimator(list(part.names), points)
    dec.add(part.t_ns, part.values)
    return dec


def _extend(d: dict[str, list[Any]], part: dict[str, list[Any]]) -> None:
    for k, v in part.items():
        d.setdefault(k, []).extend(v)


def fold(st: _State, p: _State) -> None:
    """Add the part ``p`` (the next chunk's, from an empty state) to ``st`` as ``_chunk`` adds a chunk."""
    st.ref = st.ref if st.ref is not None else p.ref
    st.js = st.js if st.js is not None else p.js
    for name, acc in p.series.items():
        if name in st.series:
            st.series[name].merge(acc)
        else:
            st.series[name] = dataclasses.replace(acc, dec=None, dec_points=st.dec_points)
            st.series[name].dec = _decimator(None, acc.dec, st.dec_points)
    for s, o in p.outliers.items():
        prev = st.outliers.get(s)
        st.outliers[s] = o if prev is None else [prev[0] + o[0], prev[1] + o[1], prev[2] | o[2]]
    for key, sq in p.rmse.items():
        st.rmse.setdefault(key, SquareSum()).merge(sq)
    for key, why in p.rmse_null.items():
        st.rmse_null.setdefault(key, why)
    for s, sc in p.scores.items():
        prev = st.scores.get(s)
        st.scores[s] = sc if prev is None else [a + c for a, c in zip(prev, sc, strict=True)]
    for s, why in p.score_null.items():
        st.score_null.setdefault(s, why)
    for m, sums in p.loo.items():
        mine = st.loo.setdefault(m, {})
        for s, sq in sums.items():
            mine.setdefault(s, SquareSum()).merge(sq)
    for m, whys in p.loo_why.items():
        for s, why in whys.items():
            st.loo_why.setdefault(m, {}).setdefault(s, why)
    _extend(st.stamps.host, p.stamps.host)
    _extend(st.stamps.true, p.stamps.true)
    _extend(st.stamps.clean, p.stamps.clean)
    st.weights = _decimator(st.weights, p.weights, st.dec_points)
    st.truth_like = p.truth_like if p.truth_like is not None else st.truth_like
    st.fused_frames += p.fused_frames
    if p.fused_t:
        st.fused_t = [st.fused_t[0] if st.fused_t else p.fused_t[0], p.fused_t[1]]
    st.seen |= p.seen


def _exact(st: _State, reader: Reader, part: Part) -> bool:
    """Whether ``part`` was measured with what today's loop would have used at its chunk."""
    return (part.broken_before == frozenset(reader.broken) and (st.ref is None or part.st.ref == st.ref)
            and (st.js is None or part.st.js == st.js))


def _worker_part(reader: Reader, chunks: list[Chunk], sensors: list[str], params: dict[str, Any], k: int) -> Part:
    # in a forked worker: its copy of ``reader`` keeps the failures of the chunks it read
    return measure_part(reader, chunks[k], sensors, params)


def measure_chunks(st: _State, reader: Reader, chunks: list[Chunk], sensors: list[str], params: dict[str, Any],
                   workers: int) -> None:
    """Accumulate every chunk into ``st`` (``reader``'s missing files and fused method updated):
    today's loop with one worker, else the parts measured in ``workers`` processes and folded."""
    if workers <= 1 or len(chunks) < 2:
        for chunk in chunks:
            _chunk(st, reader.read(chunk), chunk, sensors, params)
        return

    reader.open_all()  # checked here once, not in each worker
    one = functools.partial(_worker_part, reader, chunks, sensors, params)
    for k, part in enumerate(ordered_map(one, len(chunks), workers)):
        if not _exact(st, reader, part):
            again = copy.copy(reader)
            again.broken, again.missing = set(reader.broken), []
            part = measure_part(again, chunks[k], sensors, params, st.ref, st.js)
        fold(st, part.st)
        reader.missing.extend(part.missing)
        reader.broken |= part.broken
        reader.fused_method = part.fused_method or reader.fused_method
