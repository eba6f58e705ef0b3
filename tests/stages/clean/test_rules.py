"""Hand-computed toy cases of the paper's two rules and of the Table I unusable rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinlog.stages.clean.kmeans import KMeansResult, kmeans_batched, lloyd
from kinlog.stages.clean.rules import cluster_rules, unusable_joints
from kinlog.types import Reason


def _dirs(n: int) -> np.ndarray:
    """n unit vectors in the x-y plane, evenly spread (their mean is 0 for n >= 2)."""
    a = 2 * np.pi * np.arange(n) / n
    return np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)


def _one_cluster(dist: list[float]) -> tuple[np.ndarray, np.ndarray, KMeansResult]:
    """One series, one cluster centred at the origin, points at the given distances."""
    d = np.asarray(dist, dtype=np.float64)
    x = (_dirs(d.size) * d[:, None])[None]
    mask = np.ones((1, d.size), dtype=bool)
    res = KMeansResult(labels=np.zeros((1, d.size), dtype=np.int64), centres=np.zeros((1, 1, 3)),
                       counts=np.array([[d.size]]), n_iter=0)
    return x, mask, res


def test_pauta_rule_hand_computed() -> None:
    # 19 points at 1 m and one at 3 m: mu = 22/20 = 1.1, sigma^2 = (19 * 0.01 + 1.9^2) / 20 = 0.19,
    # delta = 1.1 + 3 * sqrt(0.19) = 2.4077 -> only the 3 m point is an outlier.
    x, mask, res = _one_cluster([1.0] * 19 + [3.0])
    reason, thr = cluster_rules(x, mask, res, 1)
    assert thr[0, 0] == pytest.approx(1.1 + 3 * math.sqrt(0.19))
    assert reason[0, -1] == Reason.SIGMA3
    assert (reason[0, :-1] == Reason.OK).all()


def test_pauta_rule_just_below_threshold() -> None:
    # 19 at 1 m and one at 2 m: mu = 1.05, sigma^2 = (19 * 0.0025 + 0.9025) / 20 = 0.0475,
    # delta = 1.05 + 3 * 0.21794 = 1.7038 < 2 -> outlier; at 1.6 m: mu = 1.03,
    # sigma^2 = (19 * 0.0009 + 0.3249) / 20 = 0.0171, delta = 1.03 + 0.3923 = 1.4223 < 1.6 -> outlier too;
    # at 1.3 m: mu = 1.015, sigma^2 = (19 * 0.000225 + 0.081225) / 20 = 0.0042750,
    # delta = 1.015 + 0.19615 = 1.21115 < 1.3 -> still an outlier (a lone far point in a tight cluster).
    for far, thr_expect in ((2.0, 1.05 + 3 * math.sqrt(0.0475)), (1.3, 1.015 + 3 * math.sqrt(0.004275))):
        x, mask, res = _one_cluster([1.0] * 19 + [far])
        reason, thr = cluster_rules(x, mask, res, 1)
        assert thr[0, 0] == pytest.approx(thr_expect)
        assert reason[0, -1] == Reason.SIGMA3


def test_pauta_never_fires_in_a_cluster_of_ten() -> None:
    # the largest z-score one point can reach among n is (n - 1) / sqrt(n): 9 / sqrt(10) = 2.85 < 3
    x, mask, res = _one_cluster([0.01] * 9 + [100.0])
    reason, _ = cluster_rules(x, mask, res, 1)
    assert (reason == Reason.OK).all()


def test_equal_distances_are_not_outliers() -> None:
    # sigma = 0: the paper's ">=" would reject every point; kinlog uses ">" (see rules.py)
    x, mask, res = _one_cluster([0.5] * 30)
    reason, thr = cluster_rules(x, mask, res, 1)
    assert thr[0, 0] == pytest.approx(0.5)
    assert (reason == Reason.OK).all()


def _two_clusters(n_big: int, n_small: int) -> tuple[np.ndarray, np.ndarray, KMeansResult]:
    big = _dirs(n_big) * 0.01
    small = _dirs(n_small) * 0.01 + np.array([1.0, 0.0, 0.0])
    x = np.concatenate([big, small])[None]
    labels = np.concatenate([np.zeros(n_big, dtype=np.int64), np.ones(n_small, dtype=np.int64)])[None]
    res = KMeansResult(labels=labels, centres=np.array([[[0, 0, 0], [1.0, 0, 0]]]),
                       counts=np.array([[n_big, n_small]]), n_iter=0)
    return x, np.ones(x.shape[:2], dtype=bool), res


def test_small_cluster_rule_hand_computed() -> None:
    # N = 12, K = 2: N / (3K) = 2. A cluster of 2 is outliers (2 <= 2); one of 3 is not (N = 13:
    # 13 / 6 = 2.17 < 3).
    x, mask, res = _two_clusters(10, 2)
    reason, thr = cluster_rules(x, mask, res, 2)
    assert (reason[0, 10:] == Reason.SMALL_CLUSTER).all()
    assert (reason[0, :10] == Reason.OK).all()
    assert np.isnan(thr[0, 1]) and np.isfinite(thr[0, 0])
    x, mask, res = _two_clusters(10, 3)
    reason, _ = cluster_rules(x, mask, res, 2)
    assert (reason == Reason.OK).all()


def test_small_cluster_rule_through_kmeans() -> None:
    # 40 points in each of three tight blobs and 4 points in a far blob, K = 4:
    # N = 124, N / (3K) = 10.33 -> the 4-point cluster is outliers, the others are not.
    rng = np.random.default_rng(3)
    blobs = [np.array(c) + rng.normal(0, 0.005, size=(m, 3))
             for c, m in (((0, 0, 2), 40), ((0.3, 0, 2), 40), ((0, 0.3, 2), 40), ((1, 1, 3), 4))]
    x = np.concatenate(blobs)[None]
    mask = np.ones(x.shape[:2], dtype=bool)
    init = np.array([[b.mean(axis=0) + 0.01 for b in blobs]])
    res = lloyd(x, mask, init)
    reason, _ = cluster_rules(x, mask, res, 4)
    assert (reason[0, 120:] == Reason.SMALL_CLUSTER).all()
    assert (reason[0, :120] != Reason.SMALL_CLUSTER).all()


def test_masked_points_are_ignored() -> None:
    x, mask, res = _one_cluster([1.0] * 19 + [3.0])
    mask[0, -1] = False
    res = KMeansResult(labels=np.where(mask, res.labels, -1), centres=res.centres, counts=np.array([[19]]), n_iter=0)
    reason, thr = cluster_rules(x, mask, res, 1)
    assert (reason == Reason.OK).all()
    assert thr[0, 0] == pytest.approx(1.0)


def test_unusable_rule_hand_computed() -> None:
    # joint 0: 3 of 9 reported rejected (1/3, not more) -> usable; joint 1: 4 of 9 -> unusable;
    # joint 2: never reported -> unusable; MISSING samples do not count as rejections.
    reason = np.zeros((10, 3), dtype=np.uint8)
    reported = np.ones((10, 3), dtype=bool)
    reported[9, :2] = False
    reason[9, :2] = Reason.MISSING
    reason[:3, 0] = Reason.SIGMA3
    reason[:4, 1] = Reason.REGION
    reported[:, 2] = False
    reason[:, 2] = Reason.MISSING
    un = unusable_joints(reason, reported, 1 / 3)
    assert un.tolist() == [False, True, True]


def test_kmeans_batched_separates_blobs_per_series() -> None:
    rng = np.random.default_rng(0)
    s, n = 6, 90
    x = np.empty((s, n, 3))
    truth = np.repeat(np.arange(3), 30)
    for i in range(s):
        cent = rng.uniform(-1, 1, size=(3)) + np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]])  # >= 0.5 m apart
        x[i] = cent[truth] + rng.normal(0, 0.01, size=(n, 3))
    mask = np.ones((s, n), dtype=bool)
    mask[0, ::2] = False
    res = kmeans_batched(x, mask, 3, seed=1)
    for i in range(s):
        lab = res.labels[i][mask[i]]
        t = truth[mask[i]]
        # a perfect partition: each true blob maps to exactly one cluster
        assert len({(a, b) for a, b in zip(t, lab, strict=True)}) == 3
    assert (res.labels[0, ::2] == -1).all()
