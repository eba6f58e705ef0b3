"""The cross-view pass's work that its rounds share: each sensor in the reference frame, the
resampling geometry, and the resampled others.

Every round of the cross-view pass resamples each other sensor at each judged sensor's frame
times (align's rule, :func:`kinlog.stages.align.resample.interpolate`). From one round to the
next an other's series changes only where the previous round's calls left its samples out,
or where its legs were relabelled: a few joints. Resampling works joint by joint (each
joint's brackets and weights are its own), so the joints whose samples did not change keep
the values of the last round and only the others are resampled again: the same values as
resampling everything.

Pure numpy, like the pass; arrays in the reference frame with aligned labels.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from kinlog.stages.align.resample import Geometry, interpolate, valid_brackets
from kinlog.stages.clean.arrays import finite3, rep3
from kinlog.types import RigidTransform


@dataclasses.dataclass(eq=False)
class _Source:
    """One other sensor's series as last resampled (``version`` counts its changes).

    Attributes:
        src: float64 (n, J, d) (d = 3 coordinates, or 4 with an INFERRED flag); valid: bool (n, J).
        version: how many different series this sensor has had; changed: int (k,), the joints
            that differ between version - 1 and this one.
        brackets: ``valid_brackets(valid)``, made when first needed (None before).
        part: the changed joints' (src, valid, brackets), made when first needed.
    """

    src: np.ndarray
    valid: np.ndarray
    version: int
    changed: np.ndarray
    brackets: tuple[np.ndarray, np.ndarray] | None = None
    part: tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None

    def whole(self) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """(src, valid, brackets) of every joint."""
        if self.brackets is None:
            self.brackets = valid_brackets(self.valid)
        return self.src, self.valid, self.brackets

    def changed_part(self) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """(src, valid, brackets) of the changed joints only (shared by every judged sensor)."""
        if self.part is None:
            v = self.valid[:, self.changed]
            self.part = (self.src[:, self.changed], v, valid_brackets(v))
        return self.part


@dataclasses.dataclass(eq=False)
class _Resampled:
    """One (other, judged, frame block) resampling: from its other's ``version``; x, ok read-only."""

    version: int
    x: np.ndarray
    ok: np.ndarray


def changed_joints(src0: np.ndarray, valid0: np.ndarray, src1: np.ndarray, valid1: np.ndarray) -> np.ndarray:
    """int (k,): the joints whose resampled values may differ between two versions of a series
    (src float (n, J, d), valid bool (n, J)): the valid samples differ, or a valid sample's
    value (resampling reads the values of valid samples only)."""
    diff = valid0 != valid1
    same_ok = valid1 & ~diff
    for d in range(src1.shape[2]):
        diff |= same_ok & (src0[..., d] != src1[..., d])
    return np.flatnonzero(diff.any(axis=0))


class Resampler:
    """What the rounds of one cross-view pass share (one session's sensors, named).

    ``geometry``: (other, judged) -> Geometry, filled by the caller (it depends only on the
    timestamps and clocks). :meth:`placed`: a sensor's samples in the reference frame.
    :meth:`resample`: an other's joints at the judged sensor's frames, resampling only the
    joints that changed since that pair was last resampled.
    """

    def __init__(self) -> None:
        self.geometry: dict[tuple[str, str], Geometry] = {}
        self._sources: dict[str, _Source] = {}
        self._done: dict[tuple[str, str, int], _Resampled] = {}
        self._placed: dict[str, tuple[Any, ...]] = {}

    def placed(self, s: str, positions: np.ndarray, valid: np.ndarray,
               transform: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
        """Sensor ``s``'s samples (positions float64 (n, J, 3) m in its own frame, valid bool
        (n, J)) in the reference frame: (float64 (n, J, 3), NaN where not valid or not finite;
        bool (n, J) valid and finite), read-only; made once while the same arrays and
        transform are given."""
        hit = self._placed.get(s)
        if hit is not None and hit[0] is positions and hit[1] is valid and hit[2] is transform:
            return hit[3], hit[4]
        ok = valid & finite3(positions)
        pos = transform.apply(np.where(rep3(ok), positions, np.nan))
        pos.flags.writeable = False
        ok.flags.writeable = False
        self._placed[s] = (positions, valid, transform, pos, ok)
        return pos, ok

    def _source(self, k: str, src: np.ndarray, valid: np.ndarray) -> _Source:
        """The state of other ``k`` with this series (a new version when it differs)."""
        last = self._sources.get(k)
        if last is not None and last.src is src and last.valid is valid:
            return last
        if last is None or last.src.shape != src.shape or last.valid.shape != valid.shape:
            new = _Source(src, valid, (last.version + 1) if last else 0, np.arange(valid.shape[1]))
        else:
            new = _Source(src, valid, last.version + 1, changed_joints(last.src, last.valid, src, valid))
        self._sources[k] = new
        return new

    def resample(self, k: str, s: str, src: np.ndarray, valid: np.ndarray, gap_ns: float,
                 rows: slice) -> tuple[np.ndarray, np.ndarray]:
        """Other ``k`` (src float64 (n, J, d) reference frame, valid bool (n, J)) at the frames
        ``rows`` of the judged sensor ``s`` (``geometry[(k, s)]``), joints linear between valid
        samples at most ``gap_ns`` apart: (float64 (m, J, d) NaN where missing, bool (m, J)),
        read-only (shared with later rounds)."""
        st = self._source(k, src, valid)
        geo = self.geometry[(k, s)]
        key = (k, s, rows.start or 0)
        last = self._done.get(key)
        if last is not None and last.version == st.version:
            return last.x, last.ok
        if last is not None and last.version == st.version - 1 and last.x.shape[1] == valid.shape[1]:
            cols = st.changed
            if cols.size == 0:
                x, ok = last.x, last.ok
            else:
                xs, oks = interpolate(*st.changed_part(), geo, gap_ns, rows)
                x, ok = last.x.copy(), last.ok.copy()
                x[:, cols] = xs
                ok[:, cols] = oks
        else:
            x, ok = interpolate(*st.whole(), geo, gap_ns, rows)
        x.flags.writeable = False
        ok.flags.writeable = False
        self._done[key] = _Resampled(st.version, x, ok)
        return x, ok
