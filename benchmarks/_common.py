"""Helpers shared by the benchmark scripts (timing, tables, a synthetic session)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "false")


def best_of(fn: Callable[[], Any], repeat: int = 3) -> tuple[float, Any]:
    """(smallest wall time in seconds over ``repeat`` calls, the last result)."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def verdict(value: float, target: float, unit: str = "") -> str:
    """'ok' or by how much the target is missed."""
    if value <= target:
        return f"ok (target <= {target:g}{unit})"
    return f"MISSED by {(value / target - 1) * 100:.0f}% ({value:.3g}{unit} against <= {target:g}{unit})"


def synthetic_raws(n_sensors: int = 5, n_frames: int = 1500, n_joints: int = 25, seed: int = 0,
                   bodies: int = 1) -> dict[str, Any]:
    """A RawBodies per sensor with random positions (no simulator needed: I/O cost only)."""
    from kinlog.types import RawBodies

    rng = np.random.default_rng(seed)
    out = {}
    for s in range(n_sensors):
        name = f"kinect{s + 1}"
        pos = rng.normal(0.0, 0.4, size=(n_frames, bodies, n_joints, 3)) + np.array([0.0, 0.0, 2.3])
        state = np.full((n_frames, bodies, n_joints), 2, dtype=np.uint8)
        ids = np.full((n_frames, bodies), 7 + s, dtype=np.uint64)
        t = (np.arange(n_frames, dtype=np.int64) * 33_333_333) + 1_700_000_000_000_000_000 + s * 1_000_000
        out[name] = RawBodies(name, t, t - 5, np.full(n_frames, bodies, dtype=np.int16), ids, pos, state)
    return out


def table(rows: list[tuple[str, ...]], header: tuple[str, ...]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=False)) for r in rows]
    return "\n".join(out)
