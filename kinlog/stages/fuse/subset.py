"""What a leave-one-out fusion shares with the other leave-one-out fusions of one session.

The fusions without each sensor (:func:`kinlog.stages.fuse.loo.fuse_leave_one_out`) fuse
subsets of one stack of sensors. A method whose per-sensor and per-pair terms do not depend on
which other sensors are fused (the paper's AWF running sums; the pairwise differences before
the cross-view check) computes them once over all sensors and takes each subset's entries: the
same floats as computing them on the subset. The :class:`Subset` says which sensors of the full
stack a ``Stacked`` holds and keeps what its methods computed on the full stack.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(eq=False)
class Subset:
    """Set on a ``Stacked`` that holds some of the sensors of a bigger stack.

    Attributes:
        full: the ``Stacked`` of all the sensors (no carry).
        keep: intp (k,), ascending: the indices in ``full.sensors`` of this stack's sensors.
        cache: what the methods computed on ``full``, by key; shared by every subset of it.
    """

    full: Any
    keep: np.ndarray
    cache: dict[str, Any] = field(default_factory=dict)

    def pair_index(self) -> np.ndarray:
        """intp (k (k - 1) / 2,): the indices in the full stack's pairs (``methods.pairs``) of
        this stack's pairs, in this stack's pair order (both are sensor pairs a < b in
        lexicographic order, and ``keep`` ascends)."""
        n = len(self.full.sensors)
        a, b = np.triu_indices(n, k=1)
        kept = np.zeros(n, bool)
        kept[self.keep] = True
        return np.nonzero(kept[a] & kept[b])[0]
