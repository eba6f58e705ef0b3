"""Gait measures on a skeleton series: the paper's knee angle and step width, and beyond the
paper gait events, cadence, stride time, knee range of motion per cycle and a periodicity score.

Conventions (all documented in docs/report.md):

- Knee angle (paper eqs. 20-22): the angle at the knee between knee->hip and knee->ankle, in
  degrees; 180 deg is a straight leg. Computed for both legs. Used where the paper's Table II
  is reproduced; everywhere else kinlog reports knee flexion in the clinical convention
  (``knee_flexion``: 0 deg straight, flexion positive, hyperextension negative).
- Body axes. ``up`` is the mean direction of the spine (pelvis -> chest), i.e. gravity's
  opposite for an upright walker, estimated from the data because a Kinect is often tilted.
  ``forward`` is the principal horizontal direction of the feet's motion relative to the
  pelvis (on a treadmill or overground, the feet swing fore and aft of the pelvis), signed
  to agree with the way the pelvis faces (``left x up`` with left = right hip -> left hip); when
  the feet do not move enough to define a direction (ratio of the first two principal
  variances < 2), the pelvis-facing direction is used instead. ``lateral = up x forward``
  (the walker's left). The axes are constant over a series: this suits treadmill walking
  (the paper's set-up) and straight walkways, not turning.
- Step width (paper eq. 23, with the lateral axis above instead of the camera's x axis):
  ``|(FootLeft - FootRight) . lateral|`` in every frame, metres.
- Heel strikes: the frames where a foot is farthest forward of the pelvis (Zeni et al. 2008,
  "Two simple methods for determining gait events during treadmill and overground walking
  using kinematic data"), local maxima of ``(foot - pelvis) . forward``.
- Stride time: median interval between consecutive heel strikes of the same foot (both feet
  pooled); cadence = 120 / stride time, in steps per minute.
- Knee range of motion: max - min of the knee angle within each stride of that leg (heel
  strike to next heel strike of the same foot, strides with >= 80 % of frames valid).
- Periodicity score (the paper's Fig. 4 claim, "more obvious periodicity and less noise", as a
  number): cycle consistency of the knee angle. Each stride of that leg (heel strike to next
  heel strike, >= 80 % valid, not longer than 1.6 x the median stride) is time-normalised to
  101 points; the score is the share of the knee angle's variance explained by the mean
  cycle, ``1 - sum (x_ij - mean_j)^2 / sum (x_ij - mean)^2`` (needs >= 3 strides). 1 = every
  stride has the same shape; noise and outliers lower it; about 0 for noise. Time
  normalisation makes it insensitive to the natural variation of stride duration, which
  lowers a plain autocorrelation at the stride lag (``periodicity_score``, kept as a
  library function) even for clean data.

Series are resampled onto a uniform grid at the median frame interval before events and
autocorrelations are computed; gaps longer than ``max_gap_s`` stay missing.

Pure numpy (+ scipy.signal): no I/O.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.signal import butter, filtfilt, find_peaks

from kinlog.joints import JointSet, role
from kinlog.metrics.lowpass import (  # noqa: F401 - the low-pass lives there; its names stay importable here
    FILTER_RATE_HZ,
    KNEE_CUTOFF_HZ,
    RUN_GAP_S,
    Lowpassed,
    frame_interval_s,
    lowpass_runs,
)

STRIDE_MIN_S = 0.5
STRIDE_MAX_S = 2.5
EVENT_CUTOFF_HZ = 6.0


def _side_roles(side: str) -> tuple[str, str, str, str]:
    s = {"left": "l", "right": "r"}.get(side)
    if s is None:
        msg = f"side must be 'left' or 'right', got {side!r}"
        raise ValueError(msg)
    return f"hip_{s}", f"knee_{s}", f"ankle_{s}", f"foot_{s}"


def _masked(positions: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    pos = np.asarray(positions, dtype=np.float64)
    if valid is not None:
        pos = np.where(np.asarray(valid, dtype=bool)[..., None], pos, np.nan)
    return pos


def knee_angle(positions: np.ndarray, js: JointSet, side: str = "left", valid: np.ndarray | None = None) -> np.ndarray:
    """Knee angle of eqs. 20-22 in degrees, float64 (n_frames,); NaN where hip, knee or ankle is missing.

    positions: float64 (n_frames, n_joints, 3), metres, any frame; side "left" or "right".
    """
    pos = _masked(positions, valid)
    h, k, a, _ = (role(js, r) for r in _side_roles(side))
    v_kh = pos[:, h] - pos[:, k]
    v_ka = pos[:, a] - pos[:, k]
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.einsum("ij,ij->i", v_kh, v_ka) / (np.linalg.norm(v_kh, axis=1) * np.linalg.norm(v_ka, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def knee_flexion(positions: np.ndarray, js: JointSet, side: str = "left", valid: np.ndarray | None = None,
                 axes: BodyAxes | None = None) -> np.ndarray:
    """Knee flexion in the clinical convention, degrees, float64 (n_frames,): 0 = straight,
    flexion positive, hyperextension negative; NaN where hip, knee or ankle is missing.

    The magnitude is ``180 - knee_angle`` (the angle between the thigh, hip -> knee, and the
    shank, knee -> ankle). The sign comes from the sagittal plane: flexion when the shank turns
    backwards from the thigh's line, ``(thigh x shank) . lateral > 0`` with the walker's
    ``lateral`` axis (``axes``, default ``body_axes`` of the series). Without axes (walking
    direction undetermined) the magnitude is returned unsigned.
    """
    pos = _masked(positions, valid)
    flex = 180.0 - knee_angle(pos, js, side)
    axes = axes if axes is not None else body_axes(pos, js)
    if not axes.ok:
        return flex
    h, k, a, _ = (role(js, r) for r in _side_roles(side))
    turn = np.cross(pos[:, k] - pos[:, h], pos[:, a] - pos[:, k]) @ axes.lateral
    return np.where(turn < 0, -flex, flex)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 and np.isfinite(n) else np.full(3, np.nan)


@dataclass(frozen=True)
class BodyAxes:
    """Walker axes in the series' frame: unit float64 (3,) vectors (NaN when undetermined).

    ``source`` says how forward was found: "feet" (principal foot motion), "pelvis" (facing), or "" (none).
    """

    up: np.ndarray
    forward: np.ndarray
    lateral: np.ndarray
    source: str = ""

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.lateral).all())


def body_axes(positions: np.ndarray, js: JointSet, valid: np.ndarray | None = None) -> BodyAxes:
    """Estimate up / forward / lateral (see module doc) from a series (n_frames, n_joints, 3)."""
    pos = _masked(positions, valid)
    pelvis, chest = pos[:, role(js, "pelvis")], pos[:, role(js, "chest")]
    spine = chest - pelvis
    norms = np.linalg.norm(spine, axis=1)
    ok = np.isfinite(norms) & (norms > 1e-6)
    nan3 = np.full(3, np.nan)
    if not ok.any():
        return BodyAxes(nan3, nan3, nan3)
    up = _unit((spine[ok] / norms[ok, None]).mean(axis=0))

    def horiz(v: np.ndarray) -> np.ndarray:
        return v - (v @ up)[..., None] * up

    left = horiz(pos[:, role(js, "hip_l")] - pos[:, role(js, "hip_r")])
    left = left[np.isfinite(left).all(axis=1)]
    facing = _unit(np.cross(_unit(left.mean(axis=0)), up)) if len(left) else nan3
    rel = []
    for f in ("foot_l", "foot_r"):
        d = horiz(pos[:, role(js, f)] - pelvis)
        d = d[np.isfinite(d).all(axis=1)]
        if len(d) >= 3:
            rel.append(d - d.mean(axis=0))
    forward, source = nan3, ""
    if rel:
        d = np.concatenate(rel)
        evals, evecs = np.linalg.eigh(d.T @ d / len(d))
        # eigh sorts ascending; the smallest is ~0 along up (projected out)
        if evals[-1] > 2.0 * evals[-2] and evals[-1] > 1e-6:
            forward, source = evecs[:, -1], "feet"
            if np.isfinite(facing).all() and forward @ facing < 0:
                forward = -forward
    if source == "" and np.isfinite(facing).all():
        forward, source = facing, "pelvis"
    if source == "":
        return BodyAxes(up, nan3, nan3)
    forward = _unit(horiz(forward))
    return BodyAxes(up, forward, _unit(np.cross(up, forward)), source)


def step_width(positions: np.ndarray, js: JointSet, valid: np.ndarray | None = None,
               axes: BodyAxes | None = None) -> np.ndarray:
    """Step width of eq. 23 along the walker's lateral axis, metres, float64 (n_frames,).

    NaN where a foot is missing or the axes cannot be determined. ``axes`` defaults to
    ``body_axes`` of the same series.
    """
    pos = _masked(positions, valid)
    axes = axes if axes is not None else body_axes(pos, js)
    d = pos[:, role(js, "foot_l")] - pos[:, role(js, "foot_r")]
    return np.abs(d @ axes.lateral)


# --- uniform resampling and autocorrelation ------------------------------------------------


def frames_in(t_ns: np.ndarray, bounds: np.ndarray, closed: bool = False) -> list[Any]:
    """The frames of ``t_ns`` (int64 (n,)) in each window [bounds[i], bounds[i + 1]) (``closed``:
    [bounds[i], bounds[i + 1]]), bounds int64 (m,) ns: slices when ``t_ns`` is ascending (a
    binary search, not a pass over the series per window), else boolean masks; either selects
    the same frames in the same order."""
    t = np.asarray(t_ns, dtype=np.int64)
    b = np.asarray(bounds, dtype=np.int64)
    if t.size < 2 or bool(np.all(t[1:] >= t[:-1])):
        lo = np.searchsorted(t, b[:-1], side="left")
        hi = np.searchsorted(t, b[1:], side="right" if closed else "left")
        return [slice(int(i), max(int(i), int(j))) for i, j in zip(lo, hi, strict=True)]
    return [(t >= s0) & ((t <= s1) if closed else (t < s1)) for s0, s1 in zip(b[:-1], b[1:], strict=True)]


def resample_uniform(t_ns: np.ndarray, x: np.ndarray, max_gap_s: float = 0.25) -> tuple[np.ndarray, np.ndarray, float]:
    """Linear resampling of a 1-D series onto a uniform grid at the median interval.

    Returns (grid t_ns int64 (m,), values float64 (m,), dt seconds); grid points inside a
    gap between valid samples longer than ``max_gap_s`` are NaN.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    dt = frame_interval_s(t)
    ok = np.isfinite(x)
    if not np.isfinite(dt) or ok.sum() < 2:
        return t.copy(), np.full(t.shape, np.nan), dt
    step = int(round(dt * 1e9))
    grid = np.arange(t[0], t[-1] + 1, step, dtype=np.int64)
    tv, xv = t[ok], x[ok]
    out = np.interp(grid, tv, xv, left=np.nan, right=np.nan)
    # mark grid points whose surrounding valid samples are too far apart
    j = np.searchsorted(tv, grid, side="right")
    lo = np.clip(j - 1, 0, len(tv) - 1)
    hi = np.clip(j, 0, len(tv) - 1)
    span = (tv[hi] - tv[lo]) / 1e9
    exact = tv[lo] == grid
    out[(span > max_gap_s) & ~exact] = np.nan
    return grid, out, dt


def autocorrelation(x: np.ndarray, max_lag: int, min_lag: int = 0) -> np.ndarray:
    """Normalised autocorrelation r(k), k = 0..max_lag, of a series with NaN gaps.

    r(k) = sum a_t a_{t+k} / sqrt(sum a_t^2 * sum a_{t+k}^2) over the pairs where both have a
    value, a = x - mean(x). float64 (max_lag + 1,); NaN where fewer than 3 pairs, and below
    ``min_lag`` (not computed).
    """
    x = np.asarray(x, dtype=np.float64)
    ok = np.isfinite(x)
    out = np.full(max_lag + 1, np.nan)
    if np.count_nonzero(ok) < 3:
        return out
    a = np.where(ok, x - x[ok].mean(), 0.0)
    n = len(x)
    for k in range(max(min_lag, 0), min(max_lag, n - 1) + 1):
        both = ok[: n - k] & ok[k:]
        if np.count_nonzero(both) < 3:
            continue
        u, v = a[: n - k][both], a[k:][both]
        den = np.sqrt((u @ u) * (v @ v))
        out[k] = (u @ v) / den if den > 0 else np.nan
    return out


def dominant_period(x: np.ndarray, dt: float, lo_s: float = STRIDE_MIN_S,
                    hi_s: float = STRIDE_MAX_S) -> tuple[float, float]:
    """(period s, autocorrelation there) of the highest autocorrelation peak with lag in [lo_s, hi_s].

    ``x`` uniformly sampled at ``dt`` seconds. (NaN, NaN) when there is no peak in the range.
    """
    if not np.isfinite(dt) or dt <= 0:
        return float("nan"), float("nan")
    hi = int(np.ceil(hi_s / dt))
    lo = max(1, int(np.floor(lo_s / dt)))
    r = autocorrelation(x, hi + 1, min_lag=lo - 1)  # the lags the peak search reads
    best_k, best = -1, -np.inf
    for k in range(lo, min(hi, len(r) - 2) + 1):
        if np.isfinite(r[k]) and r[k] >= r[k - 1] and r[k] >= r[k + 1] and r[k] > best:
            best_k, best = k, r[k]
    if best_k < 0:
        return float("nan"), float("nan")
    return best_k * dt, float(best)


def periodicity_score(x: np.ndarray, dt: float, period_s: float | None = None) -> float:
    """Normalised autocorrelation of ``x`` at its period (see module doc); NaN when undefined.

    With ``period_s`` the highest r(k) for k*dt within +-20 % of it; else the dominant peak
    in 0.5-2.5 s.
    """
    if period_s is None or not np.isfinite(period_s):
        return dominant_period(x, dt)[1]
    lo, hi = int(np.floor(0.8 * period_s / dt)), int(np.ceil(1.2 * period_s / dt))
    r = autocorrelation(x, hi)
    seg = r[max(lo, 1): hi + 1]
    seg = seg[np.isfinite(seg)]
    return float(seg.max()) if seg.size else float("nan")


# --- gait events -------------------------------------------------------------------------


def heel_strikes(t_ns: np.ndarray, positions: np.ndarray, js: JointSet, side: str = "left",
                 valid: np.ndarray | None = None, axes: BodyAxes | None = None) -> np.ndarray:
    """Heel-strike times (int64 ns, ascending) of one foot: maxima of (foot - pelvis) . forward.

    A peak must be at least 0.4 x the signal's dominant period after the previous one and
    stand out by a quarter of the signal's 5-95 % range. Empty when undetermined.
    """
    return foot_extrema(t_ns, positions, js, side, valid, axes, sign=1.0)


def toe_offs(t_ns: np.ndarray, positions: np.ndarray, js: JointSet, side: str = "left",
             valid: np.ndarray | None = None, axes: BodyAxes | None = None) -> np.ndarray:
    """Toe-off times (int64 ns, ascending) of one foot: minima of (foot - pelvis) . forward
    (the foot farthest behind the pelvis, Zeni et al. 2008); the same peak rules as
    ``heel_strikes``. Empty when undetermined."""
    return foot_extrema(t_ns, positions, js, side, valid, axes, sign=-1.0)


def foot_extrema(t_ns: np.ndarray, positions: np.ndarray, js: JointSet, side: str = "left",
                 valid: np.ndarray | None = None, axes: BodyAxes | None = None, *, sign: float = 1.0,
                 cutoff_hz: float = EVENT_CUTOFF_HZ) -> np.ndarray:
    """Times (int64 ns) of the maxima (``sign`` = 1) or minima (-1) of (foot - pelvis) . forward.

    The series is resampled onto a uniform grid (``resample_uniform``), low-pass filtered
    (zero-phase 2nd-order Butterworth at ``cutoff_hz``, the usual 6 Hz for gait kinematics,
    Winter 2009; skipped when the rate is below 2.5 x the cut-off; gaps are bridged for the
    filter and stay excluded as peaks): near its extremum the signal is flat, so a few mm of
    noise would move the peak by tens of ms. A peak is then refined by a parabola through its
    two neighbours (sub-frame times: a 30 Hz series is otherwise quantised to +-17 ms).
    """
    pos = _masked(positions, valid)
    axes = axes if axes is not None else body_axes(pos, js)
    if not axes.ok:
        return np.zeros(0, dtype=np.int64)
    foot = role(js, _side_roles(side)[3])
    s = (pos[:, foot] - pos[:, role(js, "pelvis")]) @ axes.forward
    # the minima's signal is the maxima's negated, exactly: its resampling, autocorrelation and
    # (linear) filter come out negated bit for bit, so both share one computation
    sig = _shared_foot_signal(t_ns, s, cutoff_hz) if sign in (1.0, -1.0) else _foot_signal(t_ns, sign * s, cutoff_hz)
    if sig is None:
        return np.zeros(0, dtype=np.int64)
    grid, x, dt, period, filled = sig
    if sign == -1.0:
        x, filled = -x, -filled
    ok = np.isfinite(x)
    lo_v, hi_v = np.percentile(x[ok], [5, 95])
    peaks, _ = find_peaks(filled, distance=max(1, int(0.4 * period / dt)), prominence=0.25 * (hi_v - lo_v))
    peaks = peaks[ok[peaks]]
    # parabolic refinement
    inner = (peaks > 0) & (peaks < len(x) - 1)
    shift = np.zeros(len(peaks))
    if inner.any():
        p = peaks[inner]
        a, b, c = filled[p - 1], filled[p], filled[p + 1]
        den = a - 2 * b + c
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.where(np.isfinite(den) & (den < 0), 0.5 * (a - c) / den, 0.0)
        shift[inner] = np.clip(np.nan_to_num(d), -0.5, 0.5)
    return grid[peaks] + np.rint(shift * dt * 1e9).astype(np.int64)


FootSignal = tuple[np.ndarray, np.ndarray, float, float, np.ndarray]
# the last few foot signals (content digest -> FootSignal): the heel strikes and toe offs of a
# foot are asked for one after the other (gait(), then the stride table's toe offs)
_FOOT_SIGNALS: dict[bytes, FootSignal | None] = {}
_FOOT_SIGNALS_KEPT = 4


def _foot_signal(t_ns: np.ndarray, s: np.ndarray, cutoff_hz: float) -> FootSignal | None:
    """(grid int64 (m,) ns, resampled float64 (m,), dt s, dominant period s, gap-bridged and
    low-passed float64 (m,)) of ``foot_extrema``'s signal ``s`` (n,); None when undetermined."""
    grid, x, dt = resample_uniform(t_ns, s)
    ok = np.isfinite(x)
    if ok.sum() < 5:
        return None
    period, _ = dominant_period(x, dt)
    if not np.isfinite(period):
        return None
    filled = np.interp(np.arange(len(x)), np.flatnonzero(ok), x[ok])
    if cutoff_hz > 0 and 1.0 / dt > 2.5 * cutoff_hz and len(filled) > 15:
        b_f, a_f = _butter_ba(cutoff_hz * 2.0 * dt)
        filled = filtfilt(b_f, a_f, filled)
    return grid, x, dt, period, filled


def _shared_foot_signal(t_ns: np.ndarray, s: np.ndarray, cutoff_hz: float) -> FootSignal | None:
    """``_foot_signal`` of (t_ns, s), kept for the next call with the same content (the
    returned arrays are shared: not to be modified)."""
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    s = np.ascontiguousarray(s, dtype=np.float64)
    key = hashlib.blake2b(t.tobytes() + s.tobytes() + repr(float(cutoff_hz)).encode(), digest_size=20).digest()
    if key not in _FOOT_SIGNALS:
        while len(_FOOT_SIGNALS) >= _FOOT_SIGNALS_KEPT:
            _FOOT_SIGNALS.pop(next(iter(_FOOT_SIGNALS)))
        _FOOT_SIGNALS[key] = _foot_signal(t, s, cutoff_hz)
    return _FOOT_SIGNALS[key]


@lru_cache(maxsize=64)
def _butter_ba(wn: float) -> tuple[np.ndarray, np.ndarray]:
    """``butter(2, wn)`` (b, a), designed once per cut-off (a sensor's series share one rate)."""
    return butter(2, wn)


def _intervals_s(strikes: list[np.ndarray]) -> np.ndarray:
    d = [np.diff(np.asarray(s, dtype=np.int64)) / 1e9 for s in strikes if len(s) >= 2]
    if not d:
        return np.zeros(0)
    iv = np.concatenate(d)
    med = np.median(iv)
    return iv[iv <= 1.6 * med]  # a longer interval spans a missed strike or a gap


def set_stride_time(res: GaitResult) -> None:
    """``res.stride_time_s`` (s, median stride interval) and ``res.cadence_steps_per_min`` from
    ``res.heel_strikes_ns``, or a note when there are fewer than two strikes per foot."""
    iv = _intervals_s(list(res.heel_strikes_ns.values()))
    if iv.size:
        res.stride_time_s = float(np.median(iv))
        res.cadence_steps_per_min = 120.0 / res.stride_time_s
    else:
        res.notes.append("no heel strikes found (fewer than two per foot)")


def knee_rom_per_cycle(t_ns: np.ndarray, angle: np.ndarray, strikes: np.ndarray, min_cover: float = 0.8) -> np.ndarray:
    """Range of motion (deg) of a knee angle series in each stride [strike_i, strike_i+1).

    Strides with less than ``min_cover`` of their frames valid are skipped. float64 (n_cycles,).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    a = np.asarray(angle, dtype=np.float64)
    out = []
    for sel in frames_in(t, strikes):
        v = a[sel]
        if v.size < 3:
            continue
        if np.isfinite(v).mean() < min_cover:
            continue
        out.append(np.nanmax(v) - np.nanmin(v))
    return np.asarray(out, dtype=np.float64)


def cycle_consistency(t_ns: np.ndarray, x: np.ndarray, strikes: np.ndarray, n_points: int = 101,
                      min_cover: float = 0.8) -> tuple[float, int]:
    """(score, strides used): share of the variance of ``x`` explained by its mean stride cycle.

    t_ns int64 (n,), x float64 (n,) (NaN = missing), strikes int64 heel-strike times of one leg.
    NaN score with fewer than 3 usable strides (see module doc).
    """
    if len(strikes) < 4:
        return float("nan"), 0
    c = stride_cycles(t_ns, x, strikes, n_points, min_cover)
    if len(c) < 3:
        return float("nan"), len(c)
    total = ((c - c.mean()) ** 2).sum()
    if total <= 0:
        return float("nan"), len(c)
    return float(1.0 - ((c - c.mean(axis=0)) ** 2).sum() / total), len(c)


def stride_cycles(t_ns: np.ndarray, x: np.ndarray, strikes: np.ndarray, n_points: int = 101,
                  min_cover: float = 0.8, *, starts: tuple[int, int] | None = None) -> np.ndarray:
    """The time-normalised cycles of ``cycle_consistency``: float64 (n_cycles, n_points).

    A stride [s0, s1] between consecutive ``strikes`` (int64 ns) counts when it is not longer
    than 1.6 x the median stride, has >= 5 frames and ``min_cover`` of them valid.
    ``starts``: only strides whose s0 lies in [start, stop) ns (a time chunk's core).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    st = np.asarray(strikes, dtype=np.int64)
    if len(st) < 2:
        return np.zeros((0, n_points))
    dur = np.diff(st)
    med = np.median(dur)
    cycles = []
    steps = np.arange(n_points, dtype=np.float64)
    for s0, d, sel in zip(st[:-1], dur, frames_in(t, st, closed=True), strict=True):
        if d > 1.6 * med or (starts is not None and not starts[0] <= s0 < starts[1]):
            continue
        v = x[sel]
        ok = np.isfinite(v)
        if v.size < 5 or np.count_nonzero(ok) / v.size < min_cover:
            continue
        tt = (t[sel][ok] - s0).astype(np.float64)
        # np.linspace(0, d, n_points)'s arithmetic without its per-call overhead
        grid = steps * (np.float64(float(d)) / (n_points - 1)) + 0.0
        grid[-1] = float(d)
        cycles.append(np.interp(grid, tt, v[ok]))
    return np.asarray(cycles).reshape(-1, n_points)


@dataclass
class GaitResult:
    """Gait measures of one series. Times int64 ns; lengths m; angles deg; NaN when undetermined."""

    t_ns: np.ndarray
    knee_angle_deg: dict[str, np.ndarray]  # "left"/"right" -> (n_frames,)
    step_width_m: np.ndarray  # (n_frames,)
    axes: BodyAxes
    heel_strikes_ns: dict[str, np.ndarray] = field(default_factory=dict)
    stride_time_s: float = float("nan")
    cadence_steps_per_min: float = float("nan")
    knee_rom_deg: dict[str, np.ndarray] = field(default_factory=dict)
    periodicity: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def gait(t_ns: np.ndarray, positions: np.ndarray, js: JointSet, valid: np.ndarray | None = None,
         cycle_strikes: dict[str, np.ndarray] | None = None) -> GaitResult:
    """Every gait measure of a series (see module doc).

    t_ns: int64 (n_frames,); positions: float64 (n_frames, n_joints, 3) metres, any frame.
    cycle_strikes: side -> heel-strike times (int64 ns, same clock) that segment the strides
    for the periodicity score instead of the series' own (so that several series on one
    timeline are scored on the same strides).
    """
    pos = _masked(positions, valid)
    t = np.asarray(t_ns, dtype=np.int64)
    axes = body_axes(pos, js)
    res = GaitResult(
        t_ns=t,
        knee_angle_deg={s: knee_angle(pos, js, s) for s in ("left", "right")},
        step_width_m=step_width(pos, js, axes=axes) if axes.ok else np.full(len(t), np.nan),
        axes=axes,
    )
    if not axes.ok:
        res.notes.append("walking direction undetermined (spine, hips or feet never valid)")
    for side in ("left", "right"):
        res.heel_strikes_ns[side] = heel_strikes(t, pos, js, side, axes=axes)
    set_stride_time(res)
    for side in ("left", "right"):
        ang = res.knee_angle_deg[side]
        res.knee_rom_deg[side] = knee_rom_per_cycle(t, ang, res.heel_strikes_ns[side])
        seg = cycle_strikes.get(side) if cycle_strikes else None
        res.periodicity[side], _ = cycle_consistency(t, ang, seg if seg is not None else res.heel_strikes_ns[side])
    return res
