"""``kalman``: a per-joint constant-velocity Kalman filter over all sensors (the paper's ref. [15])."""

from __future__ import annotations

import copy

import numpy as np

from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse.builtin.base import WeightedMethod
from kinlog.stages.fuse.core import Stacked
from kinlog.stages.fuse.params import FuseParams
from kinlog.stages.fuse.streaming import WeightedStream


class KalmanStream(WeightedStream):
    def __init__(self, params: FuseParams, sensors: tuple[str, ...], n_joints: int, consensus: bool) -> None:
        super().__init__(params, sensors, n_joints, consensus)
        self._kalman = m.KalmanState(self.n_joints, params.kalman)

    def finish(self, t_ns: int, x: np.ndarray, v: np.ndarray, fused: np.ndarray, var: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        fused = self._kalman.step(t_ns, x, v)
        return fused, np.where(v, 3 * self.params.kalman.meas_var_m2, np.nan)


class Kalman(WeightedMethod):
    """The filter's positions replace the mean; the weights stay equal (for the state and the
    weights channel); the variance is the measurement variance (3-D) of every valid sensor."""

    frame_class = KalmanStream

    def finish(self, st: Stacked, valid: np.ndarray, fused: np.ndarray, w: np.ndarray, n: np.ndarray,
               var: np.ndarray, p: FuseParams, centered: bool | None) -> tuple[np.ndarray, np.ndarray]:
        if st.carry is None:
            fused = m.kalman_fuse(st.t_ns, st.x, valid, p.kalman)
        else:  # a time chunk: the filter goes on from the previous chunk's last frame
            ks = st.carry.prev.get("kalman")
            ks = copy.deepcopy(ks) if ks is not None else m.KalmanState(valid.shape[-1], p.kalman)
            fused = m.kalman_fuse(st.t_ns, st.x, valid, p.kalman, state=ks)
            st.carry.next["kalman"] = ks
        return fused, np.where(valid, 3 * p.kalman.meas_var_m2, np.nan)

    def overlap(self, p: FuseParams) -> tuple[int, int] | None:
        """No overlap: the filter state is carried from chunk to chunk (``Stacked.carry``)."""
        return (0, 0)
