"""What most fusion methods share: a weighted mean over the valid sensors, nothing after it,
the cross-view check only with ``consensus.all_methods``, the same parameters without a sensor,
and a per-frame form driven by :class:`kinlog.stages.fuse.streaming.WeightedStream`."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from kinlog.joints import JointSet
from kinlog.stages.fuse.core import Stacked
from kinlog.stages.fuse.params import FuseParams
from kinlog.stages.fuse.registry import FrameFuser
from kinlog.stages.fuse.streaming import WeightedStream


class WeightedMethod:
    """A :class:`~kinlog.stages.fuse.registry.FusionMethod` with the defaults above: equal
    weights, no variances. Subclasses override :meth:`estimate` (and :meth:`finish`), and set
    ``frame_class`` to their :class:`WeightedStream` subclass (None: no streaming form)."""

    frame_class: ClassVar[type[WeightedStream] | None] = WeightedStream

    @property
    def streaming(self) -> bool:
        return self.frame_class is not None

    def uses_consensus(self, p: FuseParams) -> bool:
        return p.consensus.enabled and p.consensus.all_methods

    def estimate(self, st: Stacked, valid: np.ndarray, p: FuseParams, centered: bool | None
                 ) -> tuple[np.ndarray, np.ndarray, int]:
        return np.full(valid.shape, np.nan), np.ones(valid.shape), 0

    def finish(self, st: Stacked, valid: np.ndarray, fused: np.ndarray, w: np.ndarray, n: np.ndarray,
               var: np.ndarray, p: FuseParams, centered: bool | None) -> tuple[np.ndarray, np.ndarray]:
        return fused, var

    def stream(self, p: FuseParams, sensors: tuple[str, ...], n_joints: int, reference: str,
               joint_set: JointSet | None) -> FrameFuser:
        if self.frame_class is None:  # StreamingFuser says so before asking
            raise NotImplementedError(f"{type(self).__name__} has no streaming form")
        return self.frame_class(p, sensors, n_joints, self.uses_consensus(p))

    def leave_one_out(self, p: FuseParams, left_out: str, rest: tuple[str, ...], frame: str) -> FuseParams:
        return p

    def overlap(self, p: FuseParams) -> tuple[int, int] | None:
        """Frames of lead and trail a time chunk needs (``FusionMethod.overlap``): None here (the
        whole session at once), since a subclass's :meth:`estimate` may use any frames; the
        built-in frame-local ones say (0, 0)."""
        return None
