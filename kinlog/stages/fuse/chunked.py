"""Fusing a long session in time chunks with bounded memory (``FuseParams.chunk_s``).

The session is cut by :func:`kinlog.stages.chunks.plan_chunks`; each chunk is read with the
lead and trail its method declares (``FusionMethod.overlap``, in frames, turned into seconds
at the session's frame rate and checked against the frames actually read: a chunk short of
frames, e.g. after dropped frames, is read again with a longer overlap), fused, and only its
core frames are kept. What a method accumulates from the session start (the paper's AWF
running moments, the Kalman filter, the smoother's running mean ``r``) is carried from chunk
to chunk (:class:`~kinlog.stages.fuse.carry.Carry`); windows (pairwise variances, the
smoother, the bone-length means) are recomputed over the overlap. The chunks' frames therefore
equal a whole-session run's up to the rounding of the window sums (their running sums start
at the chunk, not at the session start): 1e-9 m is tested for every built-in method.

A method that declares no overlap is fused over the whole session (one chunk).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np

from kinlog.stages.chunks import Chunk, plan_chunks
from kinlog.stages.fuse import registry
from kinlog.stages.fuse.carry import Carry
from kinlog.stages.fuse.core import FuseResult, fuse_stacked, stack
from kinlog.stages.fuse.params import FuseParams
from kinlog.types import Skeletons

log = logging.getLogger(__name__)

Reader = Callable[[tuple[int, int]], dict[str, Skeletons]]


def fuse_plan(start_ns: int, end_ns: int, p: FuseParams, rate_hz: float) -> list[Chunk]:
    """The chunks of a session whose frames lie in ``[start_ns, end_ns]`` (int64 ns), with the
    overlap of ``p.method`` at ``rate_hz`` frames per second (a few frames' margin). One chunk
    when ``p.chunk_s`` is 0, the session is no longer, or the method declares no overlap."""
    ov = registry.overlap(p.method, p)
    if ov is None:
        return plan_chunks(start_ns, end_ns, 0.0)
    lead, trail = (_seconds(n, rate_hz) for n in ov)
    return plan_chunks(start_ns, end_ns, p.chunk_s, lead_s=lead, trail_s=trail)


def _seconds(frames: int, rate_hz: float) -> float:
    return 0.0 if frames <= 0 else (frames + 2) / max(rate_hz, 1e-3) * 1.05


def fuse_chunks(read: Reader, plan: list[Chunk], p: FuseParams, session: tuple[int, int]
                ) -> Iterator[tuple[dict[str, Skeletons], FuseResult]]:
    """Fuse the chunks of ``plan`` in order: ``read(window)`` gives the aligned sensors logged
    in ``window`` = [start_ns, stop_ns); yields (that chunk's aligned input, the FuseResult of its
    core frames, summary of the core). ``session``: (first, last) frame time (ns), inclusive.
    Chunks without frames are skipped. Raises what :func:`fuse` raises."""
    prev: dict[str, Any] = {}
    for aligned, start, core in read_chunks(read, plan, registry.overlap(p.method, p) or (0, 0), session):
        carry = Carry(start=start, core=core, prev=prev)
        res = fuse_stacked(replace(stack(aligned), carry=carry), p)
        prev = carry.next
        yield aligned, res


def read_chunks(read: Reader, plan: list[Chunk], overlap: tuple[int, int], session: tuple[int, int]
                ) -> Iterator[tuple[dict[str, Skeletons], int, slice]]:
    """The chunks of ``plan`` read in order with at least ``overlap`` = (lead, trail) frames
    where the session has them: (aligned sensors, session index of their first frame, the core's
    frames); chunks without core frames are skipped."""
    lead, trail = overlap
    start = 0  # session index of the chunk's first frame
    before: tuple[int, np.ndarray, int] | None = None  # the previous chunk's start, times, read start
    for ch in plan:
        # a read never starts before the previous chunk's: its times give the session index
        floor_ns = session[0] if before is None else before[2]
        aligned, t, ch = _read_enough(read, replace(ch, read_start_ns=max(ch.read_start_ns, floor_ns)), lead,
                                      trail, session, floor_ns)
        if before is not None:
            start = before[0] + int(np.searchsorted(before[1], ch.read_start_ns, "left"))
        before = (start, t, ch.read_start_ns)
        core = ch.core_slice(t)
        if core.stop > core.start:
            yield aligned, start, core


def _read_enough(read: Reader, ch: Chunk, lead: int, trail: int, session: tuple[int, int], floor_ns: int
                 ) -> tuple[dict[str, Skeletons], np.ndarray, Chunk]:
    """Read a chunk; while it holds fewer than ``lead`` frames before its core (or ``trail``
    after) and the session has more, read it again with twice the overlap."""
    for _ in range(8):
        aligned = read(ch.window)
        t = np.asarray(next(iter(aligned.values())).t_ns, dtype=np.int64)
        core = ch.core_slice(t)
        short_lead = core.start < lead and ch.read_start_ns > floor_ns
        short_trail = t.size - core.stop < trail and ch.read_stop_ns <= session[1]
        if not (short_lead or short_trail):
            break
        lo = ch.start_ns - 2 * (ch.start_ns - ch.read_start_ns) - 1 if short_lead else ch.read_start_ns
        hi = ch.stop_ns + 2 * (ch.read_stop_ns - ch.stop_ns) + 1 if short_trail else ch.read_stop_ns
        ch = replace(ch, read_start_ns=max(lo, floor_ns), read_stop_ns=min(hi, session[1] + 1))
        log.info("fuse chunk %d: too few overlap frames, read again as [%d, %d)", ch.index, *ch.window)
    return aligned, t, ch


class SummarySum:
    """The fuse summary of a session from its chunks' summaries (counts added, means weighted
    by what they are means of); ``result()`` has the keys of a whole-session summary."""

    def __init__(self) -> None:
        self._out: dict[str, Any] | None = None
        self._ok = 0
        self._w: dict[str, float] = {}
        self._size = 0

    def add(self, s: dict[str, Any]) -> None:
        """Add one chunk's (core) summary."""
        # joint-frames: the joint count is the length of a per-joint list
        size = s["n_frames"] * len(next(iter(s["cross_view"]["rejected_by_joint"].values()), []))
        self._size += size
        self._ok += int(round(s["coverage"] * size))
        for k, v in s["mean_weight"].items():
            self._w[k] = self._w.get(k, 0.0) + v * s["used_joint_frames"][k]
        if self._out is None:
            self._out = {**s, "cross_view": {**s["cross_view"], "rejected": dict(s["cross_view"]["rejected"]),
                                             "rejected_by_joint": {k: list(v) for k, v in
                                                                   s["cross_view"]["rejected_by_joint"].items()}},
                         "used_joint_frames": dict(s["used_joint_frames"])}
            return
        o = self._out
        for key in ("n_frames", "missing_joint_frames", "floored"):
            o[key] += s[key]
        cv, ocv = s["cross_view"], o["cross_view"]
        ocv["ambiguous"] += cv["ambiguous"]
        for k in cv["rejected"]:
            ocv["rejected"][k] += cv["rejected"][k]
            ocv["rejected_by_joint"][k] = [a + b for a, b in zip(ocv["rejected_by_joint"][k],
                                                                 cv["rejected_by_joint"][k], strict=True)]
        for k in s["used_joint_frames"]:
            o["used_joint_frames"][k] += s["used_joint_frames"][k]

    def result(self) -> dict[str, Any]:
        """The session's summary (empty dict when no chunk had frames)."""
        if self._out is None:
            return {}
        o = dict(self._out)
        o["coverage"] = self._ok / self._size if self._size else 0.0
        used = o["used_joint_frames"]
        o["mean_weight"] = {k: self._w[k] / used[k] if used[k] else 0.0 for k in used}
        return o
