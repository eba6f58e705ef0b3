"""The report's PNG figures (matplotlib, Agg backend: no display needed).

- ``report_knee_angle.png``: left knee flexion (clinical convention) over time, one panel per method, as
  the paper's Fig. 4 (a: the reference sensor's initial data; then AWF, RO+AF, RO+AWF, kinlog);
- ``report_bone_spread.png``: standard deviation of the Table I bones per method (grouped bars, cm);
- ``report_weights.png``: the kinlog fusion's weight of each sensor over time (mean over joints, and
  for the left knee);
- ``report_bland_altman.png`` (with a reference): Bland-Altman plots per gait parameter
  (``kinlog.report.reference_view``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from kinlog.io.atomic import atomic_path
from kinlog.metrics.weights import weight_lines
from kinlog.report.build import METHODS, Report
from kinlog.report.reference_view import bland_altman_figure


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    _plt().close(fig)


def _t(t_ns: np.ndarray, t0: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0) / 1e9


# A line of more points than this is drawn from its envelope: a 9-inch panel at 110 dpi is
# ~1000 pixels wide, so 2 x 2000 points keep every pixel column's extremes. Shorter series
# (2 min 13 s at 30 Hz) are drawn as they are, point for point.
MAX_LINE_POINTS = 4000


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_LINE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) unchanged when ``len(t) <= max_points``; otherwise, per bucket of consecutive
    samples (``max_points // 2`` buckets), its smallest and its largest value at their own
    times, in time order: what a line of every sample shows at the figure's resolution. NaN
    values are skipped; a bucket of NaN only gives two NaN (the line keeps its gap).

    t float64 (n,) ascending, y float64 (n,); returns float64 arrays of at most ``max_points``.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = len(t)
    if n <= max_points:
        return t, y
    k = -(-n // (max_points // 2))  # samples per bucket
    nb = -(-n // k)
    pad = nb * k - n
    yy = np.concatenate([y, np.full(pad, np.nan)]).reshape(nb, k)
    finite = np.isfinite(yy)
    lo = np.where(finite, yy, np.inf).argmin(axis=1)
    hi = np.where(finite, yy, -np.inf).argmax(axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    idx = (np.arange(nb)[:, None] * k + np.stack([first, second], axis=1)).ravel()
    empty = np.repeat(~finite.any(axis=1), 2)
    idx = np.minimum(idx, n - 1)  # the padded tail's all-NaN bucket points at a real time
    out_y = np.where(empty, np.nan, y[idx])
    return t[idx], out_y


def knee_angle_figure(rep: Report, path: Path) -> bool:
    ref = rep.data["session"].get("reference")
    panels = [(f"{ref} initial data", f"{ref}/initial")] + [(m, m) for m in METHODS] + [("truth", "truth")]
    panels = [(title, key) for title, key in panels if key in rep.series]
    if not panels:
        return False
    plt = _plt()
    t0 = min(int(rep.series[k].t_ns[0]) for _, k in panels if len(rep.series[k].t_ns))
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 1.9 * len(panels) + 0.6), sharex=True, squeeze=False)
    for ax, (title, key) in zip(axes[:, 0], panels, strict=True):
        s = rep.series[key]
        ax.plot(*envelope(_t(s.t_ns, t0), s.knee_flexion_left_deg if s.knee_flexion_left_deg is not None
                          else 180.0 - s.knee_left_deg), lw=0.9)
        per = _periodicity(rep, key)
        ax.set_title(title + (f"  (periodicity {per:.2f})" if per is not None else ""), fontsize=9, loc="left")
        ax.set_ylabel("flexion (deg)")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("Left knee flexion during walking (clinical: 0 deg = straight, flexion +; cf. paper Fig. 4)",
                 fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return True


def _periodicity(rep: Report, key: str) -> float | None:
    if key == "truth":
        e = (rep.data.get("truth") or {}).get("series") or {}
    elif "/" in key:
        s, kind = key.split("/")
        e = rep.data["sensors"].get(s, {}).get(kind, {})
    else:
        e = rep.data["methods"].get(key, {})
    return ((e.get("gait") or {}).get("knee_periodicity") or {}).get("left")


def bone_spread_figure(rep: Report, path: Path) -> bool:
    bones = rep.data["session"].get("table1_bones", [])
    methods = [m for m in METHODS if isinstance(rep.data["methods"].get(m, {}).get("bone_length_std_m"), dict)]
    if not bones or not methods:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 4.2))
    width = 0.8 / len(methods)
    x = np.arange(len(bones))
    for i, m in enumerate(methods):
        d = rep.data["methods"][m]["bone_length_std_m"]
        v = np.array([d.get(b) if d.get(b) is not None else np.nan for b in bones], dtype=float) * 100
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, v, width, label=m)
    ax.set_xticks(x, [b.replace("-", "-\n") for b in bones], fontsize=7)
    ax.set_ylabel("std of bone length (cm)")
    ax.set_title("Bone-length spread per method (Table I bones)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    return True


def weights_figure(rep: Report, path: Path) -> bool:
    lines = weight_lines(rep.weights, rep.joint_set, rep.extra)
    if lines is None:
        return False
    t_ns, sensors, mean, knee = lines
    plt = _plt()
    t = _t(t_ns, int(t_ns[0]))
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for i, s in enumerate(sensors):
        axes[0].plot(*envelope(t, mean[:, i]), lw=0.8, label=s)
        if knee is not None:
            axes[1].plot(*envelope(t, knee[:, i]), lw=0.8, label=s)
    axes[0].set_title("kinlog fusion: mean weight of each sensor over the joints it contributes",
                      fontsize=9, loc="left")
    axes[1].set_title("weight of each sensor for the left knee", fontsize=9, loc="left")
    for ax in axes:
        ax.set_ylabel("weight")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=min(5, len(sensors)))
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    _save(fig, path)
    return True


FIGURES = {
    "Knee angle over time (Fig. 4)": ("report_knee_angle.png", knee_angle_figure),
    "Bone-length spread per method": ("report_bone_spread.png", bone_spread_figure),
    "Fusion weights over time": ("report_weights.png", weights_figure),
    "Bland-Altman against the reference": ("report_bland_altman.png", bland_altman_figure),
}


def write_figures(rep: Report, folder: Path) -> dict[str, str]:
    """Draw every figure that has data into ``folder``; returns title -> file name written."""
    out = {}
    for title, (fname, fn) in FIGURES.items():
        if fn(rep, folder / fname):
            out[title] = fname
    return out
