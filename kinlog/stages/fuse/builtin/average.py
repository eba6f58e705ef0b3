"""``average``: the plain mean of the valid sensors (the paper's AF)."""

from __future__ import annotations

from kinlog.stages.fuse.builtin.base import WeightedMethod


class Average(WeightedMethod):
    """Equal weights over the sensors valid at each frame and joint (every default of
    :class:`WeightedMethod`)."""
