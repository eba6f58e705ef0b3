"""Statistics that combine over time windows: what a long session's report accumulates chunk by
chunk instead of holding the whole session.

- ``Moments``: count, mean and sum of squared deviations of the finite values of each column
  (Chan, Golub and LeVeque 1979, the pairwise update). The combined standard deviation and
  mean equal the whole-series ones up to float rounding (relative ~1e-15): exact statistics.
- ``CycleSums``: the sums behind ``gait.cycle_consistency`` (per-point sum of the
  time-normalised stride cycles, their sum of squares, the number of cycles): the score of
  the pooled cycles is exact given the cycles.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Moments:
    """Per column: ``n`` int64 (k,) finite values, ``mean`` float64 (k,) (0 where n = 0), ``m2``
    float64 (k,) the sum of squared deviations from the mean."""

    n: np.ndarray
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def empty(cls, k: int) -> Moments:
        return cls(np.zeros(k, dtype=np.int64), np.zeros(k), np.zeros(k))

    @classmethod
    def of(cls, values: np.ndarray) -> Moments:
        """Moments of ``values`` float64 (n,) (one column) or (n, k) (k columns); NaN/inf skipped."""
        v = np.asarray(values, dtype=np.float64)
        if v.ndim == 1:
            v = v[:, None]
        ok = np.isfinite(v)
        n = ok.sum(axis=0).astype(np.int64)
        mean = np.where(ok, v, 0.0).sum(axis=0) / np.maximum(n, 1)
        m2 = (np.where(ok, v - mean, 0.0) ** 2).sum(axis=0)
        return cls(n, mean, m2)

    def __add__(self, other: Moments) -> Moments:
        n = self.n + other.n
        d = other.mean - self.mean
        safe = np.maximum(n, 1)
        mean = self.mean + d * (other.n / safe)
        m2 = self.m2 + other.m2 + d**2 * (self.n.astype(np.float64) * other.n / safe)
        return Moments(n, mean, m2)

    def std(self, min_count: int = 2) -> np.ndarray:
        """Population standard deviation (ddof 0) per column; NaN with fewer than ``min_count`` values."""
        return np.where(self.n >= min_count, np.sqrt(self.m2 / np.maximum(self.n, 1)), np.nan)

    def nanmean(self) -> np.ndarray:
        """Mean per column; NaN where there is no value."""
        return np.where(self.n > 0, self.mean, np.nan)


@dataclass
class CycleSums:
    """``s1`` float64 (n_points,) per-point sums of the cycles, ``s2`` their sum of squares,
    ``k`` the number of cycles."""

    s1: np.ndarray
    s2: float = 0.0
    k: int = 0

    @classmethod
    def of(cls, cycles: np.ndarray, n_points: int = 101) -> CycleSums:
        """The sums of ``cycles`` float64 (k, n_points)."""
        c = np.asarray(cycles, dtype=np.float64).reshape(-1, n_points)
        return cls(c.sum(axis=0), float((c**2).sum()), int(len(c)))

    def __add__(self, other: CycleSums) -> CycleSums:
        return CycleSums(self.s1 + other.s1, self.s2 + other.s2, self.k + other.k)

    def score(self) -> float:
        """``1 - sum (x_ij - mean_j)^2 / sum (x_ij - mean)^2`` of the pooled cycles (NaN with < 3)."""
        if self.k < 3:
            return float("nan")
        total = self.s2 - self.s1.sum() ** 2 / (self.k * len(self.s1))
        within = self.s2 - (self.s1**2).sum() / self.k
        return float(1.0 - within / total) if total > 0 else float("nan")
