"""Clock offset and drift of a sensor relative to the reference, from pose-invariant signals.

The sensor's pose in the reference frame is unknown when the clocks are estimated, so the
signals must not depend on it: distances between joints are the same in every frame. Two
kinds are used, each a channel:

- symmetric distances (ankle-ankle, knee-knee, foot-foot, wrist-wrist, elbow-elbow): blind
  to any left/right labelling, periodic with the step (~0.55 s);
- lateral distances (hip-ankle and hip-foot of each leg: the leg shortens as the knee flexes
  in swing): periodic with the stride (~1.1 s), so they break the step alias of the
  symmetric channels. Their left/right assignment is tried both ways, so a sensor whose
  labels are mirrored relative to the reference still synchronises (and the better
  assignment is a relative mirror cue).

Each channel is interpolated onto a uniform grid (``signal_rate_hz``) and the mean Pearson
correlation over channels is evaluated at every lag inside the documented search window;
the peak is refined with a parabola through its neighbours (sub-sample precision). Drift is
a linear fit of offsets estimated in sliding windows.

Clock model (``Calibration`` convention): reference time = host - offset - drift * (host - t0),
with t0 the sensor's first host timestamp; offset and t0 in ns, drift in s/s.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from kinlog.errors import StageError
from kinlog.joints import JointSet, role
from kinlog.stages.align.params import TimeSyncParams
from kinlog.types import Calibration, Skeletons, TrackingState

log = logging.getLogger(__name__)

# the coarse search's joints: the lower trunk (no left/right, little limb swing; the chest
# turns with the arm swing, which repeats with the gait: pelvis + chest let 5 of 1000 simulated
# sensor pairs prefer a stride alias, pelvis + spine mid none); other joint sets: the pelvis
_TRUNK_JOINTS = {"kinect_v2": ("SpineBase", "SpineMid"), "azure_kinect": ("PELVIS", "SPINE_NAVEL")}
_SYMMETRIC_KEYS = ("Ankle", "Knee", "Foot", "Wrist", "Elbow", "ANKLE", "KNEE", "FOOT", "WRIST", "ELBOW")


@dataclass(frozen=True, eq=False)
class ClockFit:
    """A sensor's clock relative to the reference.

    Attributes:
        offset_ns: host - reference at host time t0_ns, ns.
        drift: s/s.
        t0_ns: the sensor's first host timestamp, ns.
        offset_std_ns: standard error of offset_ns (from the windowed offsets), ns; NaN if unknown.
        drift_std: standard error of drift; NaN if not fitted.
        peak_corr: mean Pearson r at the global peak.
        peak_margin: peak r minus the best other local maximum in the search window.
        lateral_swapped: the lateral channels correlated better with left/right exchanged.
        method: ``"xcorr"`` (estimated), ``"assumed"`` (timesync disabled) or ``"calibration"``
            (taken from a given calibration).
        window_t_ns, window_offset_ns: int64 (n_windows,): window centre (sensor host time)
            and its local offset, for plots; empty when not estimated.
    """

    offset_ns: int
    drift: float
    t0_ns: int
    offset_std_ns: float = float("nan")
    drift_std: float = float("nan")
    peak_corr: float = float("nan")
    peak_margin: float = float("nan")
    lateral_swapped: bool = False
    method: str = "xcorr"
    window_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    window_offset_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def to_reference(self, host_t_ns: np.ndarray) -> np.ndarray:
        """Reference-clock times (float64 ns) of sensor host times (int64 ns)."""
        h = np.asarray(host_t_ns, dtype=np.int64) - self.t0_ns
        return (h - self.offset_ns - self.drift * h) + float(self.t0_ns)

    def to_host_rel(self, ref_t_ns: np.ndarray) -> np.ndarray:
        """Sensor host times of reference times, as float64 ns relative to t0_ns."""
        u = (np.asarray(ref_t_ns, dtype=np.int64) - self.t0_ns).astype(np.float64)
        return (u + self.offset_ns) / (1.0 - self.drift)


def identity_clock(sk: Skeletons) -> ClockFit:
    """The clock of a sensor that is the reference or assumed synchronous."""
    t0 = int(sk.t_ns[0]) if sk.n_frames else 0
    return ClockFit(0, 0.0, t0, 0.0, 0.0, method="assumed")


def signal_channels(js: JointSet) -> tuple[list[tuple[int, int]], list[tuple[int, int]], list[tuple[int, int]]]:
    """(symmetric pairs, lateral pairs, lateral pairs with left/right exchanged) of joint indices."""
    mir = js.mirror
    sym = [(i, int(mir[i])) for i, n in enumerate(js.joints)
           if mir[i] > i and any(k in n for k in _SYMMETRIC_KEYS)]
    lat: list[tuple[int, int]] = []
    lat_sw: list[tuple[int, int]] = []
    for a, b in (("hip", "ankle"), ("hip", "foot"), ("hip", "knee")):
        try:
            pairs = [(role(js, f"{a}_l"), role(js, f"{b}_l")), (role(js, f"{a}_r"), role(js, f"{b}_r"))]
        except KeyError:
            continue
        if a == "hip" and b == "knee":
            continue  # thigh length is constant: no signal
        lat += pairs
        lat_sw += pairs[::-1]
    return sym, lat, lat_sw


def _on_grid(t_s: np.ndarray, sig: np.ndarray, grid_s: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Linear interpolation of each column of sig (n, c) at grid times; NaN across long gaps."""
    out = np.full((grid_s.size, sig.shape[1]), np.nan)
    for c in range(sig.shape[1]):
        ok = np.isfinite(sig[:, c])
        if ok.sum() < 2:
            continue
        ts, vs = t_s[ok], sig[ok, c]
        i = np.searchsorted(ts, grid_s, side="right") - 1
        inside = (i >= 0) & (i < ts.size - 1)
        i = np.clip(i, 0, ts.size - 2)
        gap = ts[i + 1] - ts[i]
        a = (grid_s - ts[i]) / gap
        v = vs[i] + a * (vs[i + 1] - vs[i])
        good = inside & (gap <= max_gap_s)
        out[good, c] = v[good]
    return out


_N_SUMS = 6  # n, sum x, sum y, sum x^2, sum y^2, sum xy
_BATCH_CELLS = 300_000  # cells per FFT batch of blocks: the ~12 work arrays stay ~ 5 MB each


def _block_sums(r: np.ndarray, s: np.ndarray, lag0: int, n_lags: int, block: int,
                pairs: np.ndarray | None = None) -> np.ndarray:
    """Raw sums of the masked Pearson correlation between r[k] and s[k + lag], per block of r.

    r: (nr, c), s: (ns, c), NaN = missing; lags lag0 .. lag0 + n_lags - 1 (s index minus r
    index). Block b holds r indices [b * block, (b + 1) * block). Returns float64
    (n_blocks, n_lags, c, 6): pair count n, sum x, sum y, sum x^2, sum y^2, sum xy over the
    pairs valid in both. Each sum is a cross-correlation of the (zero-filled) signal, its
    square or its mask with the other side's mask or signal, computed with real FFTs of
    length ~ block + n_lags per block (O(n log block) for the whole series, where the lag-by-lag
    loop was O(n * n_lags)). Sums over blocks give any window made of whole blocks.
    pairs: int (p, 2), (column of r, column of s) of each channel instead (r and s may then
    have different columns; the result has p channels): each column's spectra are computed
    once, whatever the pairs it is in (each transform is per column, so the sums are the same
    as with the columns paired one to one).
    """
    from scipy import fft as sp_fft  # here, not at import: a no-op `kinlog run` needs no scipy

    nr, nc = r.shape
    nb = max(1, -(-nr // block))
    seg = block + n_lags - 1
    nfft = sp_fft.next_fast_len(seg, real=True)
    out = np.empty((nb, n_lags, nc if pairs is None else len(pairs), _N_SUMS))
    step = max(1, _BATCH_CELLS // max(nfft * nc, 1))

    def padded(x: np.ndarray, start: int, length: int) -> tuple[np.ndarray, np.ndarray]:
        """x[start:start + length] zero-filled, and its validity mask as float (missing outside x)."""
        v = np.zeros((length, x.shape[1]))
        m = np.zeros((length, x.shape[1]))
        lo, hi = max(0, -start), min(length, x.shape[0] - start)
        if hi > lo:
            part = x[start + lo:start + hi]
            ok = np.isfinite(part)
            v[lo:hi] = np.where(ok, part, 0.0)
            m[lo:hi] = ok
        return v, m

    # batches of blocks, each padded on its own: no full-length zero-filled copies
    for b0 in range(0, nb, step):
        b1 = min(nb, b0 + step)
        rz, rm = padded(r, b0 * block, (b1 - b0) * block)
        rr = rz.reshape(b1 - b0, block, nc)
        rmm = rm.reshape(b1 - b0, block, nc)
        sz, sm = padded(s, b0 * block + lag0, (b1 - b0 - 1) * block + seg)
        idx = (np.arange(b1 - b0) * block)[:, None] + np.arange(seg)[None, :]
        ss, smm = sz[idx], sm[idx]
        fx, fxx, fmr = (np.conj(sp_fft.rfft(a, n=nfft, axis=1)) for a in (rr, rr * rr, rmm))
        fy, fyy, fms = (sp_fft.rfft(a, n=nfft, axis=1) for a in (ss, ss * ss, smm))
        if pairs is not None:
            fx, fxx, fmr = (f[:, :, pairs[:, 0]] for f in (fx, fxx, fmr))
            fy, fyy, fms = (f[:, :, pairs[:, 1]] for f in (fy, fyy, fms))
        for k, prod in enumerate((fmr * fms, fx * fms, fmr * fy, fxx * fms, fmr * fyy, fx * fy)):
            out[b0:b1, :, :, k] = sp_fft.irfft(prod, n=nfft, axis=1)[:, :n_lags]
    return out


def _pearson(sums: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Pearson r, pair counts) from raw sums (..., 6) of :func:`_block_sums`; NaN where < 10 pairs."""
    n, sx, sy, sxx, syy, sxy = np.moveaxis(sums, -1, 0)
    n = np.rint(n)
    nn = np.maximum(n, 1.0)
    vx = sxx - sx * sx / nn
    vy = syy - sy * sy / nn
    cov = sxy - sx * sy / nn
    # FFT round-off leaves ~1e-12 where a channel is constant over the pairs: no variance
    tol = 1e-9 * nn
    ok = (vx > tol) & (vy > tol)
    rr = np.where(ok, cov / np.sqrt(np.where(ok, vx * vy, 1.0)), 0.0)
    rr = np.clip(rr, -1.0, 1.0)
    return np.where(n >= 10, rr, np.nan), n.astype(np.int64)


def _corr_curves(r: np.ndarray, s: np.ndarray, lags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel Pearson r between r[k] and s[k + lag], and overlap counts.

    r: (nr, c), s: (ns, c) on grids with the same step, s's index 0 aligned with r's index 0 at
    lag 0; lags: consecutive ints. NaN = missing. Returns (curves (n_lags, c), counts
    (n_lags, c)); NaN where < 10 pairs.
    """
    lags = np.asarray(lags, dtype=np.int64)
    sums = _block_sums(r, s, int(lags[0]), int(lags.size), max(r.shape[0], 1)).sum(axis=0)
    return _pearson(sums)


def _combine(curves: np.ndarray, counts: np.ndarray, weights: np.ndarray | None = None,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quality-weighted mean of per-channel curves: weight = SNR r^2 / (1 - r^2) of the channel's best r,
    times its share of the samples.

    A channel that correlates at no lag (an arm the cleaner left noisy, a joint barely
    tracked) then hardly counts. Returns (curve (n_lags,), counts (n_lags,), weights (c,)).
    """
    best = np.clip(np.nanmax(np.where(np.isfinite(curves), curves, -1.0), axis=0), 0.0, 0.995)
    share = counts.max(axis=0) / max(int(counts.max()), 1)
    w = best ** 2 / (1.0 - best ** 2) * share if weights is None else weights  # SNR power ratio
    if not (w > 0).any():
        return np.full(curves.shape[0], np.nan), counts.max(axis=1), w
    c = np.where(np.isfinite(curves), curves, 0.0)
    have = np.isfinite(curves)
    wsum = (have * w).sum(axis=1)
    curve = np.where(wsum > 0, (c * w).sum(axis=1) / np.where(wsum > 0, wsum, 1.0), np.nan)
    return curve, counts.max(axis=1), w


def _peak(curve: np.ndarray) -> tuple[int, float, float, float] | None:
    """(index, refined fractional index, refined value, margin over other local maxima) or None."""
    c = np.where(np.isfinite(curve), curve, -np.inf)
    if c.size < 3 or not np.isfinite(c).any():
        return None
    i = int(np.argmax(c))
    if i == 0 or i == c.size - 1 or not (np.isfinite(c[i - 1]) and np.isfinite(c[i + 1])):
        return None  # the best lag is at the window's edge: no peak inside the window
    y0, y1, y2 = c[i - 1], c[i], c[i + 1]
    den = y0 - 2 * y1 + y2
    d = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    d = float(np.clip(d, -0.5, 0.5))
    val = float(y1 - 0.25 * (y0 - y2) * d)
    # other local maxima (and the window edges) compete with the peak
    inner = (c[1:-1] >= c[:-2]) & (c[1:-1] >= c[2:])
    cand = [int(j) for j in np.flatnonzero(inner) + 1] + [0, c.size - 1]
    # the peak's immediate neighbours are its own flanks, not competitors
    others = [c[j] for j in cand if abs(j - i) > 1]
    second = max(others) if others else -1.0
    return i, i + d, val, float(y1 - second)


class _Tracked:
    """A sensor's joints as the signals may use them (valid, and TRACKED with ``tracked_only``),
    without a masked copy of the positions."""

    def __init__(self, sk: Skeletons, tracked_only: bool) -> None:
        self.positions = sk.positions
        self.ok = sk.valid & (sk.state == TrackingState.TRACKED) if tracked_only else sk.valid

    def distances(self, pairs: list[tuple[int, int]]) -> np.ndarray:
        """(n, len(pairs)) joint distances, NaN where either joint may not be used."""
        if not pairs:
            return np.zeros((self.positions.shape[0], 0))
        a = np.array([p[0] for p in pairs])
        b = np.array([p[1] for p in pairs])
        d = np.linalg.norm(np.take(self.positions, a, axis=1) - np.take(self.positions, b, axis=1), axis=2)
        d[~(self.ok[:, a] & self.ok[:, b])] = np.nan
        return d


def calibration_clock(cal: Calibration, t_ns: np.ndarray) -> ClockFit:
    """A calibration's clock (``clock_offset_ns``, ``clock_drift`` and their errors) as a
    ClockFit; t0 = ``extra["clock_t0_ns"]``, else the first of the sensor's timestamps ``t_ns``."""
    extra = cal.extra or {}
    t0 = extra.get("clock_t0_ns")
    t0_ns = int(t0) if t0 is not None and np.isfinite(t0) else (int(t_ns[0]) if len(t_ns) else 0)

    def fnum(key: str) -> float:
        v = extra.get(key)
        return float(v) if v is not None else float("nan")

    return ClockFit(int(cal.clock_offset_ns), float(cal.clock_drift), t0_ns, float(cal.clock_offset_std_ns),
                    fnum("clock_drift_std"), fnum("clock_peak_corr"), fnum("clock_peak_margin"),
                    method="calibration")


def estimate_clock(ref: Skeletons, sk: Skeletons, params: TimeSyncParams, *, max_gap_s: float = 0.1,
                   center_s: float | None = None, half_s: float | None = None) -> ClockFit:
    """Offset and drift of ``sk``'s host clock relative to ``ref``'s, with a confidence.

    ref, sk: Skeletons of the reference and of the sensor (any frames, the same joint set).
    center_s: with ``params.max_offset_s = "auto"``, a coarse offset (host - reference, s)
        already known (e.g. composed from other sensors' coarse offsets) instead of this
        pair's own coarse search; ignored for a numeric window. half_s: the fine search's
        half width around it (default ``fine_window_s``; a :class:`CoarseLag`'s ``half_s``).
    Raises StageError naming the sensor when it moves too little to carry timing
    information, when the overlap is too short, or when there is no clear correlation peak
    (coarse or fine), saying what to do instead.
    """
    if not params.enabled:
        return identity_clock(sk)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # channels of joints never seen are all-NaN
        if params.max_offset_s != "auto":
            return _estimate_clock(ref, sk, params, max_gap_s, params.search_center_s, float(params.max_offset_s))
        _check_motion(ref, sk, params)
        if center_s is None:
            c = coarse_lag(ref, sk, params, max_gap_s=max_gap_s)
            center_s, half_s = c.lag_s, c.half_s
        return _estimate_clock(ref, sk, params, max_gap_s, float(center_s), half_s or params.fine_window_s)


WHAT_TO_DO = ("give the clocks instead (a calibration file whose entries carry clock_offset_ns, with "
              "--calibration; docs/align.md), record a sync event every sensor sees (a few seconds of walking "
              "or a jump at the start), or, for hardware-synchronised clocks, set align.timesync.enabled = false")


def _no_motion_error(name: str, ref_name: str, min_std: float) -> StageError:
    return StageError(
        f"{name}: cannot estimate its clock offset - no inter-joint distance varies by >= {min_std * 100:.0f} cm "
        f"in both {name} and the reference {ref_name} (subject standing still, or the limbs never tracked), so "
        f"the data cannot decide; {WHAT_TO_DO}")


def _check_motion(ref: Skeletons, sk: Skeletons, params: TimeSyncParams) -> None:
    """StageError when no pose-invariant distance signal moves in both sensors (standing still)."""
    sym, lat, _sw = signal_channels(sk.joint_set)
    pairs = sym + lat
    moving = []
    for x in (ref, sk):
        d = _Tracked(x, params.tracked_only).distances(pairs)
        with warnings.catch_warnings():  # a never-tracked pair is all NaN: not moving, no warning
            warnings.simplefilter("ignore", RuntimeWarning)
            moving.append(np.nanstd(d, axis=0) >= params.min_signal_std_m if d.size else np.zeros(0, dtype=bool))
    if not (moving[0] & moving[1]).any():
        raise _no_motion_error(sk.sensor, ref.sensor, params.min_signal_std_m)


@dataclass(frozen=True)
class CoarseLag:
    """The coarse clock offset of a sensor against another.

    Attributes:
        lag_s: host - reference (the other sensor's host clock) at the same instant, s.
        score: trajectory correlation under the best rotation at the peak (0-1).
        margin: score minus the best other local maximum farther than ``fine_window_s``.
        overlap_s: seconds of overlapping trunk samples at the peak.
        prior: chosen by the prior on small offsets (``prior_window_s``): among equally good
            candidates, or - when the trunk carries no timing at all - the prior window itself.
        half_s: the fine search's half width around ``lag_s``; 0 = ``fine_window_s``.
    """

    lag_s: float
    score: float
    margin: float
    overlap_s: float
    prior: bool = False
    half_s: float = 0.0


def _trunk_grid(sk: Skeletons, params: TimeSyncParams, max_gap_s: float, span_s: float | None,
                ) -> tuple[np.ndarray, np.ndarray]:
    """The lower trunk joints (pelvis, spine mid) on a ``coarse_rate_hz`` grid from the sensor's first
    timestamp: (positions float64 (n, j, 3) minus each joint's mean, 0 where missing; mask
    float64 (n, j)), at most ``span_s`` seconds when given."""
    js = sk.joint_set
    idx = np.array([js.index(n) for n in _TRUNK_JOINTS[js.name]] if js.name in _TRUNK_JOINTS
                   else [role(js, "pelvis")])
    dt = 1.0 / params.coarse_rate_hz
    t = (sk.t_ns - sk.t_ns[0]) / 1e9
    end = t[-1] if span_s is None else min(t[-1], span_s)
    g = np.arange(0.0, end + dt / 2, dt)
    tr = _Tracked(sk, params.tracked_only)
    p = np.where(tr.ok[:, idx, None], tr.positions[:, idx], np.nan).reshape(t.size, -1)
    x = _on_grid(t, p, g, max_gap_s).reshape(g.size, idx.size, 3)
    m = np.isfinite(x).all(axis=2)
    x = x - np.nanmean(np.where(m[..., None], x, np.nan), axis=0)
    return np.where(m[..., None], x, 0.0), m.astype(np.float64)


def _trajectory_curve(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], *,
                      min_count: float = 10.0, min_frac: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation-invariant correlation of two trunk trajectories at every lag.

    a, b: (positions (na, j, 3), mask (na, j)) and the same for b, from :func:`_trunk_grid`.
    At lag k (b's sample i + k paired with a's sample i) the 3x3 cross-covariance
    C = sum over joints and valid pairs of (a - mean)(b - mean)^T (means over the pairs) is
    reduced to its best-rotation value sigma1 + sigma2 + sign(det C) sigma3 (Kabsch) and
    divided by sqrt(energy_a * energy_b) over the same pairs: 1 for one trajectory seen
    from two poses, whatever the poses. Returns (lags int64 (na + nb - 1,) from -(na - 1),
    score float64 (NaN where fewer than ``min_count`` (>= 10) pairs per joint or less than
    ``min_frac`` of the largest count), pair count float64 per joint, averaged).
    """
    from scipy import fft as sp_fft  # here, not at import: a no-op `kinlog run` needs no scipy

    (xa, ma), (xb, mb) = a, b
    na, nb = ma.shape[0], mb.shape[0]
    nfft = sp_fft.next_fast_len(na + nb - 1, real=True)

    def fa(v: np.ndarray) -> np.ndarray:
        return np.conj(sp_fft.rfft(v, n=nfft, axis=0))

    def fb(v: np.ndarray) -> np.ndarray:
        return sp_fft.rfft(v, n=nfft, axis=0)

    def back(v: np.ndarray) -> np.ndarray:
        return sp_fft.irfft(v, n=nfft, axis=0)[lags % nfft]

    lags = np.arange(-(na - 1), nb)
    cov = np.zeros((lags.size, 3, 3))
    ea = np.zeros(lags.size)
    eb = np.zeros(lags.size)
    count = np.zeros(lags.size)
    for j in range(ma.shape[1]):
        fxa, fxb = fa(xa[:, j]), fb(xb[:, j])  # (nf, 3)
        fma, fmb = fa(ma[:, j]), fb(mb[:, j])
        n = np.rint(back(fma * fmb))
        nn = np.maximum(n, 1.0)
        sa = back(fxa * fmb[:, None])  # (lags, 3): sum of a over the pairs
        sb = back(fma[:, None] * fxb)
        sab = back(fxa[:, :, None] * fxb[:, None, :])  # (lags, 3, 3)
        cov += sab - sa[:, :, None] * sb[:, None, :] / nn[:, None, None]
        ea += back(fa((xa[:, j] ** 2).sum(axis=1)) * fmb) - (sa ** 2).sum(axis=1) / nn
        eb += back(fma * fb((xb[:, j] ** 2).sum(axis=1))) - (sb ** 2).sum(axis=1) / nn
        count += n
    per_joint = count / ma.shape[1]
    den = np.sqrt(np.clip(ea, 0.0, None) * np.clip(eb, 0.0, None))
    use = (per_joint >= max(10.0, min_count)) & (per_joint >= min_frac * per_joint.max()) & (den > 0)
    score = np.full(lags.size, np.nan)
    if use.any():  # the SVDs only where the lag is considered (most of the cost)
        sv = np.linalg.svd(cov[use], compute_uv=False)
        score[use] = (sv[:, 0] + sv[:, 1] + np.sign(np.linalg.det(cov[use])) * sv[:, 2]) / den[use]
    return lags, score, per_joint


class _PairCurve:
    """One pair's coarse curve on absolute lags (host_b - host_a, s), NaN where not considered."""

    def __init__(self, a: Skeletons, b: Skeletons, params: TimeSyncParams, max_gap_s: float,
                 grids: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] | None = None) -> None:
        self.dt = 1.0 / params.coarse_rate_hz
        ga = grids[a.sensor, "span"] if grids is not None else _trunk_grid(a, params, max_gap_s, params.global_span_s)
        gb = grids[b.sensor, "all"] if grids is not None else _trunk_grid(b, params, max_gap_s, None)
        lags, self.score, self.count = _trajectory_curve(ga, gb, min_count=params.min_overlap_s / self.dt,
                                                         min_frac=params.coarse_min_overlap)
        self.lag0_s = (int(b.t_ns[0]) - int(a.t_ns[0])) / 1e9 + lags[0] * self.dt

    def at(self, lag_s: np.ndarray) -> np.ndarray:
        """Score at absolute lags (nearest grid lag); -1 outside the considered lags."""
        k = np.rint((np.asarray(lag_s, dtype=np.float64) - self.lag0_s) / self.dt).astype(np.int64)
        inside = (k >= 0) & (k < self.score.size)
        v = np.where(inside, self.score[np.clip(k, 0, self.score.size - 1)], np.nan)
        return np.where(np.isfinite(v), v, -1.0)

    def peaks(self, params: TimeSyncParams, n: int, within: tuple[float, float] | None = None) -> list[float]:
        """Absolute lags (s, parabola-refined) of the ``n`` highest local maxima, at least
        ``fine_window_s`` apart (only those between ``within`` = (lo, hi) s when given)."""
        c = np.where(np.isfinite(self.score), self.score, -np.inf)
        inner = np.zeros(c.size, dtype=bool)
        inner[1:-1] = (c[1:-1] >= c[:-2]) & (c[1:-1] > c[2:]) & np.isfinite(c[1:-1])
        if within is not None:
            lag = self.lag0_s + np.arange(c.size) * self.dt
            inner &= (lag >= within[0]) & (lag <= within[1])
        out: list[float] = []
        for i in np.flatnonzero(inner)[np.argsort(-c[inner])]:
            lag = self.lag0_s + (i + _vertex(c, int(i))) * self.dt
            if all(abs(lag - o) > params.fine_window_s for o in out):
                out.append(lag)
            if len(out) >= n:
                break
        return out


def _vertex(c: np.ndarray, i: int) -> float:
    """Fractional offset of a parabola's vertex through c[i - 1], c[i], c[i + 1] (0 at an edge)."""
    if 0 < i < c.size - 1 and np.isfinite(c[i - 1]) and np.isfinite(c[i + 1]):
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        return float(np.clip(0.5 * (c[i - 1] - c[i + 1]) / den, -0.5, 0.5)) if den < 0 else 0.0
    return 0.0


# recordings whose first timestamps are this close may be on roughly synchronised clocks (the
# sensors of one session start within seconds; clocks far apart start minutes apart)
_PRIOR_START_S = 10.0
_JOINT_CANDIDATES = 4  # coarse candidates per sensor in the joint (all-pairs) choice
_JOINT_MAX_COMBOS = 100_000


def coarse_lags(sensors: dict[str, Skeletons], reference: str, params: TimeSyncParams, *,
                max_gap_s: float = 0.1) -> dict[str, CoarseLag | StageError]:
    """Every sensor's coarse offset against ``reference``, chosen jointly over all pairs.

    A gait alias that one pair can hardly tell from the truth (a side view against a back
    view: the same trunk path one stride later) is unlikely to look as good in every other
    pair too. So each sensor gets the few best peaks of its curve against the reference as
    candidates, and the combination maximising the sum of every pair's score at the implied
    offsets (o_j - o_i for the pair i, j; o_reference = 0) wins. Per sensor, the margin is
    the loss (per pair it is in) of its best alternative with the others kept. Returns
    sensor -> CoarseLag, or the StageError of a sensor whose offset the data cannot decide
    (no overlap, no clear peak in any pair); the reference is not in the result.

    Steps: 1. every pair's trunk-trajectory curve (:func:`_pair_curves`); 2. each sensor's
    candidate offsets (:func:`_candidates`); 3. the best combination (:func:`_joint_choice`);
    4. per sensor its margin, the prior on small offsets and the checks (:func:`_decide`).
    """
    names = [s for s in sensors if s != reference]
    curves = _pair_curves(sensors, [reference, *names], params, max_gap_s)
    out, cand = _candidates(curves, reference, names, params)
    live = [s for s in names if s in cand]
    if not live:
        return out
    cand, off, chosen = _joint_choice(curves, cand, live, reference)
    for s in live:
        out[s] = _decide(s, sensors, reference, curves, cand[s], off, chosen, params)
    return out


def _pair_curves(sensors: dict[str, Skeletons], order: list[str], params: TimeSyncParams, max_gap_s: float,
                 ) -> dict[tuple[str, str], _PairCurve]:
    """Step 1 of :func:`coarse_lags`: the coarse curve of every pair (a, b), a before b in
    ``order`` (the reference first), from each sensor's trunk grid (the first
    ``global_span_s`` of a, the whole of b)."""
    grids: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    for s, sk in sensors.items():
        grids[s, "all"] = _trunk_grid(sk, params, max_gap_s, None)
        # the first global_span_s only (the same when the recording is no longer)
        span = (sk.t_ns[-1] - sk.t_ns[0]) / 1e9 > params.global_span_s
        grids[s, "span"] = _trunk_grid(sk, params, max_gap_s, params.global_span_s) if span else grids[s, "all"]
    curves: dict[tuple[str, str], _PairCurve] = {}
    for i, a in enumerate(order):
        for b in order[i + 1:]:
            curves[(a, b)] = _PairCurve(sensors[a], sensors[b], params, max_gap_s, grids)
    return curves


def _candidates(curves: dict[tuple[str, str], _PairCurve], reference: str, names: list[str],
                params: TimeSyncParams) -> tuple[dict[str, CoarseLag | StageError], dict[str, np.ndarray]]:
    """Step 2 of :func:`coarse_lags`: each sensor's candidate offsets (host - reference, s):
    the best peaks of its curve against the reference, the best one within the prior window,
    and what the other sensors' best peaks imply. Returns (sensor -> StageError for those
    with no candidate at all, sensor -> float64 candidates)."""
    out: dict[str, CoarseLag | StageError] = {}
    cand: dict[str, np.ndarray] = {}
    for s in names:
        peaks = curves[(reference, s)].peaks(params, _JOINT_CANDIDATES)
        if params.prior_window_s > 0:  # the best candidate where synchronised clocks would put it
            c0 = params.search_center_s
            near0 = curves[(reference, s)].peaks(params, 1, (c0 - params.prior_window_s, c0 + params.prior_window_s))
            peaks += [o for o in near0 if all(abs(o - p) > params.fine_window_s for p in peaks)]
        # also what the other sensors' best peaks imply (a sensor the reference sees badly)
        for k in names:
            if k != s and curves[(reference, k)].peaks(params, 1):
                pk = curves[(k, s) if (k, s) in curves else (s, k)].peaks(params, 1)
                if pk:
                    via = pk[0] if (k, s) in curves else -pk[0]
                    peaks.append(curves[(reference, k)].peaks(params, 1)[0] + via)
        if not peaks:
            direct = curves[(reference, s)].score
            out[s] = _unclear(s, reference, float(np.nanmax(direct)), float("nan"), 0.0, params) \
                if np.isfinite(direct).any() else StageError(
                f"{s}: cannot find its clock offset against {reference} - at no offset do their tracked trunk "
                f"joints overlap for {params.min_overlap_s} s (recordings too short, or the pelvis never tracked), "
                f"so the data cannot decide; {WHAT_TO_DO}")
            continue
        cand[s] = np.array(peaks)
    return out, cand


def _total(curves: dict[tuple[str, str], _PairCurve], offs: dict[str, np.ndarray],
           only: str | None = None) -> np.ndarray:
    """Sum of the pairs' scores at the offsets ``offs`` (sensor -> float64 (n,) s, one column
    per combination) implied for each pair (only the pairs with ``only`` when given)."""
    t = np.zeros(next(iter(offs.values())).shape[0])
    for (a, b), cv in curves.items():
        if a in offs and b in offs and (only is None or only in (a, b)):
            t += cv.at(offs[b] - offs[a])
    return t


def _joint_choice(curves: dict[tuple[str, str], _PairCurve], cand: dict[str, np.ndarray], live: list[str],
                  reference: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, float]]:
    """Step 3 of :func:`coarse_lags`: the combination of candidates (one per sensor in
    ``live``) with the highest total score. Returns (the candidates, cut to at most
    ``_JOINT_MAX_COMBOS`` combinations; sensor -> float64 (n_combos,) every combination's
    offsets, the reference's 0; sensor -> the best combination's offset, s)."""
    sizes = [cand[s].size for s in live]
    if int(np.prod(sizes)) > _JOINT_MAX_COMBOS:
        keep = max(1, int(_JOINT_MAX_COMBOS ** (1.0 / len(live))))
        cand = {s: c[:keep] for s, c in cand.items()}
        sizes = [cand[s].size for s in live]
    grid = np.stack(np.meshgrid(*[np.arange(n) for n in sizes], indexing="ij"), -1).reshape(-1, len(live))
    off = {reference: np.zeros(grid.shape[0])}
    off.update({s: cand[s][grid[:, i]] for i, s in enumerate(live)})
    tot = _total(curves, off)
    best = int(np.argmax(tot))
    chosen = {s: float(off[s][best]) for s in off}
    return cand, off, chosen


def _margin(s: str, cand_s: np.ndarray, chosen: dict[str, float], curves: dict[tuple[str, str], _PairCurve],
            n_pairs: int, mine: float, params: TimeSyncParams) -> tuple[float, bool]:
    """Sensor ``s``'s margin: the loss per pair of its best alternative candidate with the
    others kept. When that is below ``coarse_min_margin`` but exactly one of the tied
    candidates lies within ``prior_window_s`` of ``search_center_s``, that one is taken
    (``chosen[s]`` updated in place) with the margin ``coarse_min_margin``.
    Returns (margin, decided by the prior)."""
    alts = np.array([o for o in cand_s if abs(o - chosen[s]) > params.fine_window_s])
    if not alts.size:
        return 1.0, False
    trial = {k: np.full(alts.size, v) for k, v in chosen.items()}
    trial[s] = alts
    loss = (mine - _total(curves, trial, s)) / max(n_pairs, 1)
    margin = float(loss.min())
    near = [o for o, lo in zip(alts, loss, strict=True) if lo < params.coarse_min_margin] + [chosen[s]]
    prior_ok = [o for o in near if abs(o - params.search_center_s) <= params.prior_window_s]
    if margin < params.coarse_min_margin and len(prior_ok) == 1:
        # ambiguous, but one candidate is where roughly synchronised host clocks put
        # it (and no other is): the prior on small offsets decides
        chosen[s] = prior_ok[0]
        log.warning("%s: coarse clock candidates %s s tie (margin %.3f); took %+.3f s, the one within "
                    "+-%.2f s of %.2f s (prior on roughly synchronised host clocks)", s,
                    ", ".join(f"{o:+.2f}" for o in sorted(near)), float(loss.min()), chosen[s],
                    params.prior_window_s, params.search_center_s)
        return float(params.coarse_min_margin), True
    return margin, False


def _decide(s: str, sensors: dict[str, Skeletons], reference: str, curves: dict[tuple[str, str], _PairCurve],
            cand_s: np.ndarray, off: dict[str, np.ndarray], chosen: dict[str, float],
            params: TimeSyncParams) -> CoarseLag | StageError:
    """Step 4 of :func:`coarse_lags` for sensor ``s``: its CoarseLag at the chosen offset
    (:func:`_margin` may move it, in ``chosen``), or the StageError when the choice is not
    clear (``coarse_min_margin``, ``coarse_min_score``) - a standing-still error when nothing
    moves; the prior window alone when the trunk carries no timing and the recordings began
    within ``_PRIOR_START_S`` of each other."""
    n_pairs = len([1 for (a, b) in curves if s in (a, b) and a in off and b in off])
    mine = _total(curves, {k: np.array([v]) for k, v in chosen.items()}, s)[0]
    margin, prior = _margin(s, cand_s, chosen, curves, n_pairs, mine, params)
    direct = float(curves[(reference, s)].at(np.array([chosen[s]]))[0])
    cnt = curves[(reference, s)]
    k = int(np.clip(np.rint((chosen[s] - cnt.lag0_s) / cnt.dt), 0, cnt.count.size - 1))
    if not (margin < params.coarse_min_margin or mine / max(n_pairs, 1) < params.coarse_min_score):
        return CoarseLag(lag_s=chosen[s], score=direct, margin=margin, overlap_s=float(cnt.count[k] * cnt.dt),
                         prior=prior)
    try:
        _check_motion(sensors[reference], sensors[s], params)
    except StageError as err:
        return err  # standing still says more than "no clear peak"
    r = mine / max(n_pairs, 1)
    start_s = abs(int(sensors[s].t_ns[0]) - int(sensors[reference].t_ns[0])) / 1e9
    if r < params.coarse_min_score and params.prior_window_s > 0 and start_s <= _PRIOR_START_S:
        # the trunk hardly moves (no timing in it at all), and the recordings began
        # together: roughly synchronised host clocks, so the fine search on its own
        # within the prior window (what the fixed +-0.5 s window did for every sensor)
        log.warning("%s: the trunk carries no clock information (r = %.2f); the recordings began %.1f s "
                    "apart, so its clock is searched within %+.2f +- %.2f s (prior on roughly synchronised "
                    "host clocks)", s, r, start_s, params.search_center_s, params.prior_window_s)
        return CoarseLag(lag_s=params.search_center_s, score=r, margin=float("nan"), overlap_s=0.0,
                         prior=True, half_s=params.prior_window_s)
    return _unclear(s, reference, r, chosen[s], margin, params)


def _unclear(s: str, reference: str, r: float, at_s: float, margin: float, params: TimeSyncParams) -> StageError:
    return StageError(
        f"{s}: no clear clock offset against {reference} over the whole overlap (trunk trajectory r = {r:.2f} per "
        f"pair at {at_s:+.2f} s, margin over the next candidate {margin:.3f}; need r >= {params.coarse_min_score} "
        f"and margin >= {params.coarse_min_margin}) - the recordings may not overlap in time, or the motion repeats "
        f"too regularly to tell its strides apart, so the data cannot decide; {WHAT_TO_DO}, or set "
        f"align.timesync.search_center_s and max_offset_s (s) if you know roughly how far apart the clocks are")


def coarse_lag(ref: Skeletons, sk: Skeletons, params: TimeSyncParams, *, max_gap_s: float = 0.1) -> CoarseLag:
    """The clock offset of ``sk`` against ``ref`` to within a few frames: :func:`coarse_lags`
    with these two sensors only (searched over every lag at which they overlap, from the
    trunk's 3-D trajectory; only the first ``global_span_s`` of ``ref`` is used, ``sk`` whole).

    Raises StageError naming the sensor when no lag has enough overlap or the best lag is
    not clear: the data cannot decide, and the message says what to do.
    """
    key = ref.sensor if ref.sensor != sk.sensor else f"{ref.sensor} (reference)"
    got = coarse_lags({key: ref, sk.sensor: sk}, key, params, max_gap_s=max_gap_s)[sk.sensor]
    if isinstance(got, StageError):
        raise got
    return got


class WindowSpan(NamedTuple):
    """What :func:`fit_offsets` uses of a search layout: window length ``w``, grid step ``dt``
    and the reference's span ``span``, all seconds."""

    w: float
    dt: float
    span: float


@dataclass(frozen=True, eq=False)
class _Layout:
    """Step 1 of :func:`_estimate_clock`: the search grids and the FFT block layout.

    Times are seconds from the reference's first timestamp (``origin``, int ns); the sensor's
    are shifted by ``-center_s`` so that lag 0 is the coarse offset. One pass of FFT block sums
    serves the global search, the fine peak and every drift window: blocks are one window hop
    long (``block`` grid steps), a window is ``per_win`` whole blocks, and the lags (grid steps,
    sensor index minus reference index) cover the search window ``m_lo .. m_hi`` plus the fine
    half width ``wl`` on both sides: ``lag_lo .. lag_lo + n_full - 1``.

    Attributes:
        dt: grid step, s. origin: ns. center_s: the search centre (host - reference), s.
        t_ref, t_sen: float64 (n_ref,), (n_sen,) sample times, s. g_ref, g_sen: the grids, s.
        base: index offset such that g_sen[k + base] == g_ref[k] at zero lag.
        m_lo, m_hi: the search window, grid steps. wl: the fine half width, grid steps.
        span: the reference grid's length, s. w: window length, s. starts: float64 window
            starts, s (from the reference grid's start).
        n_glob: blocks of the global span (the first ``global_span_s``); nr_g, ns_g: reference
            and sensor grid samples the global search needs.
    """

    dt: float
    origin: int
    center_s: float
    t_ref: np.ndarray
    t_sen: np.ndarray
    g_ref: np.ndarray
    g_sen: np.ndarray
    base: int
    m_lo: int
    m_hi: int
    wl: int
    span: float
    w: float
    starts: np.ndarray
    block: int
    per_win: int
    lag_lo: int
    n_full: int
    n_glob: int
    nr_g: int
    ns_g: int

    def around(self, c_m: int) -> slice:
        """The lag indices (into the block sums) within ``wl`` of search lag ``c_m``."""
        return slice(c_m - self.wl - self.lag_lo, c_m + self.wl - self.lag_lo + 1)


def _layout(ref: Skeletons, sk: Skeletons, params: TimeSyncParams, center_s: float, half_s: float) -> _Layout:
    """The :class:`_Layout` of a search of ``sk`` against ``ref`` within center_s +- half_s (s)."""
    dt = 1.0 / params.signal_rate_hz
    origin = int(ref.t_ns[0])
    t_ref = (ref.t_ns - origin) / 1e9
    t_sen = (sk.t_ns - origin) / 1e9 - center_s
    g_ref = np.arange(0.0, t_ref[-1] + dt / 2, dt)
    j0 = int(np.floor(t_sen[0] / dt))
    g_sen = np.arange(j0, int(np.ceil(t_sen[-1] / dt)) + 1) * dt
    base = -j0  # g_sen[k - j0] == g_ref[k] at zero lag
    m_lo = int(np.floor(-half_s / dt))
    m_hi = int(np.ceil(half_s / dt))
    wl = int(round(params.window_search_s / dt))
    span = g_ref[-1]
    w = min(params.window_s, span)
    hop = params.window_step_s
    starts = np.arange(0.0, max(span - w, 0.0) + 1e-9, hop)
    if starts.size < 2 and span > 2 * params.min_overlap_s:
        w = span / 2
        hop = span / 2
        starts = np.array([0.0, span / 2])
    block = max(1, int(round(hop / dt)))
    per_win = max(1, int(round(w / hop)))  # window_s is taken as a whole number of hops
    lag_lo = m_lo - wl
    n_full = (m_hi + wl) - lag_lo + 1
    # the global peak comes from the first global_span_s (the whole of a normal session);
    # over longer sessions the windows follow the drift from there
    n_glob = max(1, int(np.ceil(min(span, params.global_span_s) / (block * dt))))
    nr_g = min(g_ref.size, n_glob * block)
    ns_g = min(g_sen.size, max(nr_g + lag_lo + base + n_full + block, 0))
    return _Layout(dt=dt, origin=origin, center_s=center_s, t_ref=t_ref, t_sen=t_sen, g_ref=g_ref, g_sen=g_sen,
                   base=base, m_lo=m_lo, m_hi=m_hi, wl=wl, span=span, w=w, starts=starts, block=block,
                   per_win=per_win, lag_lo=lag_lo, n_full=n_full, n_glob=n_glob, nr_g=nr_g, ns_g=ns_g)


class _Signals:
    """The joint distances (m) of the reference and the sensor on the layout's grids."""

    def __init__(self, ref: Skeletons, sk: Skeletons, params: TimeSyncParams, lay: _Layout,
                 max_gap_s: float) -> None:
        self.lay = lay
        self.max_gap_s = max_gap_s
        self.pos_ref = _Tracked(ref, params.tracked_only)
        self.pos_sen = _Tracked(sk, params.tracked_only)

    def grids(self, pairs_ref: list[tuple[int, int]] | None, pairs_sen: list[tuple[int, int]], nr: int, ns: int,
              ) -> tuple[np.ndarray, np.ndarray]:
        """(reference distances float64 (nr, len(pairs_ref)), empty for None; sensor distances
        float64 (ns, len(pairs_sen))) on the first nr / ns grid samples, NaN across gaps."""
        lay = self.lay
        r = np.zeros((0, 0)) if pairs_ref is None else _on_grid(lay.t_ref, self.pos_ref.distances(pairs_ref),
                                                                lay.g_ref[:nr], self.max_gap_s)
        s = _on_grid(lay.t_sen, self.pos_sen.distances(pairs_sen), lay.g_sen[:ns], self.max_gap_s)
        return r, s


def _standard(x: np.ndarray) -> np.ndarray:
    """Each column minus its mean over its finite samples, divided by its standard deviation."""
    return (x - np.nanmean(x, axis=0)) / np.nanstd(x, axis=0)


@dataclass(frozen=True, eq=False)
class _Channels:
    """Step 2 of :func:`_estimate_clock`: the standardised channels that move in both sensors.

    Attributes:
        lat, lat_sw: the lateral joint pairs, and with left/right exchanged.
        n_sym: symmetric channels that move. klat_both: bool (len(lat),) the lateral channels
            that move, under both labellings.
        rs_sym, ss_sym: the moving symmetric channels over the whole reference / sensor grids.
        r_lat, s_lat: the lateral channels that move (``klat_both``) over the global span of
            the reference / sensor grids. lat_swap: int (n_lat,), the column of ``s_lat`` that
            is each column's partner with left/right exchanged (the sensor's channels under the
            swapped labelling are ``s_lat[:, lat_swap]``).
    """

    lat: list[tuple[int, int]]
    lat_sw: list[tuple[int, int]]
    n_sym: int
    klat_both: np.ndarray
    rs_sym: np.ndarray
    ss_sym: np.ndarray
    r_lat: np.ndarray
    s_lat: np.ndarray
    lat_swap: np.ndarray


def _channels(sig: _Signals, js: JointSet, params: TimeSyncParams, name: str, ref_name: str) -> _Channels:
    """The :class:`_Channels` on the layout's grids; raises StageError (no motion) when no
    channel moves by ``min_signal_std_m`` in both sensors."""
    lay = sig.lay
    sym, lat, lat_sw = signal_channels(js)
    r_sym, s_sym = sig.grids(sym, sym, lay.g_ref.size, lay.g_sen.size)
    # the lateral channels only pick the stride alias in the global search: the global span
    # is all they are needed on
    r_lat, s_lat = sig.grids(lat, lat, lay.nr_g, lay.ns_g)
    # channels that do not move (standing still, or a joint never tracked) carry no timing
    min_std = params.min_signal_std_m
    ksym = (np.nanstd(r_sym, axis=0) >= min_std) & (np.nanstd(s_sym, axis=0) >= min_std)
    klat = (np.nanstd(r_lat, axis=0) >= min_std) & (np.nanstd(s_lat, axis=0) >= min_std)
    if not (ksym.any() or klat.any()):
        raise _no_motion_error(name, ref_name, min_std)
    # lateral channels with their partner swapped must keep the same keep-mask ordering
    klat_sw = klat.reshape(-1, 2)[:, ::-1].reshape(-1) if klat.size else klat
    klat_both = klat & klat_sw
    # lat_sw is lat with each pair's partner exchanged: under the swapped labelling the
    # sensor's channels are its own columns permuted (each column is computed on its own)
    kept = np.flatnonzero(klat_both)
    lat_swap = np.searchsorted(kept, np.array([lat.index(q) for q in lat_sw], dtype=np.int64)[kept])
    return _Channels(lat=lat, lat_sw=lat_sw, n_sym=int(ksym.sum()), klat_both=klat_both,
                     rs_sym=_standard(r_sym[:, ksym]), ss_sym=_standard(s_sym[:, ksym]),
                     r_lat=_standard(r_lat[:, klat_both]), s_lat=_standard(s_lat[:, klat_both]), lat_swap=lat_swap)


def _global_sums(ch: _Channels, lay: _Layout, fine: np.ndarray | None) -> dict[bool, np.ndarray]:
    """The block sums of the global span (its first ``n_glob`` blocks) under both lateral
    labellings (swapped? -> float64 (n_glob, n_full, c, 6), the symmetric channels first).

    fine: the symmetric channels' block sums over the whole overlap (:func:`_fine_offset`'s),
    None when none moves: their first ``n_glob`` blocks are the global span's (a block reads
    the same samples of both grids). The lateral channels' spectra serve both labellings.
    """
    n_lat = ch.r_lat.shape[1]
    n_blocks = min(lay.n_glob, max(1, -(-lay.nr_g // lay.block)))  # the global span's blocks
    if n_lat:
        own = np.arange(n_lat)
        pairs = np.concatenate([np.stack([own, own], axis=1), np.stack([own, ch.lat_swap], axis=1)])
        lat = _block_sums(ch.r_lat, ch.s_lat, lay.lag_lo + lay.base, lay.n_full, lay.block, pairs)[:n_blocks]
    else:
        lat = np.zeros((n_blocks, lay.n_full, 0, _N_SUMS))
    sym = fine[:n_blocks] if fine is not None else np.zeros((n_blocks, lay.n_full, 0, _N_SUMS))
    return {False: np.concatenate([sym, lat[:, :, :n_lat]], axis=2),
            True: np.concatenate([sym, lat[:, :, n_lat:]], axis=2)}


# (peak r, lateral labelling swapped, _peak's (index, fractional index, value, margin), pair counts per lag)
_GlobalPeak = tuple[float, bool, tuple[int, float, float, float], np.ndarray]


def _global_peak(ch: _Channels, lay: _Layout, params: TimeSyncParams, sums: dict[bool, np.ndarray],
                 ) -> _GlobalPeak | None:
    """Step 3 of :func:`_estimate_clock`: the best correlation peak over the global span, under
    both lateral labellings. Returns (peak r, swapped, :func:`_peak` of the combined curve
    (index, fractional index, value, margin; indices into the search window ``m_lo..m_hi``),
    pair counts per lag) or None when neither has a peak clear of the window's edges.
    sums: :func:`_global_sums`."""
    main = slice(lay.wl, lay.wl + (lay.m_hi - lay.m_lo) + 1)
    guard = int(round(params.edge_guard_s / lay.dt))
    best: _GlobalPeak | None = None
    n_sym0 = ch.n_sym
    for swapped in (False, True):
        curves, counts = _pearson(sums[swapped].sum(axis=0)[main])
        curve, cnt, _w = _combine(curves, counts)
        if 0 < n_sym0 < curves.shape[1]:
            # the two groups count equally for picking the peak: the step-periodic symmetric
            # channels cannot tell a step alias, the stride-periodic lateral ones can
            c_sym, _c, _w = _combine(curves[:, :n_sym0], counts[:, :n_sym0])
            c_lat, _c, _w = _combine(curves[:, n_sym0:], counts[:, n_sym0:])
            if not np.isfinite(c_lat).any():
                # no lateral channel correlates positively at any lag of the window (a narrow
                # window around the wrong labelling): they still count, unweighted, instead
                # of leaving the symmetric channels alone to judge this hypothesis
                c_lat = np.nanmean(curves[:, n_sym0:], axis=1)
            if np.isfinite(c_lat).any():
                curve = 0.5 * (c_sym + c_lat)
        pk = _peak(curve)
        if pk is None or min(pk[0], curve.size - 1 - pk[0]) < guard:
            continue  # none, or so near the window's edge that its far flank is unseen
        if best is None or pk[2] > best[0]:
            best = (pk[2], swapped, pk, cnt)
    return best


def _check_peak(best: _GlobalPeak | None, lay: _Layout, params: TimeSyncParams, name: str, ref_name: str,
                half_s: float) -> _GlobalPeak:
    """The global peak of :func:`_global_peak`; StageError naming the sensor when it is missing,
    has too little overlap (``min_overlap_s``) or is not clear (``min_peak_corr``,
    ``min_peak_margin``)."""
    if best is None:
        msg = (f"{name}: no clock-offset correlation peak inside the search window "
               f"{lay.center_s:+.3f} +- {half_s} s against {ref_name}")
        raise StageError(msg)
    val, _swapped, (i, _fi, _v, margin), cnt = best
    overlap_s = cnt[i] * lay.dt
    if overlap_s < params.min_overlap_s:
        msg = (f"{name}: only {overlap_s:.1f} s of motion overlap with the reference {ref_name} "
               f"at the best clock offset, need >= {params.min_overlap_s} s")
        raise StageError(msg)
    if val < params.min_peak_corr or margin < params.min_peak_margin:
        msg = (f"{name}: no clear clock-offset peak against {ref_name} (r = {val:.2f}, margin over the next "
               f"gait alias {margin:.2f}; need r >= {params.min_peak_corr} and margin >= {params.min_peak_margin}) - "
               f"the gait correlation is ambiguous over this recording (too short or too little clean "
               f"walking); synchronise the clocks otherwise (align.timesync.enabled = false or a calibration)")
        raise StageError(msg)
    return best


def _fine_sums(ch: _Channels, lay: _Layout) -> np.ndarray | None:
    """The symmetric channels' block sums over the whole overlap (n_blocks, n_full, n_sym, 6),
    None when none moves."""
    return _block_sums(ch.rs_sym, ch.ss_sym, lay.lag_lo + lay.base, lay.n_full, lay.block) if ch.n_sym else None


def _fine_offset(sig: _Signals, ch: _Channels, lay: _Layout, swapped: bool, lag_global: float,
                 fine: np.ndarray | None) -> tuple[np.ndarray, int, np.ndarray, float]:
    """Step 4 of :func:`_estimate_clock`: the offset refined on the fine channels over the
    global span around the global peak ``lag_global`` (host - reference, s).

    The fine offset uses the symmetric channels only. A constant per-joint bias b adds
    b . unit(v(t)) to a distance |v(t)|: for the small hip-ankle swings that is a quadrature
    term shifting the signal's phase by tens of ms; the large ankle-ankle swing hardly
    notices. The lateral channels have done their job: picking the stride. When no symmetric
    channel moves, the lateral ones (chosen labelling) over the whole overlap.
    fine: :func:`_fine_sums`.
    Returns (the fine channels' block sums (n_blocks, n_full, c, 6) over the whole overlap,
    the global peak's search lag in grid steps, channel weights (c,) from the global span,
    the refined offset, s).
    """
    if fine is not None:
        bs = fine
    else:
        r_lat, s_lat = sig.grids(ch.lat, ch.lat_sw if swapped else ch.lat, lay.g_ref.size, lay.g_sen.size)
        rs, ss = _standard(r_lat[:, ch.klat_both]), _standard(s_lat[:, ch.klat_both])
        # the fine channels over the whole overlap, once (their sums serve every window)
        bs = _block_sums(rs, ss, lay.lag_lo + lay.base, lay.n_full, lay.block)
    # channel weights from the whole (global) span at the coarse peak: in short windows a
    # noisy channel can look good by chance
    centre_m = int(round((lag_global - lay.center_s) / lay.dt))
    curves, counts = _pearson(bs[:lay.n_glob, lay.around(centre_m)].sum(axis=0))
    curve, _cnt, chan_w = _combine(curves, counts)
    pk = _peak(curve)
    if pk is not None:
        lag_global = lay.center_s + (centre_m - lay.wl + pk[1]) * lay.dt
    return bs, centre_m, chan_w, lag_global


def _window_offsets(bs: np.ndarray, centre_m: int, chan_w: np.ndarray, lay: _Layout, params: TimeSyncParams,
                    name: str) -> tuple[np.ndarray, np.ndarray]:
    """Step 5 of :func:`_estimate_clock`: the offset in each sliding window (``window_s`` long,
    every ``window_step_s``) around the global one, tracked beyond the global span by
    predicting each window's offset from the last accepted ones. bs, centre_m, chan_w: from
    :func:`_fine_offset`. Returns (window centres in sensor host time, s from ``origin``;
    their offsets host - reference, s), float64 (n_accepted,) each."""
    wt: list[float] = []
    wo: list[float] = []
    dt, w = lay.dt, lay.w
    n_blocks = bs.shape[0]
    for j in range(lay.starts.size):
        a = j * lay.block * dt
        c_m = centre_m
        if a + w > params.global_span_s and len(wo) >= 3:
            # follow the drift: predict this window's offset from the last accepted ones
            tt, oo = np.array(wt[-20:]), np.array(wo[-20:])
            pred = np.polyval(np.polyfit(tt, oo, 1), a + w / 2 + oo[-1]) if tt.size >= 3 else oo[-1]
            c_m = int(round(float((pred - lay.center_s) / dt)))
        sl = lay.around(c_m)
        if sl.start < 0 or sl.stop > lay.n_full or j >= n_blocks:
            log.info("%s: drift window at %.0f s left the offset search range", name, a)
            continue
        curves, counts = _pearson(bs[j:j + lay.per_win, sl].sum(axis=0))
        curve, cnt_w, _w = _combine(curves, counts, chan_w)
        pk = _peak(curve)
        if pk is None or pk[2] < params.min_peak_corr or cnt_w[pk[0]] * dt < 0.5 * w:
            continue
        off = lay.center_s + (c_m - lay.wl + pk[1]) * dt
        t_mid_ref = a + w / 2
        wt.append(t_mid_ref + off)  # sensor host time of the window centre (rel. to origin)
        wo.append(off)
    return np.array(wt), np.array(wo)


def fit_offsets(wt_a: np.ndarray, wo_a: np.ndarray, lag_global: float, t0_rel: float, lay: _Layout | WindowSpan,
                params: TimeSyncParams) -> tuple[float, float, float, float, np.ndarray, np.ndarray]:
    """Step 6 of :func:`_estimate_clock`: offset at t0 and drift from the windowed offsets
    (:func:`_window_offsets`; those that jumped to an alias rejected), with standard errors
    inflated for the windows' overlap and floored by ``offset_std_floor_s``; the global offset
    ``lag_global`` (s) when there are too few windows. t0_rel: the sensor's first timestamp,
    s from ``origin``. lay: what is used of the layout (window length ``w`` s, grid step ``dt``
    s, reference span ``span`` s; a :class:`WindowSpan` for windows gathered chunk by chunk).
    Returns (offset s, its std s, drift s/s, its std, the windows kept: centres s, offsets s)."""
    inflate = np.sqrt(max(1.0, lay.w / params.window_step_s))  # windows overlap: errors correlated
    drift = 0.0
    drift_std = float("nan")
    offset_s = lag_global
    offset_std = float("nan")
    if wt_a.size >= 3:
        # reject windows that jumped to an alias (robust: 3.5 MAD around the median)
        med = np.median(wo_a)
        mad = np.median(np.abs(wo_a - med)) * 1.4826 + 1e-6
        ok = np.abs(wo_a - med) <= 3.5 * mad + 2 * lay.dt
        wt_a, wo_a = wt_a[ok], wo_a[ok]
    if params.fit_drift and wt_a.size >= 3 and lay.span >= params.min_drift_span_s:
        x = wt_a - t0_rel
        a_mat = np.stack([np.ones_like(x), x], axis=1)
        coef, *_ = np.linalg.lstsq(a_mat, wo_a, rcond=None)
        res = wo_a - a_mat @ coef
        dof = max(wt_a.size - 2, 1)
        s2 = float(res @ res) / dof
        cov = s2 * np.linalg.inv(a_mat.T @ a_mat)
        offset_s, drift = float(coef[0]), float(coef[1])
        offset_std = float(np.sqrt(cov[0, 0])) * inflate
        drift_std = float(np.sqrt(cov[1, 1])) * inflate
    elif wt_a.size >= 2:
        offset_s = float(np.mean(wo_a))
        offset_std = float(np.std(wo_a, ddof=1) / np.sqrt(wt_a.size)) * inflate
    # the view-dependent distortion of the distance signals shifts every window alike, so
    # it does not average out over windows: a floor on the standard error
    offset_std = float(np.hypot(offset_std, params.offset_std_floor_s)) if np.isfinite(offset_std) else offset_std
    return offset_s, offset_std, drift, drift_std, wt_a, wo_a


def _estimate_clock(ref: Skeletons, sk: Skeletons, params: TimeSyncParams, max_gap_s: float, center_s: float,
                    half_s: float) -> ClockFit:
    """The fine search of :func:`estimate_clock` within center_s +- half_s (host - reference, s):

    1. the grids and the FFT block layout (:func:`_layout`);
    2. the distance channels that move in both sensors, standardised (:func:`_channels`);
    3. the global correlation peak under both lateral labellings, checked (:func:`_global_peak`);
    4. the offset refined on the fine channels (:func:`_fine_offset`);
    5. the offsets of sliding windows along the whole overlap (:func:`_window_offsets`);
    6. offset and drift fitted to them (:func:`fit_offsets`).

    Raises StageError naming the sensor (no motion, no or no clear peak, too little overlap).
    """
    name = sk.sensor
    lay = _layout(ref, sk, params, center_s, half_s)
    sig = _Signals(ref, sk, params, lay, max_gap_s)
    ch = _channels(sig, sk.joint_set, params, name, ref.sensor)
    # the symmetric channels' sums over the whole overlap serve the global peak (its span) and
    # every window
    fine = _fine_sums(ch, lay)
    best = _check_peak(_global_peak(ch, lay, params, _global_sums(ch, lay, fine)), lay, params, name, ref.sensor,
                       half_s)
    val, swapped, (_i, fi, _v, margin), _cnt = best
    lag_global = center_s + (lay.m_lo + fi) * lay.dt  # host - reference, s
    bs, centre_m, chan_w, lag_global = _fine_offset(sig, ch, lay, swapped, lag_global, fine)
    wt_a, wo_a = _window_offsets(bs, centre_m, chan_w, lay, params, name)
    t0_rel = (int(sk.t_ns[0]) - lay.origin) / 1e9
    offset_s, offset_std, drift, drift_std, wt_a, wo_a = fit_offsets(wt_a, wo_a, lag_global, t0_rel, lay, params)
    if abs(offset_s - lag_global) > 2 * params.window_search_s:
        log.warning("%s: windowed clock offsets disagree with the global peak (%.4f vs %.4f s)",
                    name, offset_s, lag_global)
    return ClockFit(
        offset_ns=int(round(offset_s * 1e9)), drift=drift, t0_ns=int(sk.t_ns[0]),
        offset_std_ns=offset_std * 1e9, drift_std=drift_std, peak_corr=float(val), peak_margin=float(margin),
        lateral_swapped=bool(swapped), method="xcorr",
        window_t_ns=(np.round(wt_a * 1e9).astype(np.int64) + lay.origin),
        window_offset_ns=np.round(wo_a * 1e9).astype(np.int64),
    )
