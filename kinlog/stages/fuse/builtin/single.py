"""``single``: one sensor's joints as they are (``FuseParams.sensor``, default the reference)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from kinlog.errors import ParameterError
from kinlog.joints import JointSet
from kinlog.stages.fuse.builtin.base import WeightedMethod
from kinlog.stages.fuse.core import Stacked
from kinlog.stages.fuse.params import FuseParams
from kinlog.stages.fuse.registry import FrameFuser
from kinlog.stages.fuse.streaming import WeightedStream


def single_sensor(st: Stacked, p: FuseParams) -> int:
    """Index of the sensor ``single`` uses among the stacked ones (raises ParameterError)."""
    name = p.sensor or st.frame
    if name not in st.sensors:
        msg = f"fuse parameter sensor={name!r} is not among the aligned sensors ({', '.join(st.sensors)})"
        raise ParameterError(msg)
    return st.sensors.index(name)


class SingleStream(WeightedStream):
    def __init__(self, params: FuseParams, sensors: tuple[str, ...], n_joints: int, index: int) -> None:
        super().__init__(params, sensors, n_joints, consensus=False)
        self.index = index

    def weights(self, x: np.ndarray, v: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raw = np.zeros(v.shape)
        raw[self.index] = 1.0
        return np.full(v.shape, np.nan), raw


class Single(WeightedMethod):
    """Weight 1 for the chosen sensor, 0 for the others; never the cross-view check."""

    frame_class = SingleStream

    def uses_consensus(self, p: FuseParams) -> bool:
        return False

    def estimate(self, st: Stacked, valid: np.ndarray, p: FuseParams, centered: bool | None
                 ) -> tuple[np.ndarray, np.ndarray, int]:
        w = np.zeros(valid.shape)
        w[:, single_sensor(st, p)] = 1.0
        return np.full(valid.shape, np.nan), w, 0

    def stream(self, p: FuseParams, sensors: tuple[str, ...], n_joints: int, reference: str,
               joint_set: JointSet | None) -> FrameFuser:
        name = p.sensor or reference
        if name not in sensors:
            msg = f"fuse parameter sensor={name!r} is not among the streamed sensors ({', '.join(sensors)})"
            raise ParameterError(msg)
        return SingleStream(p, sensors, n_joints, sensors.index(name))

    def leave_one_out(self, p: FuseParams, left_out: str, rest: tuple[str, ...], frame: str) -> FuseParams:
        """Without the single sensor (or when it is not among the rest): ``average`` of the rest."""
        target = p.sensor or frame
        if target == left_out or target not in rest:
            return replace(p, method="average")
        return p

    def overlap(self, p: FuseParams) -> tuple[int, int] | None:
        """Frame-local: no overlap."""
        return (0, 0)
