"""What a chunked fusion hands from one time chunk to the next.

A session fused in chunks (:mod:`kinlog.stages.fuse.chunked`) is read a chunk at a time with
the overlap each method declares (``FusionMethod.overlap``). What a method accumulates from
the session start (the paper's AWF running moments, the Kalman filter's state, the smoother's
running mean fused variance) cannot come from a finite overlap: it is carried instead, as small
per-sensor/per-joint state (never per frame of the session), in a :class:`Carry` the chunk
driver passes from one chunk to the next through ``Stacked.carry``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(eq=False)
class Carry:
    """The state one chunk hands to the next.

    Attributes:
        start: index in the session of the chunk's first frame (0 = the session's first), so
            that block-aligned updates (``update_every``, ``r_every_frames``) keep the phase of
            a whole-session run.
        core: the chunk's own frames (a slice of its frame axis): counts (the floored
            variances) are taken over them only, so chunk sums add up to the session's.
        prev: what the previous chunk handed on, by key (empty for the first chunk).
        next: what this chunk hands on, filled by the methods (the driver makes it the next
            chunk's ``prev``).
    """

    start: int = 0
    core: slice = field(default_factory=lambda: slice(None))
    prev: dict[str, Any] = field(default_factory=dict)
    next: dict[str, Any] = field(default_factory=dict)
