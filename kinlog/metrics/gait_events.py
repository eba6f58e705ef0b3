"""Gait events and spatiotemporal parameters per stride, from a skeleton series.

Events (Zeni et al. 2008, "Two simple methods for determining gait events during treadmill
and overground walking using kinematic data", with the Kinect's foot joint for their heel and
toe markers and its pelvis for their sacrum): a foot's **heel strike** is a maximum of
``(foot - pelvis) . forward`` (the foot farthest ahead of the pelvis), its **toe off** a
minimum (farthest behind). ``forward`` and ``lateral`` are the walker axes of
``kinlog.metrics.gait.body_axes`` (constant over the series: treadmill or straight walkway).
Event times are refined below the frame interval by a parabola through the peak's neighbours.

A **stride** of a foot runs from one of its heel strikes to the next; it is kept when it is
0.5-1.6 x the median stride of the series, 0.5-2.5 s long (walking; ``gait.STRIDE_MIN_S`` /
``STRIDE_MAX_S``) and both feet have a value at its heel strike.
Per stride of side ``s`` (``o`` the other foot), with the feet's positions interpolated at the
event times:

- ``stride_time_s``: heel strike to heel strike of ``s``;
- ``step_time_s``: the other foot's last heel strike before this one to this one;
- ``cadence_steps_per_min``: ``120 / stride_time_s``;
- ``step_length_m``: ``(foot_s - foot_o) . forward`` at the heel strike of ``s``;
- ``step_width_m``: ``|(foot_s - foot_o) . lateral|`` at the heel strike of ``s``;
- ``stance_pct``: heel strike to the first toe off of ``s`` inside the stride, % of the
  stride; ``swing_pct = 100 - stance_pct`` (NaN when no toe off falls inside);
- ``knee_flexion_range_deg`` / ``knee_flexion_peak_deg``: max - min and max of the knee
  flexion of ``s`` (clinical convention, ``gait.knee_flexion``) over the stride's frames (NaN
  when fewer than ``MIN_COVER`` of them have a value), after a zero-phase low-pass at
  ``lowpass.KNEE_CUTOFF_HZ`` (6 Hz) of each run of valid frames (``filtered_knee_flexion``), as a
  gait lab filters its trajectories (Winter 2009): the max - min of a noisy angle is widened
  by its noise (2 mm white marker noise at 100 Hz: ~1.2 deg), a bias and not motion.

The summary of a parameter is its mean and standard deviation (ddof 1) over strides, per
side and pooled; **symmetry** is Robinson et al.'s (1987) symmetry index
``SI = 200 |L - R| / (L + R)`` in % of the side means (0 = symmetric) and the ratio ``L / R``.

Pure numpy: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kinlog.joints import JointSet, role
from kinlog.metrics.gait import (
    KNEE_CUTOFF_HZ,
    STRIDE_MAX_S,
    STRIDE_MIN_S,
    BodyAxes,
    body_axes,
    frames_in,
    heel_strikes,
    knee_flexion,
    lowpass_runs,
    toe_offs,
)

SIDES = ("left", "right")
PARAMETERS = ("stride_time_s", "step_time_s", "cadence_steps_per_min", "step_length_m", "step_width_m",
              "stance_pct", "swing_pct", "knee_flexion_range_deg", "knee_flexion_peak_deg")
# parameters with a left and a right value whose symmetry is reported
SYMMETRY = ("step_length_m", "step_time_s", "stance_pct", "swing_pct")
STRIDE_RANGE = (0.5, 1.6)  # kept strides, as multiples of the median stride
MIN_COVER = 0.8  # share of a stride's frames with a knee flexion for its range


@dataclass(frozen=True)
class GaitEvents:
    """Heel strikes and toe offs per side: int64 ns ascending, on the series' clock."""

    heel_strike_ns: dict[str, np.ndarray]
    toe_off_ns: dict[str, np.ndarray]


def gait_events(t_ns: np.ndarray, positions: np.ndarray, js: JointSet, valid: np.ndarray | None = None,
                axes: BodyAxes | None = None) -> GaitEvents:
    """Heel strikes and toe offs of both feet (see module doc).

    t_ns: int64 (n_frames,); positions: float64 (n_frames, n_joints, 3), metres, any frame.
    """
    pos = _masked(positions, valid)
    axes = axes if axes is not None else body_axes(pos, js)
    return GaitEvents({s: heel_strikes(t_ns, pos, js, s, axes=axes) for s in SIDES},
                      {s: toe_offs(t_ns, pos, js, s, axes=axes) for s in SIDES})


@dataclass
class StrideTable:
    """Per-stride parameters: ``side`` (n,) "left"/"right", ``start_ns``/``end_ns`` int64 (n,)
    heel strikes, ``values``: parameter -> float64 (n,) (NaN where undefined); ``notes`` say
    what could not be found."""

    side: np.ndarray
    start_ns: np.ndarray
    end_ns: np.ndarray
    values: dict[str, np.ndarray]
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.start_ns.size)

    def of(self, side: str) -> np.ndarray:
        """bool (n,): the strides of one side."""
        return self.side == side


def _masked(positions: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    pos = np.asarray(positions, dtype=np.float64)
    if valid is not None:
        pos = np.where(np.asarray(valid, dtype=bool)[..., None], pos, np.nan)
    return pos


def positions_at(t_ns: np.ndarray, x: np.ndarray, at_ns: np.ndarray, max_gap_s: float = 0.25) -> np.ndarray:
    """Linear interpolation of a series ``x`` (n, ...) at times ``at_ns`` (m,); NaN where the
    bracketing frames are missing, farther apart than ``max_gap_s``, or outside the series."""
    t = np.asarray(t_ns, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    at = np.asarray(at_ns, dtype=np.int64)
    if t.size < 2 or at.size == 0:
        return np.full((at.size, *x.shape[1:]), np.nan)
    j = np.clip(np.searchsorted(t, at, side="right"), 1, t.size - 1)
    lo, hi = j - 1, j
    inside = (at >= t[0]) & (at <= t[-1]) & ((t[hi] - t[lo]) <= max_gap_s * 1e9)
    w = ((at - t[lo]) / np.maximum(t[hi] - t[lo], 1)).reshape((-1,) + (1,) * (x.ndim - 1))
    out = (1.0 - w) * x[lo] + w * x[hi]
    out[~inside] = np.nan
    return out


def stride_table(t_ns: np.ndarray, positions: np.ndarray, js: JointSet, valid: np.ndarray | None = None,
                 events: GaitEvents | None = None, axes: BodyAxes | None = None,
                 knee_cutoff_hz: float = KNEE_CUTOFF_HZ) -> StrideTable:
    """Every stride's parameters (see module doc); ``events`` default to ``gait_events``;
    ``knee_cutoff_hz`` the low-pass of the knee flexion (``filtered_knee_flexion``; 0 = none).

    t_ns: int64 (n_frames,); positions: float64 (n_frames, n_joints, 3) metres, any frame.
    """
    pos = _masked(positions, valid)
    t = np.asarray(t_ns, dtype=np.int64)
    axes = axes if axes is not None else body_axes(pos, js)
    notes: list[str] = []
    empty = StrideTable(np.zeros(0, dtype="<U5"), np.zeros(0, np.int64), np.zeros(0, np.int64),
                        {p: np.zeros(0) for p in PARAMETERS}, notes)
    if not axes.ok:
        notes.append("walking direction undetermined (spine, hips or feet never valid)")
        return empty
    ev = events if events is not None else gait_events(t, pos, js, axes=axes)
    feet = {s: pos[:, role(js, "foot_l" if s == "left" else "foot_r")] for s in SIDES}
    durations = np.concatenate([np.diff(ev.heel_strike_ns[s]) for s in SIDES]) / 1e9
    if durations.size == 0:
        notes.append("fewer than two heel strikes of either foot")
        return empty
    med = float(np.median(durations))
    flex = {s: filtered_knee_flexion(t, pos, js, s, axes, knee_cutoff_hz, notes) for s in SIDES}
    rows: list[tuple[str, int, int, dict[str, float]]] = []
    for s in SIDES:
        o = "right" if s == "left" else "left"
        hs = ev.heel_strike_ns[s]
        hs_o = ev.heel_strike_ns[o]
        to = ev.toe_off_ns[s]
        at = positions_at(t, feet[s], hs)
        at_o = positions_at(t, feet[o], hs)
        frames = frames_in(t, hs)
        for i in range(len(hs) - 1):
            a, b = int(hs[i]), int(hs[i + 1])
            d = (b - a) / 1e9
            if not (STRIDE_RANGE[0] * med <= d <= STRIDE_RANGE[1] * med and STRIDE_MIN_S <= d <= STRIDE_MAX_S):
                continue
            rel = at[i] - at_o[i]
            if not np.isfinite(rel).all():
                continue
            prev_o = hs_o[hs_o < a]
            step_t = (a - int(prev_o[-1])) / 1e9 if prev_o.size else np.nan
            if not (0.0 < step_t < d):
                step_t = np.nan
            inside = to[(to > a) & (to < b)]
            stance = 100.0 * (int(inside[0]) - a) / (b - a) if inside.size else np.nan
            k = flex[s][frames[i]]
            ok = np.isfinite(k)
            rng_k, peak = ((float(k[ok].max() - k[ok].min()), float(k[ok].max()))
                           if k.size >= 3 and ok.mean() >= MIN_COVER else (np.nan, np.nan))
            rows.append((s, a, b, {
                "stride_time_s": d, "step_time_s": step_t, "cadence_steps_per_min": 120.0 / d,
                "step_length_m": float(rel @ axes.forward), "step_width_m": float(abs(rel @ axes.lateral)),
                "stance_pct": stance, "swing_pct": 100.0 - stance,
                "knee_flexion_range_deg": rng_k, "knee_flexion_peak_deg": peak,
            }))
    if not rows:
        notes.append("no complete stride with both feet valid at its heel strike")
        return empty
    rows.sort(key=lambda r: r[1])
    return StrideTable(np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=np.int64),
                       np.array([r[2] for r in rows], dtype=np.int64),
                       {p: np.array([r[3][p] for r in rows], dtype=np.float64) for p in PARAMETERS}, notes)


def filtered_knee_flexion(t_ns: np.ndarray, positions: np.ndarray, js: JointSet, side: str,
                          axes: BodyAxes | None = None, cutoff_hz: float = KNEE_CUTOFF_HZ,
                          notes: list[str] | None = None) -> np.ndarray:
    """Knee flexion (``gait.knee_flexion``, deg, float64 (n_frames,)) low-passed run by run
    (``lowpass.lowpass_runs``: zero-phase Butterworth at ``cutoff_hz``, gaps kept); what could
    not be filtered is appended to ``notes``. positions (n_frames, n_joints, 3) m, NaN = missing."""
    lp = lowpass_runs(t_ns, knee_flexion(positions, js, side, axes=axes), cutoff_hz)
    if notes is not None and lp.dropped:
        notes.append(f"{side} knee flexion: {lp.dropped} frames in runs too short to low-pass left out")
    if notes is not None and not lp.filtered:
        notes.append(f"{side} knee flexion not low-passed (frame rate too low for {cutoff_hz:g} Hz)")
    return lp.values


def _mean_sd(v: np.ndarray) -> tuple[float, float, int]:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan"), int(v.size)


def symmetry_index(left: float, right: float) -> float:
    """Robinson's symmetry index, %: ``200 |L - R| / (L + R)``; NaN when undefined (L + R = 0)."""
    tot = left + right
    if not (np.isfinite(tot) and tot != 0):
        return float("nan")
    return float(200.0 * abs(left - right) / abs(tot))


def summarise(table: StrideTable) -> dict[str, dict[str, float | int]]:
    """parameter -> {"mean", "sd", "n", "left_mean", "left_sd", "left_n", "right_...", and for the
    ``SYMMETRY`` parameters "symmetry_index_pct" and "ratio_left_right"} (NaN when undefined)."""
    out: dict[str, dict[str, float | int]] = {}
    for p in PARAMETERS:
        v = table.values[p]
        m, sd, n = _mean_sd(v)
        e: dict[str, float | int] = {"mean": m, "sd": sd, "n": n}
        for s in SIDES:
            e[f"{s}_mean"], e[f"{s}_sd"], e[f"{s}_n"] = _mean_sd(v[table.of(s)])
        if p in SYMMETRY:
            lm, rm = float(e["left_mean"]), float(e["right_mean"])
            e["symmetry_index_pct"] = symmetry_index(lm, rm)
            e["ratio_left_right"] = lm / rm if np.isfinite(lm) and np.isfinite(rm) and rm != 0 else float("nan")
        out[p] = e
    return out


def match_events(est_ns: np.ndarray, true_ns: np.ndarray, max_s: float) -> np.ndarray:
    """Signed error (s) of the nearest estimated event for each true event, float64
    (n_true,); NaN where no estimate lies within ``max_s`` (a missed event)."""
    est = np.sort(np.asarray(est_ns, dtype=np.int64))
    tru = np.asarray(true_ns, dtype=np.int64)
    out = np.full(tru.size, np.nan)
    if est.size == 0:
        return out
    j = np.clip(np.searchsorted(est, tru), 1, max(est.size - 1, 1))
    cand = np.stack([est[np.maximum(j - 1, 0)], est[np.minimum(j, est.size - 1)]], axis=1)
    err = (cand - tru[:, None]) / 1e9
    best = err[np.arange(tru.size), np.argmin(np.abs(err), axis=1)]
    out[np.abs(best) <= max_s] = best[np.abs(best) <= max_s]
    return out
