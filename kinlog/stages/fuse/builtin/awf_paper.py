"""``awf-paper``: the paper's adaptive weighted fusion as written (eqs. 6, 17-19)."""

from __future__ import annotations

import numpy as np

from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse.builtin.base import WeightedMethod
from kinlog.stages.fuse.core import Stacked
from kinlog.stages.fuse.params import FuseParams
from kinlog.stages.fuse.streaming import WeightedStream


class AwfPaperStream(WeightedStream):
    """The running sums of eqs. 17-18 (``m.awf_paper_variances`` one frame at a time)."""

    def __init__(self, params: FuseParams, sensors: tuple[str, ...], n_joints: int, consensus: bool) -> None:
        super().__init__(params, sensors, n_joints, consensus)
        s, j = len(self.sensors), self.n_joints
        self._a, self._b = m.pairs(s)
        npairs = self._a.size
        self._m = np.zeros((s, j))
        self._rii = np.zeros((s, j))
        self._l = np.zeros((npairs, j))
        self._rij = np.zeros((npairs, j))

    def weights(self, x: np.ndarray, v: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


class AwfPaper(WeightedMethod):
    """Weights 1 / sigma_i^2 with the paper's cumulative variance estimate."""

    frame_class = AwfPaperStream

    def estimate(self, st: Stacked, valid: np.ndarray, p: FuseParams, centered: bool | None
                 ) -> tuple[np.ndarray, np.ndarray, int]:
        if st.carry is None and st.subset is not None and not self.uses_consensus(p):
            # a leave-one-out: the running sums of all sensors once, this subset's entries
            sub = st.subset
            sums = sub.cache.get("awf-paper")
            if sums is None:
                sums = sub.cache["awf-paper"] = m.awf_paper_sums(sub.full.x, sub.full.valid)
            pk = sub.pair_index()
            mine = [sums[0][:, sub.keep], sums[1][:, sub.keep], sums[2][:, pk], sums[3][:, pk]]
            var, nf = m.awf_paper_from_sums(mine, valid, p.var_floor_m2)
        elif st.carry is None:
            var, nf = m.awf_paper_variances(st.x, valid, p.var_floor_m2)
        else:  # a time chunk: the running sums go on from the previous chunk's
            state = dict(st.carry.prev.get("awf-paper", {}))
            var, nf = m.awf_paper_variances(st.x, valid, p.var_floor_m2, state=state, count=st.carry.core)
            st.carry.next["awf-paper"] = state
        with np.errstate(divide="ignore"):
            w = np.where(np.isfinite(var), 1.0 / var, 1.0)  # NaN only for a lone sensor
        return var, w, nf

    def overlap(self, p: FuseParams) -> tuple[int, int] | None:
        """No overlap: the cumulative sums of eqs. 17-18 are carried from chunk to chunk
        (``Stacked.carry``), the same additions as one whole-session pass."""
        return (0, 0)
