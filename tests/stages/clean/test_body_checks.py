"""kinlog.stages.clean.body_checks: the bone-length check's per-joint counts against the
bone -> joint incidence product, and the check on a hand-made case."""

from __future__ import annotations

import numpy as np

from kinlog.joints import KINECT_V2 as JS
from kinlog.stages.clean.body_checks import _per_joint, bone_rejects
from kinlog.stages.clean.params import BoneParams


def test_per_joint_counts_equal_the_incidence_product() -> None:
    rng = np.random.default_rng(4)
    bi = JS.bone_index
    flags = rng.random((500, len(bi))) < 0.6
    inc = np.zeros((len(bi), len(JS)))
    inc[np.arange(len(bi)), bi[:, 0]] += 1.0
    inc[np.arange(len(bi)), bi[:, 1]] += 1.0
    got = _per_joint(flags, bi[:, 0], bi[:, 1], len(JS))
    assert got.dtype == np.float64 and got.shape == (500, len(JS))
    np.testing.assert_array_equal(got, flags.astype(np.float64) @ inc)
    # by hand: every bone flagged -> each joint's degree
    deg = np.bincount(bi.ravel(), minlength=len(JS)).astype(np.float64)
    np.testing.assert_array_equal(_per_joint(np.ones((3, len(bi)), bool), bi[:, 0], bi[:, 1], len(JS)),
                                  np.broadcast_to(deg, (3, len(JS))))


def test_a_displaced_elbow_is_rejected_and_its_neighbours_kept() -> None:
    rng = np.random.default_rng(5)
    base = rng.normal(scale=0.3, size=(len(JS), 3))
    pos = base[None] + rng.normal(scale=0.002, size=(200, len(JS), 3))
    elbow = JS.index("ElbowLeft")
    pos[50, elbow] += (0.0, 0.0, 3.0)  # both its bones metres off (tolerance: max(50 %, 15 cm))
    ok = np.ones((200, len(JS)), bool)
    rej, med = bone_rejects(pos, ok, JS, BoneParams())
    assert rej[50, elbow] and rej.sum() == 1
    a, b = JS.bone_index[:, 0], JS.bone_index[:, 1]
    np.testing.assert_allclose(med, np.linalg.norm(base[a] - base[b], axis=1), atol=0.003)
