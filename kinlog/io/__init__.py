"""MCAP I/O at the edges: numpy arrays in and out, provenance, atomic writes.

The readers and the writer (numpy, protobuf, the codec) are imported on first use, so what
only looks at provenance (``kinlog.io.peek``, the runner's freshness check) starts at once.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from kinlog.io.provenance import Provenance, input_record, new_session_id, session_id_of, sha256_file

if TYPE_CHECKING:
    from kinlog.io.reader import (
        Recording,
        has_reference,
        has_truth,
        read_calibrations,
        read_fused,
        read_infos,
        read_raw,
        read_reference,
        read_skeletons,
        read_truth,
        read_weights,
    )
    from kinlog.io.writer import McapOut

_LAZY = {"McapOut": "kinlog.io.writer", **{name: "kinlog.io.reader" for name in (
    "Recording", "has_reference", "has_truth", "read_calibrations", "read_fused", "read_infos", "read_raw",
    "read_reference", "read_skeletons", "read_truth", "read_weights")}}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "McapOut", "Provenance", "Recording", "has_reference", "has_truth", "input_record", "new_session_id",
    "read_calibrations", "read_fused", "read_infos", "read_raw", "read_reference", "read_skeletons", "read_truth",
    "session_id_of",
    "read_weights", "sha256_file",
]
