"""Bounded-size min/max envelopes of long series, fed a time chunk at a time.

``Decimator`` keeps, for several series on one time axis (a fused series' knee flexion, step
width and bone lengths), at most ``max_points`` points: while the series is short every sample
is kept; beyond, each group of four consecutive points becomes two, the smallest and the
largest value of each series in the group (in the order they occurred), placed at the
group's first and last time. Every point's value is a real sample, every sample's extreme
survives in its group, so a line drawn from it shows at the figure's width (~1000 pixel
columns for ``MAX_LINE_POINTS`` = 4000) what a line of every sample shows; the times of the
extremes are exact to within a group (<= 4 x the samples per point). Memory: O(max_points x
series), whatever the session's length.
"""

from __future__ import annotations

import numpy as np

# = kinlog.report.figures.MAX_LINE_POINTS (not imported: figures imports the report's builder)
MAX_LINE_POINTS = 4000


class Decimator:
    """Envelope of named series sharing a time axis.

    ``add(t_ns, values)``: t_ns int64 (n,) ascending and later than anything added before,
    values: name -> float64 (n,). ``t_ns`` / ``values``: what is kept (int64 (m,), name ->
    float64 (m,)), m <= max_points once more than max_points samples have been added.
    """

    def __init__(self, names: list[str], max_points: int = MAX_LINE_POINTS) -> None:
        self.names = list(names)
        self.max_points = max(8, int(max_points))
        self.t_ns = np.zeros(0, dtype=np.int64)
        self.values = {n: np.zeros(0) for n in self.names}

    def add(self, t_ns: np.ndarray, values: dict[str, np.ndarray]) -> None:
        self.t_ns = np.concatenate([self.t_ns, np.asarray(t_ns, dtype=np.int64)])
        for n in self.names:
            self.values[n] = np.concatenate([self.values[n], np.asarray(values[n], dtype=np.float64)])
        while len(self.t_ns) > self.max_points:
            self._halve()

    def _halve(self) -> None:
        m = len(self.t_ns) // 4 * 4
        t = self.t_ns[:m].reshape(-1, 4)
        self.t_ns = np.concatenate([np.stack([t[:, 0], t[:, 3]], axis=1).ravel(), self.t_ns[m:]])
        for n in self.names:
            y = self.values[n]
            g = y[:m].reshape(-1, 4)
            finite = np.isfinite(g)
            lo = np.where(finite, g, np.inf).argmin(axis=1)
            hi = np.where(finite, g, -np.inf).argmax(axis=1)
            rows = np.arange(len(g))
            pair = np.stack([g[rows, np.minimum(lo, hi)], g[rows, np.maximum(lo, hi)]], axis=1)
            pair[~finite.any(axis=1)] = np.nan
            self.values[n] = np.concatenate([pair.ravel(), y[m:]])
