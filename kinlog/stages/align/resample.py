"""Resampling a sensor's skeletons onto the reference timeline.

Each reference time is mapped to the sensor's host clock (:class:`ClockFit`), and every joint
is interpolated linearly between its nearest valid samples before and after, provided those
two samples are at most ``max_gap_s`` apart on the sensor's clock. Longer gaps (dropped
frames, a lost body, a long run of rejected samples) stay missing: ``Reason.GAP`` when the
sensor gave frames but none close enough, the sensor's own reason when the nearest frame had
rejected the joint, ``Reason.MISSING`` outside the sensor's recording.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kinlog.stages.align.timesync import ClockFit
from kinlog.types import Correction, Reason, Skeletons, TrackingState

_EXACT_NS = 1000.0  # a reference time within 1 us of a sensor frame takes that frame as is
_CHUNK = 8192  # reference frames per chunk of the (frames, joints, 3) temporaries


def nominal_period_ns(t_ns: np.ndarray) -> float:
    """The sensor's frame period (median timestamp step), ns; NaN with fewer than 2 frames."""
    d = np.diff(np.asarray(t_ns, dtype=np.int64))
    d = d[d > 0]
    return float(np.median(d)) if d.size else float("nan")


def dropped_frames(t_ns: np.ndarray, period_ns: float | None = None) -> int:
    """Frames missing from a timestamp series: sum over steps of round(step / period) - 1."""
    period = nominal_period_ns(t_ns) if period_ns is None else period_ns
    if not np.isfinite(period) or period <= 0:
        return 0
    k = np.rint(np.diff(np.asarray(t_ns, dtype=np.int64)) / period)
    return int(np.clip(k - 1, 0, None).sum())


class Geometry(NamedTuple):
    """Where reference times fall among a sensor's frames (:func:`frame_geometry`).

    ts, q: float64 sensor host times of its frames and of the reference times, relative to
    the clock's t0; il, ir: the frames before (at) and after each reference time; inside:
    within the sensor's recording; hit_l, hit_r: within 1 us of frame il / ir.
    """

    ts: np.ndarray
    q: np.ndarray
    il: np.ndarray
    ir: np.ndarray
    inside: np.ndarray
    hit_l: np.ndarray
    hit_r: np.ndarray


def frame_geometry(t_ns: np.ndarray, clock: ClockFit, ref_t_ns: np.ndarray) -> Geometry:
    """The sensor frames (host times ``t_ns``) around each reference time of ``ref_t_ns``."""
    ts = (np.asarray(t_ns, dtype=np.int64) - clock.t0_ns).astype(np.float64)
    q = clock.to_host_rel(np.asarray(ref_t_ns, dtype=np.int64))
    n = ts.size
    i = np.searchsorted(ts, q, side="right") - 1  # last sensor frame at or before q
    inside = (q >= ts[0] - _EXACT_NS) & (q <= ts[-1] + _EXACT_NS)
    il = np.clip(i, 0, n - 1)
    ir = np.clip(i + 1, 0, n - 1)
    return Geometry(ts, q, il, ir, inside, np.abs(q - ts[il]) <= _EXACT_NS, np.abs(ts[ir] - q) <= _EXACT_NS)


def valid_brackets(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int32 (n, J) per frame and joint: the last valid frame at or before it (-1 if none) and
    the first at or after it (n if none)."""
    n = valid.shape[0]
    idx = np.broadcast_to(np.arange(n, dtype=np.int32)[:, None], valid.shape)
    prev = np.maximum.accumulate(np.where(valid, idx, np.int32(-1)), axis=0)
    nxt = np.minimum.accumulate(np.where(valid, idx, np.int32(n))[::-1], axis=0)[::-1]
    return prev, nxt


def interpolate(positions: np.ndarray, valid: np.ndarray, brackets: tuple[np.ndarray, np.ndarray], geo: Geometry,
                gap_ns: float, rows: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
    """The joints at the geometry's reference times ``rows``: linear between the nearest valid
    samples before and after when those are at most ``gap_ns`` apart, a valid sample itself on
    an exact hit. positions float64 (n, J, 3) (or (n, J, d): any values per joint), valid bool
    (n, J) (finite where True), brackets = :func:`valid_brackets` (valid). Returns (float64
    (m, J, 3) (or d) NaN where missing, bool (m, J))."""
    prev, nxt = brackets
    ts, q = geo.ts, geo.q[rows]
    il, ir, inside = geo.il[rows], geo.ir[rows], geo.inside[rows]
    n, nj = valid.shape
    # gathers with np.take on flat indices: the same elements as fancy indexing, a few times faster
    pp = np.take(prev, il, axis=0)
    nx = np.where((il + 1 <= n - 1)[:, None], np.take(nxt, np.clip(il + 1, 0, n - 1), axis=0), n)
    pc = np.clip(pp, 0, n - 1)
    nc = np.clip(nx, 0, n - 1)
    t_pc = np.take(ts, pc)
    span = np.take(ts, nc) - t_pc
    ok = (pp >= 0) & (nx < n) & (span <= gap_ns) & inside[:, None]
    a = np.where(span > 0, (q[:, None] - t_pc) / np.where(span > 0, span, 1.0), 0.0)
    flat = positions.reshape(n * nj, -1)  # (clean's cross-view pass adds a 4th value per joint)
    cols = np.arange(nj)
    p0 = np.take(flat, pc.astype(np.intp) * nj + cols, axis=0)
    out = np.take(flat, nc.astype(np.intp) * nj + cols, axis=0)
    out -= p0
    out *= a[..., None]
    out += p0
    # exact hits of valid samples take the sample itself (only the hit rows are touched)
    for hit, k in ((geo.hit_l[rows], il), (geo.hit_r[rows], ir)):
        hr = np.flatnonzero(hit & inside)
        if hr.size == 0:
            continue
        use = np.take(valid, k[hr], axis=0)
        out[hr] = np.where(use[..., None], np.take(positions, k[hr], axis=0), out[hr])
        ok[hr] |= use
    out[~ok] = np.nan
    return out, ok


def resample(sk: Skeletons, ref_t_ns: np.ndarray, clock: ClockFit, max_gap_s: float, *,
             exact: bool = False) -> Skeletons:
    """``sk`` on the reference timeline ``ref_t_ns`` (int64 (m,)), still in the sensor's frame.

    Resampled frames carry ``Correction.INTERPOLATED`` (plus the corrections of the two
    frames they come from); ``exact=True`` (the reference itself) copies frames without
    interpolating. Returns a Skeletons with ``t_ns = ref_t_ns``.
    """
    ref_t_ns = np.asarray(ref_t_ns, dtype=np.int64)
    m, nj = ref_t_ns.size, sk.n_joints
    if exact:
        return sk.with_(t_ns=ref_t_ns.copy())
    geo = frame_geometry(sk.t_ns, clock, ref_t_ns)
    ts, il, ir, inside, hit_l, hit_r = geo.ts, geo.il, geo.ir, geo.inside, geo.hit_l, geo.hit_r
    gap_ns = max_gap_s * 1e9
    near = np.where(np.abs(geo.q - ts[il]) <= np.abs(ts[ir] - geo.q), il, ir)
    valid = sk.valid & np.isfinite(sk.positions).all(axis=2)
    brackets = valid_brackets(valid)

    pos = np.empty((m, nj, 3))
    ok = np.empty((m, nj), dtype=bool)
    reason = np.empty((m, nj), dtype=np.uint8)
    frame_gap = (ts[ir] - ts[il]) > gap_ns
    # chunks of reference frames: the (frames, joints, 3) temporaries stay bounded on long sessions
    for c0 in range(0, m, _CHUNK):
        c1 = min(m, c0 + _CHUNK)
        inc = inside[c0:c1]
        pos[c0:c1], okc = interpolate(sk.positions, valid, brackets, geo, gap_ns, slice(c0, c1))
        ok[c0:c1] = okc

        near_reason = np.take(sk.reason, near[c0:c1], axis=0)
        rc = np.where(near_reason != Reason.OK, near_reason, Reason.GAP).astype(np.uint8)
        rc = np.where(frame_gap[c0:c1, None] & (near_reason == Reason.OK), np.uint8(Reason.GAP), rc)
        rc = np.where(inc[:, None], rc, np.uint8(Reason.MISSING))
        reason[c0:c1] = np.where(okc, np.uint8(Reason.OK), rc)

    state = np.where(inside[:, None], np.take(sk.state, near, axis=0),
                     np.uint8(TrackingState.NOT_TRACKED)).astype(np.uint8)
    exact_frame = hit_l | hit_r
    corr = (sk.correction[il] | sk.correction[ir]).astype(np.uint8)
    corr = np.where(exact_frame, sk.correction[near], corr | np.uint8(Correction.INTERPOLATED))
    corr = np.where(inside, corr, np.uint8(0)).astype(np.uint8)
    body = np.where(inside, sk.body_id[near], np.uint64(0)).astype(np.uint64)
    return Skeletons(
        sensor=sk.sensor, t_ns=ref_t_ns.copy(), positions=pos, valid=ok, reason=reason, state=state,
        correction=corr, body_id=body, frame=sk.frame, joint_set=sk.joint_set,
    )
