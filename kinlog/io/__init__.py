"""MCAP I/O at the edges: numpy arrays in and out, provenance, atomic writes.

The readers and the writer (numpy, protobuf, the codec) are imported on first use, so what
only looks at provenance (``kinlog.io.peek``, the runner's freshness check) starts at once.
"""

from __future__ import annotations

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

_READER = ("Recording", "has_reference", "has_truth", "read_calibrations", "read_fused", "read_infos", "read_raw",
           "read_reference", "read_skeletons", "read_truth", "read_weights")


def __getattr__(name: str) -> Any:
    if name == "McapOut":
        from kinlog.io import writer

        value = writer.McapOut
    elif name in _READER:
        from kinlog.io import reader

        value = getattr(reader, name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


__all__ = [
    "McapOut", "Provenance", "Recording", "has_reference", "has_truth", "input_record", "new_session_id",
    "read_calibrations", "read_fused", "read_infos", "read_raw", "read_reference", "read_skeletons", "read_truth",
    "session_id_of",
    "read_weights", "sha256_file",
]
