"""``confidence``: weights from the Kinect tracking state (``FuseParams.confidence``)."""

from __future__ import annotations

import numpy as np

from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse.builtin.base import WeightedMethod
from kinlog.stages.fuse.core import Stacked
from kinlog.stages.fuse.params import FuseParams
from kinlog.stages.fuse.streaming import WeightedStream


class ConfidenceStream(WeightedStream):
    def weights(self, x: np.ndarray, v: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.full(v.shape, np.nan), m.confidence_weights(state, self.params.confidence)


class Confidence(WeightedMethod):
    """Weight per sensor and joint = the ConfidenceParams value of its tracking state."""

    frame_class = ConfidenceStream

    def estimate(self, st: Stacked, valid: np.ndarray, p: FuseParams, centered: bool | None
                 ) -> tuple[np.ndarray, np.ndarray, int]:
        return np.full(valid.shape, np.nan), m.confidence_weights(st.state, p.confidence), 0

    def overlap(self, p: FuseParams) -> tuple[int, int] | None:
        """Frame-local: no overlap."""
        return (0, 0)
