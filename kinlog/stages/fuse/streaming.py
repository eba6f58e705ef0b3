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
from kinlog.types import TrackingState

_TRACKED = int(TrackingState.TRACKED)
_INFERRED = int(TrackingState.INFERRED)
_NOT_TRACKED = int(TrackingState.NOT_TRACKED)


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
        self._fast = params.method == "kinlog"
        if self._fast:
            self._init_kinlog_frame(s, j)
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
            self._code_full = (1 << n) - 1
            # per-joint r from the running mean of the fused variance (CvSetup.lam_of)
            self._rsum = np.zeros(j)
            self._rcnt = np.zeros(j)
            self._lam = self._cv.lam.copy()
            self._kernels = self._cv.kernels.copy()
            if self._cv.adaptive:  # the quantized prior until the first block end
                self._lam = self._cv.lam_of(self._rsum, self._rcnt)
                self._kernels = np.stack([sm.full_kernel(n, float(v)) for v in self._lam])
            nb = self._cv.bones.shape[0]
            self._nb = nb
            self._bpa = self._cv.bones[:, 0].copy()
            self._bch = self._cv.bones[:, 1].copy()
            self._bsum = np.zeros((2, nb))
            self._bring: deque[np.ndarray] = deque([self._bsum], maxlen=params.kinlog.cv.bone_window_frames + 1)

    def push(self, frame_positions: np.ndarray, valid: np.ndarray, state: np.ndarray,
             t_ns: int | None = None) -> FusedFrame | None:
        """Fuse one frame (None while the fixed-lag smoother of ``kinlog`` still fills its window).

        Args:
            frame_positions: float64 (n_sensors, n_joints, 3), reference frame, metres.
            valid: bool (n_sensors, n_joints).
            state: uint8 (n_sensors, n_joints), TrackingState codes.
            t_ns: the frame's timestamp (ns); needed by ``kalman`` (default: 33.3 ms steps).
        """
        if self._fast:
            return self._push_kinlog(frame_positions, valid, state)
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
        else:  # awf-paper (kinlog goes through _push_kinlog)
            var, raw = self._awf(x, v)
        fused, w, n = m.combine(x[None], v[None], raw[None])
        fused, w, n = fused[0], w[0], n[0]
        if p.method == "kalman":
            fused = self._kalman.step(int(t_ns), x, v)
            var = np.where(v, 3 * p.kalman.meas_var_m2, np.nan)
        ok = n > 0
        fused[~ok] = np.nan
        return FusedFrame(positions=fused, valid=ok, state=fused_state(state, w, ambiguous), weights=w,
                          variances=var, n_sensors=n, cross_view=rejected, index=self.n_frames - 1)

    def flush(self) -> list[FusedFrame]:
        """End of the stream: the frames still held back by the fixed-lag smoother (oldest first)."""
        out: list[FusedFrame] = []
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
        """Append a frame to the smoother's window and return the smoothed centre frame (the
        centre's own FusedFrame, its positions replaced in place by the smoothed ones)."""
        cs = self._cv
        assert cs is not None, "_lagged runs only with the smoother set up"
        h = cs.half
        self._buf_pos.append(fused)
        self._buf_ok.append(ok)
        self._buf_var.append(fvar)
        self._buf_frames.append(fr)
        buf = self._buf_xz
        buf[:-1] = buf[1:]
        np.multiply(fused, ok[:, None], out=buf[-1])  # 0 where invalid (fused is NaN there)
        if not ok.all():
            buf[-1][~ok] = 0.0
        self._code = (self._code >> 1) | (ok.astype(np.int64) << (2 * h))
        centre = self._buf_frames[h]
        if centre is None:
            return None
        ok_c = self._buf_ok[h]
        if cs.adaptive:  # sm.adaptive_lam, one frame at a time
            self._rsum = self._rsum + np.where(ok_c, self._buf_var[h], 0.0)
            self._rcnt = self._rcnt + ok_c
            if (centre.index + 1) % cs.p.r_every_frames == 0:
                lam = cs.lam_of(self._rsum, self._rcnt)
                for jj in np.nonzero(lam != self._lam)[0]:  # rare: the lam are quantized
                    self._kernels[jj] = sm.full_kernel(2 * h + 1, float(lam[jj]))
                self._lam = lam
        pos = sm.smooth_cv_centre(buf, self._code, self._buf_pos[h], ok_c, self._kernels, self._lam, h,
                                  self._code_full)
        if self._nb and cs.p.bone_iterations:
            d = pos[self._bch] - pos[self._bpa]
            ln = np.sqrt(np.einsum("bk,bk->b", d, d))
            bok = ok_c[self._bpa] & ok_c[self._bch]
            mom = np.empty((2, self._nb))
            mom[0] = bok
            np.multiply(ln, bok, out=mom[1])
            if not bok.all():
                mom[1][~bok] = 0.0
            self._bsum = self._bsum + mom
            self._bring.append(self._bsum)
            target = sm.bone_targets(self._bsum, self._bring[0], cs.p.bone_min_samples)
            pos = sm.project_bones_frame(pos, ok_c, self._buf_var[h], target, cs.plan, cs.p.bone_iterations)
        pos[~ok_c] = np.nan
        centre.positions[...] = pos
        return centre

    # -- kinlog, one frame: the batch form's arithmetic without its per-call overheads ----------

    def _init_kinlog_frame(self, s: int, j: int) -> None:
        """Constants and buffers of :meth:`_push_kinlog` (built once, reused every frame)."""
        cp = self.params.consensus
        self._use_cv_check = uses_consensus(self.params)
        self._lim2 = cp.max_dev_m**2
        c = np.arange(s + 1)
        self._med_lo = np.maximum(c - 1, 0) // 2  # median ranks by number of valid sensors
        self._med_hi = c // 2
        self._jj = np.arange(j)
        self._no_rej = np.zeros((s, j), bool)
        self._no_amb = np.zeros(j, bool)
        self._mom = np.empty((5, self._a.size, j))
        self._var_ok = False  # the cached weights below belong to the current variance estimate
        self._var_eff = np.full((s, j), np.nan)
        self._w_raw = np.zeros((s, j))
        self._low = np.zeros((s, j), bool)
        self._w_pos = False
        self._var_finite = False

    def _variance_step(self, mom: np.ndarray, s: int) -> None:
        """Add one frame's pair moments and re-estimate the variances on the batch form's
        schedule (every frame while the window fills, then once per block of ``update_every``)."""
        p = self.params
        d = p.kinlog.update_every
        if d > 1:
            _, wb = m.block_windows(p.kinlog)
            t = self.n_frames - 1
            if t < wb * d:
                self._csum = self._csum + mom
                self._var_block = m.window_variances(self._csum, s, p.kinlog)
                self._var_ok = False
            k = t % d
            self._bacc = mom.copy() if k == 0 else self._bacc + mom
            if k == d - 1:
                self._bcsum = self._bcsum + self._bacc
                self._ring.append(self._bcsum)
                if t >= wb * d:
                    self._var_block = m.window_variances(self._bcsum - self._ring[0], s, p.kinlog)
                    self._var_ok = False
        else:
            self._csum = self._csum + mom
            self._ring.append(self._csum)
            self._var_block = m.window_variances(self._csum - self._ring[0], s, p.kinlog)
            self._var_ok = False
        if not self._var_ok:
            # what depends on the estimate only, once per estimate (m._floor, kinlog_raw_weights)
            var = self._var_block
            self._low = np.isfinite(var) & (var < p.var_floor_m2)
            self._var = np.where(self._low, p.var_floor_m2, var)
            self._var.setflags(write=False)  # shared by the frames until the next estimate
            if not p.kinlog.state_weights:
                with np.errstate(divide="ignore"):
                    self._w_raw = np.where(np.isfinite(self._var), 1.0 / self._var, 0.0)
                self._w_pos = bool((self._w_raw > 0).all())
            self._var_finite = bool(np.isfinite(self._var).all())
            self._var_ok = True

    def _push_kinlog(self, frame_positions: np.ndarray, valid: np.ndarray, state: np.ndarray
                     ) -> FusedFrame | None:
        """:meth:`push` for method ``kinlog``: the same steps as the batch form (cross-view
        check, pair moments into the running sums, weights, weighted mean, fused variance,
        smoother) on one frame, with what depends only on the variance estimate cached between
        its updates and the single-frame special cases taken (no rejection, all weights > 0)."""
        p = self.params
        x = np.asarray(frame_positions, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool) & np.isfinite(x.sum(axis=-1))
        state = np.asarray(state, dtype=np.uint8)
        self.n_frames += 1
        s = valid.shape[0]
        cnt = valid.sum(axis=0)
        rejected, ambiguous = self._no_rej, self._no_amb
        v = valid
        if self._use_cv_check:
            # coordinate-wise median of the valid sensors (a sort is exact: the batch network's value)
            srt = np.sort(np.where(valid[..., None], x, np.inf), axis=0)
            med = (srt[self._med_lo[cnt], self._jj] + srt[self._med_hi[cnt], self._jj]) * 0.5
            diff = x - med
            dev2 = np.einsum("sjk,sjk->sj", diff, diff)
            far = valid & (dev2 > self._lim2)
            if far.any():  # the rest of cross_view_check
                nfar = far.sum(axis=0)
                many = cnt >= p.consensus.min_sensors
                all_far = many & (nfar == cnt)
                rejected = far & (many & ~all_far)
                two = (cnt == 2) & (nfar > 0)  # two sensors, more than 2 max_dev_m apart
                if two.any() and p.consensus.two_sensors != "keep":
                    rejected, ambiguous = cross_view_check(x, valid, state, p.consensus)
                else:
                    ambiguous = all_far | two
                v = valid & ~rejected
        xz = np.where(v[..., None], x, 0.0)
        # pair moments, fields [both valid, d_x, d_y, d_z, |d|^2] (m.pair_moments)
        mom = self._mom
        a, b = self._a, self._b
        vf = v.astype(np.float64)
        np.multiply(vf[a], vf[b], out=mom[0])
        dd = xz[a] - xz[b]
        dd *= mom[0][..., None]
        mom[1:4] = dd.transpose(2, 0, 1)
        np.einsum("pjk,pjk->pj", dd, dd, out=mom[4])
        self._variance_step(mom, s)
        var = self._var
        self.n_floored += int(np.count_nonzero(self._low & v))
        if p.kinlog.state_weights:
            eff, w_raw = m.kinlog_raw_weights(var, state, p)
            w_pos = False
        else:
            eff, w_raw, w_pos = var, self._w_raw, self._w_pos
        # weighted mean over the valid sensors (m.combine)
        w = np.where(v, w_raw, 0.0)
        tot = w.sum(axis=0)
        ok = tot > 0
        np.divide(w, tot, out=w, where=ok)  # where not ok every weight is 0 already
        used = v if w_pos else w > 0
        xw = xz if w_pos else np.where(used[..., None], x, 0.0)
        fused = np.einsum("sj,sjk->jk", w, xw)
        fused[~ok] = np.nan
        n = used.sum(axis=0).astype(np.uint8)
        # fused_state
        tracked = (used & (state == _TRACKED)).any(axis=0) & ~ambiguous
        st = np.where(ok, np.where(tracked, _TRACKED, _INFERRED), _NOT_TRACKED).astype(np.uint8)
        if p.kinlog.smoother == "savgol" and p.kinlog.smooth_frames > 1 and p.kinlog.smooth_causal:
            self._smooth_pos.append(fused)
            self._smooth_valid.append(ok)
            fused = m.smooth_last(np.stack(self._smooth_pos), np.stack(self._smooth_valid),
                                  p.kinlog.smooth_frames, p.kinlog.smooth_order)
            fused[~ok] = np.nan
        fr = FusedFrame(positions=fused, valid=ok, state=st, weights=w,
                        variances=eff, n_sensors=n, cross_view=rejected, index=self.n_frames - 1)
        if self._cv is None:
            return fr
        # sm.fused_variance: sum_i W_i^2 sigma_i^2 / 3, the class's r where unknown
        if self._var_finite and not p.kinlog.state_weights:
            # the batch form's expression (same operations, same order: the same bits, which
            # the per-joint r of the smoother accumulates)
            fv = np.sum(np.where(w > 0, w * w * var, 0.0), axis=0) / 3.0
        else:
            fv = sm.fused_variance(w[None], eff[None], self._cv.classes, self._cv.r)[0]
        bad = ~(fv > 0)  # also NaN
        if bad.any():
            fv[bad] = self._cv.r[self._cv.classes][bad]
        return self._lagged(fused, ok, fv, fr)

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
