"""Streaming fusion: one frame in, one fused frame out (live use).

:class:`StreamingFuser` looks the method up in :mod:`kinlog.stages.fuse.registry` and drives
its per-frame form; a method without one (``FusionMethod.streaming`` false) is refused with a
ParameterError. The per-frame estimators are causal: the weights of frame k use frames <= k
only (for ``kinlog`` the variance window ends at the pushed frame, ``PairwiseVarianceParams.centered =
False``, the default). kinlog's default smoother (``smoother = "cv"``) is a fixed-lag smoother:
the output for frame k needs the fused frames up to k + H, so ``push`` returns the fused frame
of H frames earlier (``None`` while the first H frames are in), and ``flush`` returns the last
H at the end of a session. The result equals the batch form's to rounding (tested to 1e-9):
the same kernels on the same samples, the same causal bone-length window.

With ``smoother = "savgol"`` the old behaviour stays: the fit is skipped unless
``smooth_causal`` (then a causal fit), and the default batch form is centred (docs/fuse.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.errors import ParameterError
from kinlog.joints import JointSet
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse import registry
from kinlog.stages.fuse.consensus import cross_view_check
from kinlog.stages.fuse.core import fused_state
from kinlog.stages.fuse.params import FuseParams


@dataclass(frozen=True, eq=False)
class FusedFrame:
    """One fused frame.

    Attributes:
        positions: float64 (n_joints, 3), NaN where no sensor contributed.
        valid: bool (n_joints,).
        state: uint8 (n_joints,), TrackingState of the fused joint.
        weights: float64 (n_sensors, n_joints), renormalised, 0 where unused.
        variances: float64 (n_sensors, n_joints), m^2, NaN where not estimated.
        n_sensors: uint8 (n_joints,).
        cross_view: bool (n_sensors, n_joints), rejected by the cross-view check.
        index: the frame's index in the stream (0 = first pushed frame); with kinlog's fixed-lag
            smoother it is H behind the frame just pushed.
    """

    positions: np.ndarray
    valid: np.ndarray
    state: np.ndarray
    weights: np.ndarray
    variances: np.ndarray
    n_sensors: np.ndarray
    cross_view: np.ndarray
    index: int = -1


class WeightedStream:
    """A :class:`~kinlog.stages.fuse.registry.FrameFuser` for a weighted mean: the cross-view
    check (when ``consensus``), the method's :meth:`weights`, ``methods.combine``, the method's
    :meth:`finish`. With no override it is ``average``; lag 0.

    Args:
        params: FuseParams; sensors: names in the order of the pushed arrays' first axis;
        n_joints: joints per frame; consensus: run the cross-view check.
    """

    lag = 0

    def __init__(self, params: FuseParams, sensors: tuple[str, ...], n_joints: int, consensus: bool) -> None:
        self.params = params
        self.sensors = tuple(sensors)
        self.n_joints = int(n_joints)
        self.consensus = consensus
        self.n_floored = 0
        self.n_frames = 0

    def weights(self, x: np.ndarray, v: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(variances (s, j) m^2, NaN where none; raw weights (s, j) >= 0) of this frame."""
        return np.full(v.shape, np.nan), np.ones(v.shape)

    def finish(self, t_ns: int, x: np.ndarray, v: np.ndarray, fused: np.ndarray, var: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """(fused (j, 3), variances (s, j)) after the weighted mean (default: unchanged)."""
        return fused, var

    def push(self, x: np.ndarray, valid: np.ndarray, state: np.ndarray, t_ns: int | None = None) -> FusedFrame:
        x = np.asarray(x, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool) & np.isfinite(x).all(axis=-1)
        x = np.where(valid[..., None], x, np.nan)
        state = np.asarray(state, dtype=np.uint8)
        if t_ns is None:
            t_ns = self.n_frames * 33_333_333
        self.n_frames += 1
        s, j = valid.shape
        if self.consensus:
            rejected, ambiguous = cross_view_check(x, valid, state, self.params.consensus)
        else:
            rejected, ambiguous = np.zeros((s, j), bool), np.zeros(j, bool)
        v = valid & ~rejected
        var, raw = self.weights(x, v, state)
        fused, w, n = m.combine(x[None], v[None], raw[None])
        fused, w, n = fused[0], w[0], n[0]
        fused, var = self.finish(int(t_ns), x, v, fused, var)
        ok = n > 0
        fused[~ok] = np.nan
        return FusedFrame(positions=fused, valid=ok, state=fused_state(state, w, ambiguous), weights=w,
                          variances=var, n_sensors=n, cross_view=rejected, index=self.n_frames - 1)

    def flush(self) -> list[FusedFrame]:
        return []


class StreamingFuser:
    """Frame-by-frame fusion with the batch form's estimators (causal variants).

    Args:
        params: FuseParams.
        sensors: sensor names in the order of the pushed arrays' first axis.
        n_joints: joints per frame.
        reference: the reference sensor (``single`` without ``params.sensor``).
        joint_set: the joints' names and bones (kinlog's smoother: joint classes and bones;
            default: the known joint set with ``n_joints`` joints, else one class, no bones).

    Attributes:
        lag: frames between a pushed frame and the frame ``push`` returns (H for kinlog's
            default smoother, else 0).

    Raises:
        ParameterError: no sensors; a method that has no streaming form (the message names the
            methods that have one); ``single`` with a sensor not in ``sensors``.
    """

    def __init__(self, params: FuseParams, sensors: tuple[str, ...] | list[str], n_joints: int,
                 reference: str = "", joint_set: JointSet | None = None) -> None:
        self.params = params
        self.sensors = tuple(sensors)
        if not self.sensors:
            raise ParameterError("StreamingFuser: sensors must not be empty")
        self.n_joints = int(n_joints)
        method = registry.get(params.method)
        if not method.streaming:
            msg = (f"fuse method {params.method!r} has no streaming form (batch only); methods with one: "
                   f"{', '.join(registry.streaming_names())}")
            raise ParameterError(msg)
        self._impl: registry.FrameFuser = method.stream(params, self.sensors, self.n_joints, reference, joint_set)

    @property
    def lag(self) -> int:
        return self._impl.lag

    @property
    def n_floored(self) -> int:
        """Variance estimates raised to ``var_floor_m2`` so far (valid joint-frames)."""
        return self._impl.n_floored

    @property
    def n_frames(self) -> int:
        return self._impl.n_frames

    def push(self, frame_positions: np.ndarray, valid: np.ndarray, state: np.ndarray,
             t_ns: int | None = None) -> FusedFrame | None:
        """Fuse one frame.

        Args:
            frame_positions: float64 (n_sensors, n_joints, 3), reference frame, metres.
            valid: bool (n_sensors, n_joints).
            state: uint8 (n_sensors, n_joints), TrackingState codes.
            t_ns: the frame's timestamp (ns); needed by ``kalman`` (default: 33.3 ms steps).

        Returns:
            The fused frame ``lag`` frames back (None while the first ``lag`` frames are in).
        """
        return self._impl.push(frame_positions, valid, state, t_ns)

    def flush(self) -> list[FusedFrame]:
        """End of the stream: the frames still held back by the fixed-lag smoother (oldest first)."""
        return self._impl.flush()
