"""Align stage: one timeline and one coordinate frame for all sensors.

``align_session(clean, params, calibrations=None) -> AlignResult`` (pure numpy):

1. facing, absolute: each sensor's mirror score (label-based vs label-free forward,
   :mod:`.facing`); provisionally relabel the sensors that look mirrored;
2. time: each sensor's clock offset and drift vs the reference from pose-invariant
   inter-joint distances (:mod:`.timesync`); a sensor without a clear peak against the
   reference is synchronised through another sensor and the two clocks composed;
3. resample every sensor onto the reference timeline (:mod:`.resample`);
4. facing, relative: fit each sensor to the reference with and without mirrored labels; the
   pairwise relations plus a vote of the absolute scores decide which sensors, the reference
   included, are mirrored;
5. space: robust errors-in-both-sets rigid fit sensor -> reference (:mod:`.rigid`), or the
   transform from a calibration file; sensors with too little overlap with the reference are
   fitted to an already aligned sensor (a spanning tree, ``rigid.chain``);
6. per-frame leg swaps left after clean: each sensor's legs vs the consensus of the others,
   with and without ``leg_mirror``, on the sensor's own frames; relabel, resample, refit.

The steps are the functions of :mod:`.session` (step 5's fits: :mod:`.transforms`), the result
and its summary :mod:`.result`.
"""

from __future__ import annotations

from kinlog.stages.align.params import (
    AlignParams,
    FacingParams,
    ResampleParams,
    RigidParams,
    TimeSyncParams,
    params_from_dict,
)
from kinlog.stages.align.result import AlignResult
from kinlog.stages.align.session import align_session, compose_clocks
from kinlog.stages.align.timesync import ClockFit

__all__ = [
    "AlignParams", "AlignResult", "ClockFit", "FacingParams", "ResampleParams", "RigidParams",
    "TimeSyncParams", "align_session", "compose_clocks", "params_from_dict",
]
