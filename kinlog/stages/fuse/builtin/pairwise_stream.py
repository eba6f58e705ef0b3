"""The streaming form of method ``kinlog``: the batch form's arithmetic one frame at a time.

The variance window ends at the pushed frame (causal); the running sums are the same sequential
additions ``np.cumsum`` performs in the batch form, so the window sums, and hence the variances,
match it. The default smoother (``smoother = "cv"``) is a fixed-lag smoother: ``push`` returns
the fused frame of H frames earlier (``None`` while the first H frames are in) and ``flush``
the last H. With ``smoother = "savgol"`` the fit is skipped unless ``smooth_causal`` (then a
causal fit). What depends only on the variance estimate is cached between its updates.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from kinlog.joints import JOINT_SETS, JointSet
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse import smoother as sm
from kinlog.stages.fuse.consensus import cross_view_check
from kinlog.stages.fuse.core import cv_setup
from kinlog.stages.fuse.params import FuseParams
from kinlog.stages.fuse.smoother import CvSetup
from kinlog.stages.fuse.streaming import FusedFrame
from kinlog.types import TrackingState

_TRACKED = int(TrackingState.TRACKED)
_INFERRED = int(TrackingState.INFERRED)
_NOT_TRACKED = int(TrackingState.NOT_TRACKED)


class PairwiseStream:
    """A :class:`~kinlog.stages.fuse.registry.FrameFuser` for method ``kinlog``.

    Args:
        params: FuseParams; sensors: names in the order of the pushed arrays' first axis;
        n_joints: joints per frame; joint_set: the joints' names and bones (the smoother's joint
        classes and bones; default: the known joint set with ``n_joints`` joints, else one class,
        no bones); consensus: run the cross-view check.
    """

    def __init__(self, params: FuseParams, sensors: tuple[str, ...], n_joints: int,
                 joint_set: JointSet | None, consensus: bool) -> None:
        self.params = params
        self.sensors = tuple(sensors)
        self.n_joints = int(n_joints)
        self.n_floored = 0
        self.n_frames = 0
        self.lag = 0
        s, j = len(self.sensors), self.n_joints
        self._a, self._b = m.pairs(s)
        # cumulative pair moments and the ring of past cumulative values
        w = params.pairwise_variance.window_frames
        if params.pairwise_variance.update_every > 1:
            w = m.block_windows(params.pairwise_variance)[1]  # the ring holds block sums
        self._csum = np.zeros((5, self._a.size, j))
        self._bcsum = self._csum
        self._bacc = self._csum
        self._var_block = np.full((s, j), np.nan)
        self._ring: deque[np.ndarray] = deque(maxlen=w + 1)
        self._ring.append(self._csum)
        sw = max(params.pairwise_variance.smooth_frames, 1)
        self._smooth_pos: deque[np.ndarray] = deque(maxlen=sw)
        self._smooth_valid: deque[np.ndarray] = deque(maxlen=sw)
        self._cv: CvSetup | None = None  # the fixed-lag smoother's setup (smoother = "cv")
        self._init_frame(s, j, consensus)
        if params.pairwise_variance.smoother == "cv":
            js = joint_set or next((v for v in JOINT_SETS.values() if len(v.joints) == j), None)
            self._init_cv(js, j)

    def _init_frame(self, s: int, j: int, consensus: bool) -> None:
        """Constants and buffers of :meth:`push` (built once, reused every frame)."""
        cp = self.params.consensus
        self._use_cv_check = consensus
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

    def _init_cv(self, js: JointSet | None, j: int) -> None:
        """The fixed-lag smoother's window buffers, kernels and bone-length sums."""
        cv = self.params.pairwise_variance.cv
        self._cv = self._cs = cs = cv_setup(js, cv, j)
        self.lag = cs.half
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
        self._lam = cs.lam.copy()
        self._kernels = cs.kernels.copy()
        if cs.adaptive:  # the quantized prior until the first block end
            self._lam = cs.lam_of(self._rsum, self._rcnt)
            self._kernels = np.stack([sm.full_kernel(n, float(v)) for v in self._lam])
        nb = cs.bones.shape[0]
        self._nb = nb
        self._bpa = cs.bones[:, 0].copy()
        self._bch = cs.bones[:, 1].copy()
        self._bsum = np.zeros((2, nb))
        self._bring: deque[np.ndarray] = deque([self._bsum], maxlen=cv.bone_window_frames + 1)

    def push(self, x: np.ndarray, valid: np.ndarray, state: np.ndarray, t_ns: int | None = None
             ) -> FusedFrame | None:
        """The batch form's steps on one frame: cross-view check, pair moments into the running
        sums, weights, weighted mean, fused variance, smoother (``t_ns`` is not used)."""
        p = self.params
        x = np.asarray(x, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool) & np.isfinite(x.sum(axis=-1))
        state = np.asarray(state, dtype=np.uint8)
        self.n_frames += 1
        rejected, ambiguous, v = self._cross_view(x, valid, state)
        xz = np.where(v[..., None], x, 0.0)
        self._pair_moments(xz, v)
        self._variance_step(self._mom, valid.shape[0])
        var = self._var
        self.n_floored += int(np.count_nonzero(self._low & v))
        if p.pairwise_variance.state_weights:
            eff, w_raw = m.pairwise_raw_weights(var, state, p)
            w_pos = False
        else:
            eff, w_raw, w_pos = var, self._w_raw, self._w_pos
        fused, w, ok, used = self._weighted_mean(x, xz, v, w_raw, w_pos)
        n = used.sum(axis=0).astype(np.uint8)
        # fused_state
        tracked = (used & (state == _TRACKED)).any(axis=0) & ~ambiguous
        st = np.where(ok, np.where(tracked, _TRACKED, _INFERRED), _NOT_TRACKED).astype(np.uint8)
        fused = self._savgol(fused, ok)
        fr = FusedFrame(positions=fused, valid=ok, state=st, weights=w,
                        variances=eff, n_sensors=n, cross_view=rejected, index=self.n_frames - 1)
        if self._cv is None:
            return fr
        return self._lagged(fused, ok, self._fused_variance(w, eff, var), fr)

    def _cross_view(self, x: np.ndarray, valid: np.ndarray, state: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rejected (s, j), ambiguous (j,), valid after the check (s, j)): ``cross_view_check``
        with the common case (no joint far from the median) taken first."""
        p = self.params
        rejected, ambiguous = self._no_rej, self._no_amb
        if not self._use_cv_check:
            return rejected, ambiguous, valid
        cnt = valid.sum(axis=0)
        # coordinate-wise median of the valid sensors (a sort is exact: the batch network's value)
        srt = np.sort(np.where(valid[..., None], x, np.inf), axis=0)
        med = (srt[self._med_lo[cnt], self._jj] + srt[self._med_hi[cnt], self._jj]) * 0.5
        diff = x - med
        dev2 = np.einsum("sjk,sjk->sj", diff, diff)
        far = valid & (dev2 > self._lim2)
        if not far.any():
            return rejected, ambiguous, valid
        nfar = far.sum(axis=0)
        many = cnt >= p.consensus.min_sensors
        all_far = many & (nfar == cnt)
        rejected = far & (many & ~all_far)
        two = (cnt == 2) & (nfar > 0)  # two sensors, more than 2 max_dev_m apart
        if two.any() and p.consensus.two_sensors != "keep":
            rejected, ambiguous = cross_view_check(x, valid, state, p.consensus)
        else:
            ambiguous = all_far | two
        return rejected, ambiguous, valid & ~rejected

    def _pair_moments(self, xz: np.ndarray, v: np.ndarray) -> None:
        """This frame's pair moments into ``self._mom``: fields [both valid, d_x, d_y, d_z,
        |d|^2] (``m.pair_moments``); ``xz`` positions zero where not ``v``."""
        mom = self._mom
        a, b = self._a, self._b
        vf = v.astype(np.float64)
        np.multiply(vf[a], vf[b], out=mom[0])
        dd = xz[a] - xz[b]
        dd *= mom[0][..., None]
        mom[1:4] = dd.transpose(2, 0, 1)
        np.einsum("pjk,pjk->pj", dd, dd, out=mom[4])

    @staticmethod
    def _weighted_mean(x: np.ndarray, xz: np.ndarray, v: np.ndarray, w_raw: np.ndarray, w_pos: bool
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``m.combine`` on one frame: (fused (j, 3), weights (s, j), ok (j,), used (s, j));
        ``w_pos``: every raw weight is > 0 (then ``xz`` serves as it is)."""
        w = np.where(v, w_raw, 0.0)
        tot = w.sum(axis=0)
        ok = tot > 0
        np.divide(w, tot, out=w, where=ok)  # where not ok every weight is 0 already
        used = v if w_pos else w > 0
        xw = xz if w_pos else np.where(used[..., None], x, 0.0)
        fused = np.einsum("sj,sjk->jk", w, xw)
        fused[~ok] = np.nan
        return fused, w, ok, used

    def _savgol(self, fused: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """The causal Savitzky-Golay fit of the last frames (``smoother = "savgol"`` with
        ``smooth_causal``), else ``fused`` as it is."""
        k = self.params.pairwise_variance
        if not (k.smoother == "savgol" and k.smooth_frames > 1 and k.smooth_causal):
            return fused
        self._smooth_pos.append(fused)
        self._smooth_valid.append(ok)
        fused = m.smooth_last(np.stack(self._smooth_pos), np.stack(self._smooth_valid), k.smooth_frames,
                              k.smooth_order)
        fused[~ok] = np.nan
        return fused

    def _fused_variance(self, w: np.ndarray, eff: np.ndarray, var: np.ndarray) -> np.ndarray:
        """``sm.fused_variance`` on one frame: sum_i W_i^2 sigma_i^2 / 3 (j,), the class's r
        where unknown or not positive."""
        cv = self._cs
        if self._var_finite and not self.params.pairwise_variance.state_weights:
            # the batch form's expression (same operations, same order: the same bits, which
            # the per-joint r of the smoother accumulates)
            fv = np.sum(np.where(w > 0, w * w * var, 0.0), axis=0) / 3.0
        else:
            fv = sm.fused_variance(w[None], eff[None], cv.classes, cv.r)[0]
        bad = ~(fv > 0)  # also NaN
        if bad.any():
            fv[bad] = cv.r[cv.classes][bad]
        return fv

    def _variance_step(self, mom: np.ndarray, s: int) -> None:
        """Add one frame's pair moments and re-estimate the variances on the batch form's
        schedule (every frame while the window fills, then once per block of ``update_every``)."""
        p = self.params
        d = p.pairwise_variance.update_every
        if d > 1:
            _, wb = m.block_windows(p.pairwise_variance)
            t = self.n_frames - 1
            if t < wb * d:
                self._csum = self._csum + mom
                self._var_block = m.window_variances(self._csum, s, p.pairwise_variance)
                self._var_ok = False
            k = t % d
            self._bacc = mom.copy() if k == 0 else self._bacc + mom
            if k == d - 1:
                self._bcsum = self._bcsum + self._bacc
                self._ring.append(self._bcsum)
                if t >= wb * d:
                    self._var_block = m.window_variances(self._bcsum - self._ring[0], s, p.pairwise_variance)
                    self._var_ok = False
        else:
            self._csum = self._csum + mom
            self._ring.append(self._csum)
            self._var_block = m.window_variances(self._csum - self._ring[0], s, p.pairwise_variance)
            self._var_ok = False
        if not self._var_ok:
            self._cache_weights()

    def _cache_weights(self) -> None:
        """What depends on the variance estimate only, once per estimate (``m._floor``,
        ``m.pairwise_raw_weights``)."""
        p = self.params
        var = self._var_block
        self._low = np.isfinite(var) & (var < p.var_floor_m2)
        self._var = np.where(self._low, p.var_floor_m2, var)
        self._var.setflags(write=False)  # shared by the frames until the next estimate
        if not p.pairwise_variance.state_weights:
            with np.errstate(divide="ignore"):
                self._w_raw = np.where(np.isfinite(self._var), 1.0 / self._var, 0.0)
            self._w_pos = bool((self._w_raw > 0).all())
        self._var_finite = bool(np.isfinite(self._var).all())
        self._var_ok = True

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
        cs = self._cs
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
        if cs.adaptive:
            self._adapt_lam(centre.index, ok_c)
        pos = sm.smooth_cv_centre(buf, self._code, self._buf_pos[h], ok_c, self._kernels, self._lam, h,
                                  self._code_full)
        if self._nb and cs.p.bone_iterations:
            pos = self._project_bones(pos, ok_c)
        pos[~ok_c] = np.nan
        centre.positions[...] = pos
        return centre

    def _adapt_lam(self, index: int, ok_c: np.ndarray) -> None:
        """``sm.adaptive_lam`` one frame at a time: the running mean of the centre's fused
        variance, and new kernels at each block end where the quantized lam changed."""
        cs = self._cs
        h = cs.half
        self._rsum = self._rsum + np.where(ok_c, self._buf_var[h], 0.0)
        self._rcnt = self._rcnt + ok_c
        if (index + 1) % cs.p.r_every_frames == 0:
            lam = cs.lam_of(self._rsum, self._rcnt)
            for jj in np.nonzero(lam != self._lam)[0]:  # rare: the lam are quantized
                self._kernels[jj] = sm.full_kernel(2 * h + 1, float(lam[jj]))
            self._lam = lam

    def _project_bones(self, pos: np.ndarray, ok_c: np.ndarray) -> np.ndarray:
        """The bone-length projection of the smoothed centre frame, with the causal window of
        bone-length means updated by this frame."""
        cs = self._cs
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
        return sm.project_bones_frame(pos, ok_c, self._buf_var[cs.half], target, cs.plan, cs.p.bone_iterations)
