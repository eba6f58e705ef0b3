"""Leave-one-sensor-out error: a truth-free accuracy measure that bone-length constraints and
confident-but-wrong inferred limbs cannot game.

For each sensor s: fuse the other sensors, then take the RMS distance from that fusion to
s's own joints where s reported the joint as TRACKED (not inferred) and cleaning kept it (valid),
on the common (reference) timeline, in the reference frame. The score is the mean of the
per-sensor RMS values over the sensors that have any such joint-frame.

Pure numpy: the fusion is passed in as a function, so no stage is imported here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from kinlog.errors import KinlogError
from kinlog.types import Skeletons, TrackingState

FuseFn = Callable[[dict[str, Skeletons]], Skeletons]
LooFn = Callable[[dict[str, Skeletons]], Mapping[str, Skeletons]]


@dataclass
class LooResult:
    """``per_sensor``: sensor -> RMS distance (m), NaN when none of its joints qualify or the
    fusion without it failed (``reasons`` says why); ``rmse_m``: mean over finite per-sensor values."""

    per_sensor: dict[str, float] = field(default_factory=dict)
    n_joint_frames: dict[str, int] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)

    @property
    def rmse_m(self) -> float:
        v = [x for x in self.per_sensor.values() if np.isfinite(x)]
        return float(np.mean(v)) if v else float("nan")


def held_out_mask(sk: Skeletons) -> np.ndarray:
    """bool (n_frames, n_joints): the held-out sensor's joints that count (tracked, kept, finite)."""
    return sk.valid & (sk.state == TrackingState.TRACKED) & _finite(sk.positions)


def _finite(pos: np.ndarray) -> np.ndarray:
    """bool (n_frames, n_joints): all three coordinates finite (``isfinite(pos).all(axis=2)``,
    per axis: a reduction over the length-3 axis is several times slower)."""
    return np.isfinite(pos[..., 0]) & np.isfinite(pos[..., 1]) & np.isfinite(pos[..., 2])


def loo_distance(fused: Skeletons, held_out: Skeletons) -> tuple[float, int]:
    """(RMS distance m, joint-frames used) between a fusion and a held-out sensor on one timeline.

    Both series must share the timeline (same ``t_ns``); raises ValueError otherwise.
    """
    if fused.positions.shape != held_out.positions.shape or not np.array_equal(fused.t_ns, held_out.t_ns):
        msg = (f"fused {fused.positions.shape} and held-out {held_out.sensor} {held_out.positions.shape} "
               "series are not on one timeline")
        raise ValueError(msg)
    m = held_out_mask(held_out) & fused.valid & _finite(fused.positions)
    if not m.any():
        return float("nan"), 0
    # the distances of the counted joint-frames only; the squared norm as three products and
    # adds in axis order, the floats np.linalg.norm's sum over the length-3 axis gives
    e = fused.positions[m] - held_out.positions[m]
    d = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])
    return float(np.sqrt(np.mean(d**2))), int(m.sum())


def leave_one_out(inputs: Mapping[str, Skeletons], fuse_fn: FuseFn,
                  targets: Mapping[str, Skeletons] | None = None, fuse_without: LooFn | None = None) -> LooResult:
    """Leave-one-sensor-out error of a fusion method.

    Args:
        inputs: sensor -> the series the method fuses (aligned, reference timeline and frame).
        fuse_fn: fuses a dict of series into one ``Skeletons`` on the same timeline.
        targets: sensor -> the held-out series to compare against (default ``inputs``); the
            report passes the cleaned+aligned series here so that every method is measured
            against the same joints (those the sensor tracked and cleaning kept).
        fuse_without: optional, sensor -> the fusion of all the others, for all sensors at once
            (what ``fuse_fn`` gives for each subset, sharing the work: the fuse stage's
            ``fuse_leave_one_out``); when it raises a KinlogError, ``fuse_fn`` is called per
            sensor, so that each failing fusion gets its own reason.

    Returns a LooResult; needs two or more sensors (otherwise every entry has a reason).
    """
    res = LooResult()
    targets = targets if targets is not None else inputs
    names = list(inputs)
    every = _fuse_all(inputs, fuse_without) if fuse_without is not None and len(names) > 1 else None
    for s in names:
        if s not in targets:
            res.per_sensor[s] = float("nan")
            res.reasons[s] = "no cleaned series to compare against"
            continue
        rest = {k: v for k, v in inputs.items() if k != s}
        if not rest:
            res.per_sensor[s] = float("nan")
            res.reasons[s] = "needs two or more sensors"
            continue
        try:
            fused = every[s] if every is not None else fuse_fn(rest)
        except KinlogError as err:
            res.per_sensor[s] = float("nan")
            res.reasons[s] = f"fusion without {s} failed: {err}"
            continue
        d, n = loo_distance(fused, targets[s])
        res.per_sensor[s] = d
        res.n_joint_frames[s] = n
        if n == 0:
            res.reasons[s] = f"{s} has no tracked, kept joint where the others' fusion has a value"
    return res


def _fuse_all(inputs: Mapping[str, Skeletons], fuse_without: LooFn) -> Mapping[str, Skeletons] | None:
    """``fuse_without(inputs)``, None when it raises a KinlogError (the caller then fuses per sensor)."""
    try:
        return fuse_without(dict(inputs))
    except KinlogError:
        return None
