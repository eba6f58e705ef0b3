"""Streaming fusion: one frame in, one fused frame out (live use).

The per-frame estimators are causal: for every method the weights of frame k use frames <= k
only (for ``kinlog`` the variance window ends at the pushed frame, ``KinlogParams.centered =
False``, the default). kinlog's default smoother (``smoother = "cv"``) is a fixed-lag smoother:
the output for frame k needs the fused frames up to k + H, so ``push`` returns the fused frame
of H frames earlier (``None`` while the first H frames are in), and ``flush`` returns the last
H at the end of a session. The result equals the batch form's to rounding (tested to 1e-9):
the same kernels on the same samples, the same causal bone-length window.

With ``smoother = "savgol"`` the old behaviour stays: the fit is skipped unless
``smooth_causal`` (then a causal fit), and the default batch form is centred (docs/fuse.md).

The running sums are the same sequential additions ``np.cumsum`` performs in the batch form, so
the window sums, and hence the variances, match it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from kinlog.errors import ParameterError
from kinlog.joints import JOINT_SETS, JointSet
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse import smoother as sm
from kinlog.stages.fuse.consensus import cross_view_check
from kinlog.stages.fuse.core import cv_setup, fused_state, uses_consensus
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
        ParameterError: ``single`` with a sensor not in ``sensors``, or no sensors.
    """

    def __init__(self, params: FuseParams, sensors: tuple[str, ...] | list[str], n_joints: int,
                 reference: str = "", joint_set: JointSet | None = None) -> None:
        self.params = params
        self.sensors = tuple(sensors)
        if not self.sensors:
            raise ParameterError("StreamingFuser: sensors must not be empty")
        self.n_joints = int(n_joints)
        self.n_floored = 0
        self.n_frames = 0
        s, j = len(self.sensors), self.n_joints
        self._a, self._b = m.pairs(s)
        npairs = self._a.size
        self._single = -1
        if params.method == "single":
            name = params.sensor or reference
            if name not in self.sensors:
                msg = f"fuse parameter sensor={name!r} is not among the streamed sensors ({', '.join(self.sensors)})"
                raise ParameterError(msg)
            self._single = self.sensors.index(name)
        # awf-paper running sums
        self._m = np.zeros((s, j))
        self._rii = np.zeros((s, j))
        self._l = np.zeros((npairs, j))
        self._rij = np.zeros((npairs, j))
        # kinlog cumulative pair moments and the ring of past cumulative values
        w = params.kinlog.window_frames
        if params.kinlog.update_every > 1:
            w = m.block_windows(params.kinlog)[1]  # the ring holds block sums
        self._csum = np.zeros((5, npairs, j))
        self._bcsum = self._csum
        self._bacc = self._csum
        self._var_block = np.full((s, j), np.nan)
        self._ring: deque[np.ndarray] = deque(maxlen=w + 1)
        self._ring.append(self._csum)
        self._kalman = m.KalmanState(j, params.kalman)
        sw = max(params.kinlog.smooth_frames, 1)
        self._smooth_pos: deque[np.ndarray] = deque(maxlen=sw)
        self._smooth_valid: deque[np.ndarray] = deque(maxlen=sw)
        self.lag = 0
        self._cv = None
        if params.method == "kinlog" and params.kinlog.smoother == "cv":
            js = joint_set or next((v for v in JOINT_SETS.values() if len(v.joints) == j), None)
            self._cv = cv_setup(js, params.kinlog.cv, j)
            self.lag = self._cv.half
            n = 2 * self.lag + 1
            # the window as arrays, oldest first: positions zero where invalid, validity code
            self._buf_xz = np.zeros((n, j, 3))
            self._buf_pos: deque[np.ndarray] = deque([np.full((j, 3), np.nan)] * (2 * self.lag), maxlen=n)
            self._buf_ok: deque[np.ndarray] = deque([np.zeros(j, bool)] * (2 * self.lag), maxlen=n)
            self._buf_var: deque[np.ndarray] = deque([np.ones(j)] * (2 * self.lag), maxlen=n)
            self._buf_frames: deque[FusedFrame | None] = deque([None] * (2 * self.lag), maxlen=n)
            self._code = np.zeros(j, dtype=np.int64)
            nb = self._cv.bones.shape[0]
            self._bsum = np.zeros((2, nb))
            self._bring: deque[np.ndarray] = deque([self._bsum], maxlen=params.kinlog.cv.bone_window_frames + 1)

    def push(self, frame_positions: np.ndarray, valid: np.ndarray, state: np.ndarray,
             t_ns: int | None = None) -> FusedFrame:
        """Fuse one frame.

        Args:
            frame_positions: float64 (n_sensors, n_joints, 3), reference frame, metres.
            valid: bool (n_sensors, n_joints).
            state: uint8 (n_sensors, n_joints), TrackingState codes.
            t_ns: the frame's timestamp (ns); needed by ``kalman`` (default: 33.3 ms steps).
        """
        p = self.params
        x = np.asarray(frame_positions, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool) & np.isfinite(x).all(axis=-1)
        x = np.where(valid[..., None], x, np.nan)
        state = np.asarray(state, dtype=np.uint8)
        if t_ns is None:
            t_ns = self.n_frames * 33_333_333
        self.n_frames += 1
        s, j = valid.shape
        if uses_consensus(p):
            rejected, ambiguous = cross_view_check(x, valid, state, p.consensus)
        else:
            rejected, ambiguous = np.zeros((s, j), bool), np.zeros(j, bool)
        v = valid & ~rejected
        var = np.full((s, j), np.nan)
        if p.method == "single":
            raw = np.zeros((s, j))
            raw[self._single] = 1.0
        elif p.method in ("average", "kalman"):
            raw = np.ones((s, j))
        elif p.method == "confidence":
            raw = m.confidence_weights(state, p.confidence)
        elif p.method == "awf-paper":
            var, raw = self._awf(x, v)
        else:
            var, raw = self._kinlog(x, v, state)
        fused, w, n = m.combine(x[None], v[None], raw[None])
        fused, w, n = fused[0], w[0], n[0]
        if p.method == "kinlog" and p.kinlog.smooth_frames > 1 and p.kinlog.smooth_causal:
            self._smooth_pos.append(fused)
            self._smooth_valid.append(n > 0)
            fused = m.smooth_last(np.stack(self._smooth_pos), np.stack(self._smooth_valid),
                                  p.kinlog.smooth_frames, p.kinlog.smooth_order)
        if p.method == "kalman":
            fused = self._kalman.step(int(t_ns), x, v)
            var = np.where(v, 3 * p.kalman.meas_var_m2, np.nan)
        ok = n > 0
        fused[~ok] = np.nan
        fr = FusedFrame(positions=fused, valid=ok, state=fused_state(state, w, ambiguous), weights=w,
                        variances=var, n_sensors=n, cross_view=rejected, index=self.n_frames - 1)
        if self._cv is None:
            return fr
        fvar = sm.fused_variance(w[None], var[None], self._cv.classes, self._cv.r)[0]
        return self._lagged(fused, ok, fvar, fr)

    def flush(self) -> list[FusedFrame]:
        """End of the stream: the frames still held back by the fixed-lag smoother (oldest first)."""
        out = []
        if self._cv is None:
            return out
        j = self.n_joints
        for _ in range(self.lag):
            fr = self._lagged(np.full((j, 3), np.nan), np.zeros(j, bool), np.ones(j), None)
            if fr is not None:
                out.append(fr)
        return out

    def _lagged(self, fused: np.ndarray, ok: np.ndarray, fvar: np.ndarray,
                fr: FusedFrame | None) -> FusedFrame | None:
        """Append a frame to the smoother's window and return the smoothed centre frame."""
        cs = self._cv
        n = 2 * cs.half + 1
        self._buf_pos.append(fused)
        self._buf_ok.append(ok)
        self._buf_var.append(fvar)
        self._buf_frames.append(fr)
        self._buf_xz[:-1] = self._buf_xz[1:]
        self._buf_xz[-1] = np.where(ok[:, None], fused, 0.0)
        self._code = (self._code >> 1) | (ok.astype(np.int64) << (n - 1))
        centre = self._buf_frames[cs.half]
        if centre is None:
            return None
        ok_c = self._buf_ok[cs.half]
        pos = sm.smooth_cv_centre(self._buf_xz, self._code, self._buf_pos[cs.half], ok_c, cs.kernels,
                                  cs.lam, cs.half)
        if cs.bones.shape[0] and cs.p.bone_iterations:
            ln, bok = sm.bone_lengths(pos, ok_c, cs.bones)
            self._bsum = self._bsum + np.stack([bok.astype(np.float64), ln])
            self._bring.append(self._bsum)
            target = sm.bone_targets(self._bsum, self._bring[0], cs.p.bone_min_samples)
            pos = sm.project_bones_frame(pos, ok_c, self._buf_var[cs.half], target, cs.plan,
                                         cs.p.bone_iterations)
        pos[~ok_c] = np.nan
        return FusedFrame(positions=pos, valid=centre.valid, state=centre.state, weights=centre.weights,
                          variances=centre.variances, n_sensors=centre.n_sensors,
                          cross_view=centre.cross_view, index=centre.index)

    def _awf(self, x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, j = v.shape
        a, b = self._a, self._b
        xz = np.where(v[..., None], x, 0.0)
        self._m = self._m + v
        self._rii = self._rii + np.sum(xz * xz, axis=-1)
        both = v[a] & v[b]
        self._l = self._l + both
        self._rij = self._rij + np.sum(xz[a] * xz[b], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            rii = self._rii / self._m
            rij = self._rij / self._l
        defined = self._l > 0
        rz = np.where(defined, rij, 0.0)
        rsum = np.zeros((s, j))
        rcnt = np.zeros((s, j))
        for k in range(a.size):
            rsum[a[k]] += rz[k]
            rsum[b[k]] += rz[k]
            rcnt[a[k]] += defined[k]
            rcnt[b[k]] += defined[k]
        with np.errstate(invalid="ignore", divide="ignore"):
            var = rii - rsum / rcnt
        var[(self._m == 0) | (rcnt == 0)] = np.nan
        var, nf = m._floor(var, v, self.params.var_floor_m2)
        self.n_floored += nf
        with np.errstate(divide="ignore"):
            w = np.where(np.isfinite(var), 1.0 / var, 1.0)
        return var, w

    def _kinlog(self, x: np.ndarray, v: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        d = p.kinlog.update_every
        if d > 1:
            # the batch form's schedule: every frame while the window fills, then per block
            _, wb = m.block_windows(p.kinlog)
            t = self.n_frames - 1
            mom = m.pair_moments(x, v)
            s = v.shape[0]
            if t < wb * d:
                self._csum = self._csum + mom
                pv, c = m.pair_variances(self._csum, p.kinlog.min_pair_samples)
                self._var_block = m.solve_pairs(pv[None], c[None], s, p.kinlog)[0]
            k = t % d
            self._bacc = mom if k == 0 else self._bacc + mom
            if k == d - 1:
                self._bcsum = self._bcsum + self._bacc
                self._ring.append(self._bcsum)
                if t >= wb * d:
                    pv, c = m.pair_variances(self._bcsum - self._ring[0], p.kinlog.min_pair_samples)
                    self._var_block = m.solve_pairs(pv[None], c[None], s, p.kinlog)[0]
            var = self._var_block.copy()
        else:
            self._csum = self._csum + m.pair_moments(x, v)
            self._ring.append(self._csum)
            pv, c = m.pair_variances(self._csum - self._ring[0], p.kinlog.min_pair_samples)
            var = m.solve_pairs(pv[None], c[None], v.shape[0], p.kinlog)[0]
        var, nf = m._floor(var, v, p.var_floor_m2)
        self.n_floored += nf
        eff, w = m.kinlog_raw_weights(var, state, p)
        return eff, w
