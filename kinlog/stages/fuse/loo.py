"""Leave-one-sensor-out fusion (for the report's cross-validation error)."""

from __future__ import annotations

from kinlog.errors import StageError
from kinlog.stages.fuse import registry
from kinlog.stages.fuse.core import fuse
from kinlog.stages.fuse.params import FuseParams
from kinlog.types import Skeletons


def fuse_leave_one_out(aligned: dict[str, Skeletons], params: FuseParams) -> dict[str, Skeletons]:
    """For every sensor s, the fusion of all the other sensors (same method and parameters).

    The result for s can be compared with s's own aligned joints: a fusion that is right
    should agree with a sensor it has not seen, within that sensor's noise.

    Args:
        aligned: sensor -> Skeletons in the reference frame on one timeline (as :func:`fuse`).
        params: FuseParams; the method's ``leave_one_out`` may change them per left-out sensor
            (``single``: the left-out sensor cannot be the single one, its entry then falls back
            to ``average`` of the others).

    Returns:
        sensor -> fused Skeletons (sensor ``"fused"``) without that sensor.

    Raises:
        StageError: fewer than two sensors. ParameterError: an unregistered method.
    """
    if len(aligned) < 2:
        msg = f"fuse_leave_one_out needs at least two sensors, got {len(aligned)}"
        raise StageError(msg)
    method = registry.get(params.method)
    out: dict[str, Skeletons] = {}
    for s in aligned:
        rest = {k: v for k, v in aligned.items() if k != s}
        p = method.leave_one_out(params, s, tuple(rest), aligned[s].frame)
        out[s] = fuse(rest, p).fused
    return out
