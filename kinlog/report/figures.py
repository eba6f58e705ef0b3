"""The report's PNG figures (matplotlib, Agg backend: no display needed).

- ``report_knee_angle.png``: left knee flexion (clinical convention) over time, one panel per method, as
  the paper's Fig. 4 (a: the reference sensor's initial data; then AWF, RO+AF, RO+AWF, kinlog);
- ``report_bone_spread.png``: standard deviation of the Table I bones per method (grouped bars, cm);
- ``report_weights.png``: the kinlog fusion's weight of each sensor over time (mean over joints, and
  for the left knee);
- ``report_bland_altman.png`` (with a reference): Bland-Altman plots per gait parameter
  (``kinlog.report.reference_view``).

Drawn for little CPU: matplotlib Figures on their own Agg canvas (no pyplot), a fixed layout in
inches (no tight_layout), legends in fixed places, one draw per figure, RGB PNGs at a low zlib
level; a series longer than two points per pixel column is drawn as the band of its extremes.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.io.atomic import atomic_path
from kinlog.metrics.weights import weight_lines
from kinlog.report.build import METHODS, Report
from kinlog.report.reference_view import bland_altman_figure

DPI = 110
# zlib level of the PNGs: 3 writes them about twice as fast as PIL's default 6 for a few per
# cent more bytes (line plots on white compress well at any level)
PNG_COMPRESS_LEVEL = 3


def _plt() -> Any:
    """matplotlib.pyplot on the Agg backend (``reference_view``'s figure uses it)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _figure(width_in: float, height_in: float) -> Any:
    """A matplotlib Figure on its own Agg canvas: no pyplot, no figure manager to create and close."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: Path) -> None:
    """Draw ``fig`` once on its Agg canvas and write it as an RGB PNG (atomically)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image, PngImagePlugin

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    image = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"Matplotlib version{sys.modules['matplotlib'].__version__}, https://matplotlib.org/")
    with atomic_path(path) as tmp:
        image.convert("RGB").save(tmp, format="png", compress_level=PNG_COMPRESS_LEVEL, pnginfo=info, dpi=(DPI, DPI))
    if "matplotlib.pyplot" in sys.modules:  # a pyplot figure (reference_view) is released
        sys.modules["matplotlib.pyplot"].close(fig)


def _t(t_ns: np.ndarray, t0: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0) / 1e9


# ``envelope``'s default bound (and the chunked report's ``Decimator``'s): 2 x 2000 points keep
# the extremes of every pixel column of a 9-inch panel at 110 dpi twice over. The figures draw
# at most one minimum and one maximum per pixel column of their axes (``_trace``).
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


# The fixed layout, in inches (it replaces tight_layout, which lays every text out and draws
# the figure once more to measure them): y tick labels of up to 4 characters at 10 pt
# ("-150", "17.5"), the y label beside them, the x tick labels and the x label below.
_LEFT_IN, _RIGHT_IN = 0.85, 0.2
_YLABEL_IN = 0.56  # the (rotated) y label's right edge, left of the axes
_XLABEL_IN = 0.26  # the x label's top, below the axes
_TITLE_PAD_PT = 4.0


def _panels(fig: Any, n: int, top_in: float, bottom_in: float, gap_in: float) -> list[Any]:
    """``n`` axes stacked in ``fig`` (sharing x) within fixed margins (inches), their y and x
    labels' places fixed too: nothing is placed from the extents of drawn texts."""
    w, h = fig.get_size_inches()
    panel_h = (h - top_in - bottom_in - gap_in * (n - 1)) / n
    fig.subplots_adjust(left=_LEFT_IN / w, right=1 - _RIGHT_IN / w, top=1 - top_in / h, bottom=bottom_in / h,
                        hspace=gap_in / panel_h)
    axes = list(fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0])
    for ax in axes:
        ax.yaxis.set_label_coords(-_YLABEL_IN / (w - _LEFT_IN - _RIGHT_IN), 0.5)
        ax.grid(alpha=0.3)
    axes[-1].xaxis.set_label_coords(0.5, -_XLABEL_IN / panel_h)
    return axes


def _trace(ax: Any, t: np.ndarray, y: np.ndarray, color: str, lw: float, label: str | None = None) -> None:
    """A series in ``ax``: its line when it has at most two points per pixel column of the axes;
    otherwise the band between the smallest and the largest value of each column's samples
    (``envelope``), outlined at the line's width: the pixels a line of every sample covers, for
    a fraction of the work (Agg strokes a zig-zag of thousands of segments slowly and leaves
    faint gaps between the columns). NaN leaves a gap either way.

    t float64 (n,) s ascending, y float64 (n,).
    """
    bbox = ax.get_position()
    columns = int(bbox.width * ax.get_figure().get_size_inches()[0] * DPI)
    if len(t) <= 2 * columns:
        ax.plot(t, y, color=color, lw=lw, label=label)
        return
    et, ey = envelope(t, y, 2 * columns)
    pairs = ey.reshape(-1, 2)  # each bucket's two extremes, in time order
    ax.fill_between(et.reshape(-1, 2).mean(axis=1), pairs.min(axis=1), pairs.max(axis=1), facecolor=color,
                    edgecolor=color, lw=lw, label=label, zorder=2)  # a line's zorder: above the grid


def _title(ax: Any, text: str, fontsize: float = 9) -> None:
    ax.set_title(text, fontsize=fontsize, loc="left", y=1.0, pad=_TITLE_PAD_PT)  # y given: not auto-placed


def _write(fig: Any | None, path: Path) -> bool:
    if fig is None:
        return False
    _save(fig, path)
    return True


def knee_angle_plot(rep: Report) -> Any | None:
    """The knee-flexion figure (a matplotlib Figure, not drawn), or None without series."""
    ref = rep.data["session"].get("reference")
    panels = [(f"{ref} initial data", f"{ref}/initial")] + [(m, m) for m in METHODS] + [("truth", "truth")]
    panels = [(title, key) for title, key in panels if key in rep.series]
    if not panels:
        return None
    t0 = min(int(rep.series[k].t_ns[0]) for _, k in panels if len(rep.series[k].t_ns))
    fig = _figure(9, 1.9 * len(panels) + 0.6)
    axes = _panels(fig, len(panels), top_in=0.62, bottom_in=0.55, gap_in=0.42)
    for ax, (title, key) in zip(axes, panels, strict=True):
        s = rep.series[key]
        flexion = s.knee_flexion_left_deg if s.knee_flexion_left_deg is not None else 180.0 - s.knee_left_deg
        _trace(ax, _t(s.t_ns, t0), flexion, "C0", 0.9)
        per = _periodicity(rep, key)
        _title(ax, title + (f"  (periodicity {per:.2f})" if per is not None else ""))
        ax.set_ylabel("flexion (deg)")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Left knee flexion during walking (clinical: 0 deg = straight, flexion +; cf. paper Fig. 4)",
                 fontsize=10, y=1 - 0.12 / fig.get_size_inches()[1], va="top")
    return fig


def knee_angle_figure(rep: Report, path: Path) -> bool:
    return _write(knee_angle_plot(rep), path)


def _periodicity(rep: Report, key: str) -> float | None:
    if key == "truth":
        e = (rep.data.get("truth") or {}).get("series") or {}
    elif "/" in key:
        s, kind = key.split("/")
        e = rep.data["sensors"].get(s, {}).get(kind, {})
    else:
        e = rep.data["methods"].get(key, {})
    return ((e.get("gait") or {}).get("knee_periodicity") or {}).get("left")


def bone_spread_plot(rep: Report) -> Any | None:
    """The grouped bars of the Table I bones' spread per method, or None without them."""
    from matplotlib.collections import PolyCollection

    bones = rep.data["session"].get("table1_bones", [])
    methods = [m for m in METHODS if isinstance(rep.data["methods"].get(m, {}).get("bone_length_std_m"), dict)]
    if not bones or not methods:
        return None
    # 11 in: each bone's two-line label ("SpineShoulder-" / "ShoulderRight") clears its neighbours
    fig = _figure(11, 4.2)
    (ax,) = _panels(fig, 1, top_in=0.45, bottom_in=0.55, gap_in=0.0)
    width = 0.8 / len(methods)
    x = np.arange(len(bones))
    top = 0.0
    for i, m in enumerate(methods):
        d = rep.data["methods"][m]["bone_length_std_m"]
        v = np.array([d.get(b) if d.get(b) is not None else np.nan for b in bones], dtype=float) * 100
        # one collection of bars per method (ax.bar makes a patch of each, a tenth of the figure's cost)
        left = x + (i - len(methods) / 2) * width
        bars = [[(a, 0.0), (a + width, 0.0), (a + width, h), (a, h)] for a, h in zip(left, v, strict=True) if h > 0]
        ax.add_collection(PolyCollection(bars, facecolors=f"C{i}", edgecolors="none", label=m))
        top = max(top, float(np.nanmax(v, initial=0.0)))
    ax.set_xticks(x, [b.replace("-", "-\n") for b in bones], fontsize=7)
    ax.set_xlim(-0.5, len(bones) - 0.5)
    ax.set_ylim(0.0, 1.05 * top if top > 0 else 1.0)
    ax.set_ylabel("std of bone length (cm)")
    ax.grid(axis="x", visible=False)
    _title(ax, "Bone-length spread per method (Table I bones)", fontsize=10)
    # the legend above the axes, right (a fixed place: "best" tries every place against every bar)
    ax.legend(fontsize=8, ncol=len(methods), loc="lower right", bbox_to_anchor=(1.0, 1.0), frameon=False,
              borderaxespad=0.1, handlelength=1.2, columnspacing=1.2)
    return fig


def bone_spread_figure(rep: Report, path: Path) -> bool:
    return _write(bone_spread_plot(rep), path)


def weights_plot(rep: Report) -> Any | None:
    """The kinlog fusion's weights over time (mean over joints; left knee), or None without weights."""
    lines = weight_lines(rep.weights, rep.joint_set, rep.extra)
    if lines is None:
        return None
    t_ns, sensors, mean, knee = lines
    t = _t(t_ns, int(t_ns[0]))
    ncol = min(8, len(sensors))
    legend_rows = -(-len(sensors) // ncol)
    fig = _figure(9, 4.8 + 0.2 * legend_rows)
    axes = _panels(fig, 2, top_in=0.42 + 0.2 * legend_rows, bottom_in=0.55, gap_in=0.42)
    for i, s in enumerate(sensors):
        _trace(axes[0], t, mean[:, i], f"C{i}", 0.8, s)
        if knee is not None:
            _trace(axes[1], t, knee[:, i], f"C{i}", 0.8, s)
    _title(axes[0], "kinlog fusion: mean weight of each sensor over the joints it contributes")
    _title(axes[1], "weight of each sensor for the left knee")
    for ax in axes:
        ax.set_ylabel("weight")
    axes[1].set_xlabel("time (s)")
    # one legend for both panels (a sensor has the same colour in both), in a strip at the top
    w, h = fig.get_size_inches()
    legend = fig.legend(*axes[0].get_legend_handles_labels(), fontsize=8, ncol=ncol, loc="upper right",
                        bbox_to_anchor=(1 - _RIGHT_IN / w, 1 - 0.04 / h), frameon=False)
    for handle in legend.legend_handles:
        handle.set_linewidth(2.0)
    return fig


def weights_figure(rep: Report, path: Path) -> bool:
    return _write(weights_plot(rep), path)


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
