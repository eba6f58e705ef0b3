"""The batched numpy K-means gives scikit-learn's decisions for the same initial centres."""

from __future__ import annotations

import numpy as np
import pytest
import sklearn.cluster as sklearn_cluster

from kinlog.stages.clean.kmeans import kmeanspp_init, lloyd, simplified_silhouette
from kinlog.stages.clean.rules import cluster_rules
from tests.stages.clean.clean_toy import walker

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes


def _series(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """25 gait-like joint series of one toy walker with spikes and gaps: (25, N, 3), mask."""
    rng = np.random.default_rng(seed)
    pos = walker(400, seed=seed, noise=0.01)
    sp = rng.random(pos.shape[:2]) < 0.02
    pos[sp] += rng.normal(0, 0.3, size=(int(sp.sum()), 3))
    x = pos.transpose(1, 0, 2).copy()
    mask = rng.random(x.shape[:2]) > 0.05
    return x, mask


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("k", [2, 4, 6])
def test_same_decisions_as_sklearn(seed: int, k: int) -> None:
    x, mask = _series(seed)
    init = kmeanspp_init(np.where(mask[:, :, None], x, 0.0), mask, k, np.random.default_rng(seed))
    ours = lloyd(x, mask, init, max_iter=300, tol=0.0)
    reason, _ = cluster_rules(x, mask, ours, k)
    for s in range(x.shape[0]):
        pts = x[s][mask[s]]
        km = sklearn_cluster.KMeans(n_clusters=k, init=init[s], n_init=1, max_iter=300, tol=0.0,
                                    algorithm="lloyd").fit(pts)
        # same partition and centres (cluster indices are the init order in both)
        np.testing.assert_array_equal(ours.labels[s][mask[s]], km.labels_)
        np.testing.assert_allclose(ours.centres[s], km.cluster_centers_, atol=1e-9)
        # the rules on scikit-learn's clustering give the same decisions
        from kinlog.stages.clean.kmeans import KMeansResult

        lab = np.full(x.shape[1], -1)
        lab[mask[s]] = km.labels_
        sk = KMeansResult(labels=lab[None], centres=km.cluster_centers_[None],
                          counts=np.bincount(km.labels_, minlength=k)[None], n_iter=0)
        r_sk, _ = cluster_rules(x[s : s + 1], mask[s : s + 1], sk, k)
        np.testing.assert_array_equal(reason[s], r_sk[0])


def test_silhouette_prefers_true_k() -> None:
    rng = np.random.default_rng(5)
    cent = np.array([[0, 0, 2.0], [0.6, 0, 2.0], [0, 0.6, 2.0]])
    x = (cent[np.repeat(np.arange(3), 50)] + rng.normal(0, 0.02, size=(150, 3)))[None]
    mask = np.ones((1, 150), dtype=bool)
    sil = {}
    for k in (2, 3, 4, 5):
        res = lloyd(x, mask, kmeanspp_init(x, mask, k, np.random.default_rng(0)))
        sil[k] = float(simplified_silhouette(x, mask, res)[0])
    assert max(sil, key=sil.get) == 3


def test_float32_distances_give_nearly_the_same_decisions() -> None:
    x, mask = _series(7)
    init = kmeanspp_init(np.where(mask[:, :, None], x, 0.0), mask, 4, np.random.default_rng(7))
    r64, _ = cluster_rules(x, mask, lloyd(x, mask, init, tol=1e-3), 4)
    r32, _ = cluster_rules(x, mask, lloyd(x, mask, init, tol=1e-3, float32=True), 4)
    assert (r64 == r32).mean() >= 0.99
