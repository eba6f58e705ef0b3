"""Time chunks of a long session: the one plan every chunked stage, report and .rrd writer uses.

A session is cut into consecutive *cores* of ``chunk_s`` seconds of log time; each chunk is
read with ``lead_s`` before and ``trail_s`` after its core (the overlap a window, a filter or a
smoother needs), computed, and only its core's frames are kept. The cores tile the session
exactly: every frame belongs to the core of exactly one chunk. ``chunk_s = 0`` (or a session
no longer than ``chunk_s``) is one chunk holding the whole session, so short sessions are
computed exactly as before chunking existed.

Times are int64 nanoseconds of log time (the recording's ``t_ns``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.errors import ParameterError

# Clocks further apart than this (s) - sensors' first timestamps, or host clocks against the
# reference timeline - mean a window of log time does not hold the same moments in every
# file: such a session is processed whole (align, report).
FAR_CLOCKS_S = 10.0


@dataclass(frozen=True)
class Chunk:
    """One time chunk.

    Attributes:
        index: 0-based position in the plan.
        start_ns, stop_ns: the core, ``[start_ns, stop_ns)``; the frames this chunk owns.
        read_start_ns, read_stop_ns: what to read, ``[read_start_ns, read_stop_ns)``: the core
            plus the lead before and the trail after (clipped to nothing beyond the session).
    """

    index: int
    start_ns: int
    stop_ns: int
    read_start_ns: int
    read_stop_ns: int

    @property
    def window(self) -> tuple[int, int]:
        """``(read_start_ns, read_stop_ns)``: the ``window`` argument of kinlog.io's readers."""
        return self.read_start_ns, self.read_stop_ns

    def core(self, t_ns: np.ndarray) -> np.ndarray:
        """bool (n,): which of the times ``t_ns`` (int64 ns) are in this chunk's core."""
        t = np.asarray(t_ns, dtype=np.int64)
        return (t >= self.start_ns) & (t < self.stop_ns)

    def core_slice(self, t_ns: np.ndarray) -> slice:
        """The core's frames of a sorted time axis ``t_ns`` (int64 ns) as a slice."""
        t = np.asarray(t_ns, dtype=np.int64)
        return slice(int(np.searchsorted(t, self.start_ns, "left")), int(np.searchsorted(t, self.stop_ns, "left")))


def plan_chunks(start_ns: int, end_ns: int, chunk_s: float, *, lead_s: float = 0.0,
                trail_s: float = 0.0) -> list[Chunk]:
    """The chunks of a session whose frames lie in ``[start_ns, end_ns]`` (both inclusive).

    chunk_s: core length in seconds; 0 means one chunk (the whole session). lead_s, trail_s:
    overlap read before and after each core, seconds (>= 0). The last core ends one ns after
    ``end_ns`` so the last frame is owned; a remainder shorter than half a chunk is merged into
    the chunk before it (no chunk is much shorter than ``chunk_s``). Raises ParameterError for a
    negative or non-finite length, or ``end_ns < start_ns``.
    """
    for name, v in (("chunk_s", chunk_s), ("lead_s", lead_s), ("trail_s", trail_s)):
        if not np.isfinite(v) or v < 0:
            raise ParameterError(f"{name} = {v}: must be a finite number of seconds >= 0")
    start, end = int(start_ns), int(end_ns) + 1
    if end <= start:
        raise ParameterError(f"chunk plan: the session ends ({end_ns}) before it starts ({start_ns})")
    step = int(round(chunk_s * 1e9))
    lead, trail = int(round(lead_s * 1e9)), int(round(trail_s * 1e9))
    if step <= 0 or end - start <= step:
        bounds = [start, end]
    else:
        bounds = list(range(start, end, step)) + [end]
        if len(bounds) > 2 and bounds[-1] - bounds[-2] < step // 2:
            del bounds[-2]
    return [Chunk(i, a, b, max(start, a - lead), min(end, b + trail))
            for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True))]
