"""Leave-one-sensor-out fusion (for the report's cross-validation error)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np

from kinlog.errors import StageError
from kinlog.stages.chunks import Chunk
from kinlog.stages.fuse import registry
from kinlog.stages.fuse.carry import Carry
from kinlog.stages.fuse.chunked import Reader, read_chunks
from kinlog.stages.fuse.core import fuse, fuse_stacked, stack
from kinlog.stages.fuse.params import FuseParams
from kinlog.stages.fuse.subset import Subset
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
    return _without_each(aligned, lambda s, rest: method.leave_one_out(params, s, rest, aligned[s].frame))


def fuse_others(aligned: dict[str, Skeletons], params: FuseParams) -> dict[str, Skeletons]:
    """For every sensor s, ``fuse(aligned without s, params).fused``: the same floats, the
    work the fusions share done once (the report's leave-one-sensor-out error). Unlike
    :func:`fuse_leave_one_out` the parameters are ``params`` for every fusion.

    Raises what one of those :func:`fuse` calls raises (StageError, ParameterError, ...).
    """
    return _without_each(aligned, lambda s, rest: params)


def _without_each(aligned: dict[str, Skeletons], params_of: Callable[[str, tuple[str, ...]], FuseParams]
                  ) -> dict[str, Skeletons]:
    """sensor s -> the fusion of the others with ``params_of(s, others)``: the sensors stacked
    once, each fusion on its subset of the stack (as :func:`stack` of the others gives it),
    the methods' full-stack terms computed once (:class:`Subset`)."""
    try:
        full = stack(aligned)
    except StageError:  # some sensor off the others' timeline: each fusion says which, as before
        full = None
    names = tuple(aligned)
    cache: dict[str, Any] = {}
    out: dict[str, Skeletons] = {}
    for i, s in enumerate(names):
        rest = {k: v for k, v in aligned.items() if k != s}
        p = params_of(s, tuple(rest))
        if full is None or not rest:
            out[s] = fuse(rest, p).fused
            continue
        keep = np.array([k for k in range(len(names)) if k != i], dtype=np.intp)
        sub = full.take(keep, Subset(full, keep, cache), aligned[names[keep[0]]].joint_set)
        out[s] = fuse_stacked(sub, p, summary=False).fused
    return out


def leave_one_out_chunks(read: Reader, plan: list[Chunk], params: FuseParams, session: tuple[int, int]
                         ) -> Iterator[dict[str, Skeletons]]:
    """:func:`fuse_leave_one_out` a time chunk at a time (``params.chunk_s``; ``plan`` from
    :func:`kinlog.stages.fuse.chunked.fuse_plan`, ``read`` and ``session`` as for
    :func:`~kinlog.stages.fuse.chunked.fuse_chunks`): per chunk, sensor -> the fusion of the
    others over the chunk's core frames, each left-out fusion carrying its own state from chunk to
    chunk, so the chunks equal the whole-session leave-one-out as :func:`fuse_chunks` equals
    :func:`fuse`. Raises as :func:`fuse_leave_one_out`."""
    method = registry.get(params.method)
    prev: dict[str, dict[str, Any]] = {}
    for aligned, start, core in read_chunks(read, plan, registry.overlap(params.method, params) or (0, 0), session):
        if len(aligned) < 2:
            msg = f"fuse_leave_one_out needs at least two sensors, got {len(aligned)}"
            raise StageError(msg)
        out: dict[str, Skeletons] = {}
        for s in aligned:
            rest = {k: v for k, v in aligned.items() if k != s}
            p = method.leave_one_out(params, s, tuple(rest), aligned[s].frame)
            carry = Carry(start=start, core=core, prev=prev.get(s, {}))
            out[s] = fuse_stacked(replace(stack(rest), carry=carry), p).fused
            prev[s] = carry.next
        yield out
