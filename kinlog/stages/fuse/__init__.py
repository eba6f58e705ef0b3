"""Fuse stage (paper Section III.C and beyond): the aligned sensors' skeletons -> one skeleton.

Pure numpy: no mcap, rerun or kinlog.io here. Methods (:mod:`kinlog.stages.fuse.registry`; the
built-in ones in :mod:`kinlog.stages.fuse.builtin`): ``single``, ``average`` (the paper's AF),
``awf-paper`` (the paper's AWF, eqs. 6, 17-19), ``confidence`` (tracking-state weights),
``kalman`` (ref. [15]), ``kinlog`` (default: windowed pairwise-difference variances, tracking-state
inflation and a cross-view consistency check). See docs/fuse.md.
"""

from typing import Any

from kinlog.stages.fuse.core import FuseResult, fuse
from kinlog.stages.fuse.loo import fuse_leave_one_out, fuse_others
from kinlog.stages.fuse.params import FuseParams, params_from_dict
from kinlog.stages.fuse.streaming import FusedFrame, StreamingFuser

__all__ = [
    "METHODS", "FuseParams", "FuseResult", "FusedFrame", "StreamingFuser", "fuse", "fuse_leave_one_out",
    "fuse_others", "params_from_dict",
]


def __getattr__(name: str) -> Any:
    # METHODS: the registered method names, looked up when asked (a method registered later
    # is among them; kinlog.stages.fuse.registry.names)
    if name == "METHODS":
        from kinlog.stages.fuse.registry import names

        return names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
