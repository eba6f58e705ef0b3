"""``average``: the plain mean of the valid sensors (the paper's AF)."""

from __future__ import annotations

from kinlog.stages.fuse.builtin.base import WeightedMethod
from kinlog.stages.fuse.params import FuseParams


class Average(WeightedMethod):
    """Equal weights over the sensors valid at each frame and joint (every default of
    :class:`WeightedMethod`)."""

    def overlap(self, p: FuseParams) -> tuple[int, int] | None:
        """Frame-local: no overlap."""
        return (0, 0)
