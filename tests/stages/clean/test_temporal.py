"""The fast temporal reference (window <= 2) against a brute-force NaN median."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.stages.clean.temporal import temporal_reference


@pytest.mark.parametrize("window", [1, 2])
def test_temporal_reference_matches_brute_force(window: int) -> None:
    rng = np.random.default_rng(5)
    n, j = 60, 4
    pos = rng.normal(0, 1, (n, j, 3))
    pos[rng.random((n, j)) < 0.1] = np.nan  # not reported
    ok = rng.random((n, j)) > 0.2
    t_ns = np.cumsum(rng.integers(30_000_000, 40_000_000, n)).astype(np.int64)
    resid, gap = temporal_reference(pos, ok, t_ns, window)
    for i in range(n):
        for k in range(j):
            nb = [i + s for s in range(-window, window + 1) if s and 0 <= i + s < n]
            acc = [m for m in nb if ok[m, k] and np.isfinite(pos[m, k]).all()]
            if acc:
                ref = np.median(pos[acc, k], axis=0)
                assert resid[i, k] == pytest.approx(np.linalg.norm(pos[i, k] - ref), nan_ok=True)
            else:
                assert np.isnan(resid[i, k])
            oks = [m for m in nb if ok[m, k]]
            want = min((abs(t_ns[m] - t_ns[i]) * 1e-9 for m in oks), default=np.inf)
            assert gap[i, k] == pytest.approx(want)
