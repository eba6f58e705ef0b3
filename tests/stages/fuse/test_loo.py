"""Leave-one-sensor-out fusion (kinlog.stages.fuse.loo) on a hand-computed case: three sensors
that each see a constant pose, one with a missing joint."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.errors import StageError
from kinlog.stages.fuse import FuseParams, fuse_leave_one_out
from kinlog.types import Skeletons

N, J = 4, 3


def _const(name: str, x: float, missing_joint: int | None = None) -> Skeletons:
    """Every joint at (x, 2x, -x) m in kinect1's frame; ``missing_joint`` NaN in every frame."""
    pos = np.tile(np.array([x, 2 * x, -x]), (N, J, 1))
    if missing_joint is not None:
        pos[:, missing_joint] = np.nan
    return Skeletons.from_positions(name, np.arange(N, dtype=np.int64) * 33_000_000, pos, "kinect1")


def _session() -> dict[str, Skeletons]:
    # kinect2 does not see joint 1; kinect3 is 0.3 m along x
    return {"kinect1": _const("kinect1", 0.0), "kinect2": _const("kinect2", 0.1, missing_joint=1),
            "kinect3": _const("kinect3", 0.3)}


def _x(sk: Skeletons) -> np.ndarray:
    """x of each joint in frame 0 (all frames are equal; checked)."""
    assert np.array_equal(sk.positions, np.broadcast_to(sk.positions[:1], sk.positions.shape), equal_nan=True)
    return sk.positions[0, :, 0]


def test_average_leave_one_out_is_the_mean_of_the_others() -> None:
    loo = fuse_leave_one_out(_session(), FuseParams(method="average"))
    # without kinect1: mean(0.1, 0.3) = 0.2, joint 1 only kinect3 -> 0.3
    np.testing.assert_allclose(_x(loo["kinect1"]), [0.2, 0.3, 0.2], rtol=0, atol=1e-15)
    # without kinect2: mean(0.0, 0.3) = 0.15 everywhere
    np.testing.assert_allclose(_x(loo["kinect2"]), [0.15, 0.15, 0.15], rtol=0, atol=1e-15)
    # without kinect3: mean(0.0, 0.1) = 0.05, joint 1 only kinect1 -> 0.0
    np.testing.assert_allclose(_x(loo["kinect3"]), [0.05, 0.0, 0.05], rtol=0, atol=1e-15)
    # y = 2x and z = -x follow the same means
    np.testing.assert_allclose(loo["kinect1"].positions[0, 0], [0.2, 0.4, -0.2], rtol=0, atol=1e-15)
    for sk in loo.values():
        assert sk.valid.all() and sk.frame == "kinect1"
        np.testing.assert_array_equal(sk.t_ns, np.arange(N) * 33_000_000)


def test_a_joint_only_the_left_out_sensor_saw_is_missing() -> None:
    aligned = {"kinect1": _const("kinect1", 0.0, missing_joint=2), "kinect2": _const("kinect2", 0.1, missing_joint=2),
               "kinect3": _const("kinect3", 0.3)}
    loo = fuse_leave_one_out(aligned, FuseParams(method="average"))
    assert not loo["kinect3"].valid[:, 2].any() and np.isnan(loo["kinect3"].positions[:, 2]).all()
    np.testing.assert_allclose(_x(loo["kinect3"])[:2], [0.05, 0.05], rtol=0, atol=1e-15)
    np.testing.assert_allclose(_x(loo["kinect1"]), [0.2, 0.2, 0.3], rtol=0, atol=1e-15)


def test_single_falls_back_to_the_average_when_its_sensor_is_left_out() -> None:
    loo = fuse_leave_one_out(_session(), FuseParams(method="single", sensor="kinect3"))
    np.testing.assert_allclose(_x(loo["kinect1"]), [0.3, 0.3, 0.3], rtol=0, atol=0)  # kinect3 itself
    np.testing.assert_allclose(_x(loo["kinect3"]), [0.05, 0.0, 0.05], rtol=0, atol=1e-15)  # average of 1, 2


def test_one_sensor_has_no_leave_one_out() -> None:
    with pytest.raises(StageError, match="at least two sensors, got 1"):
        fuse_leave_one_out({"kinect1": _const("kinect1", 0.0)}, FuseParams(method="average"))
