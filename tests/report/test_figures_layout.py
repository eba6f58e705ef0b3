"""The report figures' fixed layout: every drawn text inside the canvas and clear of every other
(tight_layout no longer places them), on ordinary values and on the widest tick labels."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from PIL import Image

from kinlog.joints import PAPER_TABLE1_BONES
from kinlog.report.build import METHODS, Report, SeriesData
from kinlog.report.figures import DPI, bone_spread_plot, knee_angle_figure, knee_angle_plot, weights_plot


def _report(n: int, knee_amp: float, bone_cm: float, n_sensors: int) -> Report:
    """A report of ``n`` frames at 30 Hz: knee flexion swinging +- knee_amp deg, bone spreads up
    to bone_cm cm, weights of ``n_sensors`` sensors."""
    rng = np.random.default_rng(5)
    t_ns = np.arange(n, dtype=np.int64) * 33_333_333 + 1_700_000_000_000_000_000
    wave = knee_amp * np.sin(np.arange(n) / 30.0 * 2 * np.pi / 1.1)

    def series(name: str) -> SeriesData:
        flex = wave + rng.normal(0, 1, n)
        return SeriesData(name, t_ns, 180.0 - flex, 180.0 - flex, np.full(n, 0.1), {}, flex, flex)

    keys = ["kinect1/initial", *METHODS, "truth"]
    sensors = tuple(f"kinect{i + 1}" for i in range(n_sensors))
    w = rng.uniform(0, 1, (n, n_sensors))
    per = {"gait": {"knee_periodicity": {"left": 0.91}}}
    data = {
        "session": {"reference": "kinect1", "table1_bones": list(PAPER_TABLE1_BONES), "sensors": list(sensors)},
        "methods": {m: {"bone_length_std_m": {b: bone_cm / 100 * (i + 1) / len(PAPER_TABLE1_BONES)
                                              for i, b in enumerate(PAPER_TABLE1_BONES)}, **per} for m in METHODS},
        "sensors": {"kinect1": {"initial": per}}, "truth": {"series": per},
    }
    return Report(data=data, series={k: series(k) for k in keys},
                  extra={"weight_lines": (t_ns, sensors, w / w.sum(axis=1, keepdims=True), w)})


def _drawn_texts(fig):
    """(text, window extent) of every visible, non-empty text the drawn figure shows."""
    renderer = fig.canvas.get_renderer()
    texts = list(fig.texts) + [t for leg in fig.legends for t in leg.get_texts()]
    for ax in fig.axes:
        texts += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label]
        if ax.get_legend() is not None:
            texts += ax.get_legend().get_texts()
        for axis, (lo, hi) in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            ticks = axis.get_major_ticks(len(axis.get_majorticklocs()))
            texts += [t.label1 for t in ticks if lo - 1e-9 <= t.get_loc() <= hi + 1e-9]
    return [(t.get_text(), t.get_window_extent(renderer)) for t in texts if t.get_visible() and t.get_text()]


CASES = {
    "ordinary": _report(1500, 30.0, 19.0, 5),  # a 50 s session as the simulator gives it
    "widest": _report(1500, 170.0, 150.0, 11),  # "-150" deg, "140" cm, 11 sensors: two legend rows
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("plot", [knee_angle_plot, bone_spread_plot, weights_plot])
def test_texts_inside_the_canvas_and_apart(plot, case):
    fig = plot(CASES[case])
    fig.canvas.draw()
    width, height = fig.canvas.get_width_height()
    texts = _drawn_texts(fig)
    assert len(texts) > 10
    for text, bb in texts:
        assert bb.x0 >= 0 and bb.y0 >= 0 and bb.x1 <= width and bb.y1 <= height, (text, bb)
    for (ta, a), (tb, b) in itertools.combinations(texts, 2):
        overlap_x = min(a.x1, b.x1) - max(a.x0, b.x0)
        overlap_y = min(a.y1, b.y1) - max(a.y0, b.y0)
        assert overlap_x <= 0.5 or overlap_y <= 0.5, (ta, tb)  # half a pixel of anti-aliasing


def test_knee_png_is_rgb_of_the_figure_size(tmp_path):
    rep = CASES["ordinary"]
    assert knee_angle_figure(rep, tmp_path / "knee.png")
    with Image.open(tmp_path / "knee.png") as im:
        assert im.mode == "RGB"
        # 6 panels of 1.9 in plus 0.6 in, 9 in wide, at DPI
        assert im.size == (9 * DPI, round((1.9 * 6 + 0.6) * DPI))
        px = np.asarray(im)
    assert 0.5 < (px == 255).all(axis=2).mean() < 1.0  # a white page with lines on it


def test_no_data_no_figure():
    empty = Report(data={"session": {}, "methods": {}, "sensors": {}})
    assert knee_angle_plot(empty) is None and bone_spread_plot(empty) is None and weights_plot(empty) is None
