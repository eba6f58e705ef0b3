"""Simulator presets: rigs, gaits, bodies, one subject per seed, the limp."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from kinlog.adapters.simulate import RigConfig, SimConfig, SubjectConfig, simulate
from kinlog.adapters.simulate.body import J, knee_angle_deg, make_walker
from kinlog.adapters.simulate.config import RIG_PRESETS, RIG_REFERENCE, subject_preset
from kinlog.adapters.simulate.rig import facing_angle_deg
from kinlog.errors import ParameterError
from kinlog.io import read_raw


def test_rig_presets_have_their_shapes() -> None:
    fb, arc, far = RigConfig.preset("front-back"), RigConfig.preset("arc3"), RigConfig.preset("far4")
    assert [facing_angle_deg(p) for p in fb.sensors] == [0.0, 180.0]
    assert len(arc.sensors) == 3 and all(facing_angle_deg(p) >= 120 for p in arc.sensors)
    assert len(far.sensors) == 4 and all(p.distance_m == 3.5 for p in far.sensors)
    assert RigConfig.preset("paper") == RigConfig()
    for name in RIG_PRESETS:
        assert RIG_REFERENCE[name] in RigConfig.preset(name).names
    with pytest.raises(ParameterError, match="rig: unknown preset 'ring'"):
        RigConfig.preset("ring")


def test_rig_poses_do_not_depend_on_the_seed_and_subjects_do() -> None:
    a = simulate(SimConfig(duration_s=2, seed=1, rig=RigConfig.preset("arc3"), subject=SubjectConfig.drawn(1)))
    b = simulate(SimConfig(duration_s=2, seed=2, rig=RigConfig.preset("arc3"), subject=SubjectConfig.drawn(2)))
    for s in a.truth.poses:
        assert np.array_equal(a.truth.poses[s].matrix(), b.truth.poses[s].matrix())
    heights = [SubjectConfig.drawn(k).height_m for k in range(40)]
    assert min(heights) >= 1.55 and max(heights) <= 1.95 and np.std(heights) > 0.08
    assert SubjectConfig.drawn(7) == SubjectConfig.drawn(7)
    assert SubjectConfig.drawn(7, speed_mps=0.6).speed_mps == 0.6
    # the truth's body height follows the drawn subject (head above the belt)
    ha = np.nanmax(a.truth.world[:, J["Head"], 1])
    hb = np.nanmax(b.truth.world[:, J["Head"], 1])
    da, db = SubjectConfig.drawn(1).height_m, SubjectConfig.drawn(2).height_m
    assert (ha - hb) * (da - db) > 0 and abs((ha - hb) - 0.935 * (da - db)) < 0.03


def test_gait_and_body_presets() -> None:
    assert subject_preset("slow").speed_mps == 0.6 and subject_preset("fast").speed_mps == 1.8
    assert subject_preset("fast").cadence > subject_preset().cadence > subject_preset("slow").cadence
    assert subject_preset(body="short").height_m == 1.50 and subject_preset(body="tall").height_m == 1.95
    assert subject_preset("limp", "tall").limp == 1.0 and subject_preset("limp", "tall").height_m == 1.95
    assert subject_preset(body="short", height_m=1.6).height_m == 1.6  # an explicit value wins
    assert subject_preset("fast", "random", seed=3) == SubjectConfig.drawn(3, speed_mps=1.8)
    with pytest.raises(ParameterError, match="gait: unknown preset"):
        subject_preset("jog")
    with pytest.raises(ParameterError, match="body: unknown preset"):
        subject_preset(body="huge")
    with pytest.raises(ParameterError, match="subject.limp"):
        SubjectConfig(limp=1.5)


def _walk(limp: float) -> np.ndarray:
    sub = SubjectConfig(limp=limp, stride_cv=0.0, wander_m=0.0)
    w = make_walker(sub, np.random.default_rng(0), 10.0)
    return w.joints(np.arange(0, 10.0, 1 / 120))


def test_limp_zero_is_the_symmetric_gait_and_one_limps() -> None:
    base = make_walker(SubjectConfig(stride_cv=0.0, wander_m=0.0), np.random.default_rng(0), 10.0)
    assert np.array_equal(_walk(0.0), base.joints(np.arange(0, 10.0, 1 / 120)))
    x = _walk(1.0)
    flex_l = 180.0 - knee_angle_deg(x, "Left")
    flex_r = 180.0 - knee_angle_deg(x, "Right")
    # the right knee's curve is scaled by 0.6: its peak swing flexion ~ 0.6 x the left's (61 deg)
    assert 55 < flex_l.max() < 65 and abs(flex_r.max() / flex_l.max() - 0.6) < 0.05
    # heel strikes: the right foot's lowest points come 0.4 of a cycle after the left's, not 0.5
    stride = SubjectConfig().stride_time_s
    yl, yr = x[:, J["AnkleLeft"], 1], x[:, J["AnkleRight"], 1]
    sym = _walk(0.0)
    lag = []
    for y_a, y_b in ((yl, yr), (sym[:, J["AnkleLeft"], 1], sym[:, J["AnkleRight"], 1])):
        c = [np.corrcoef(y_a[:-k], y_b[k:])[0, 1] for k in range(1, int(stride * 120))]
        lag.append((1 + int(np.argmax(c))) / 120 / stride)
    assert abs(lag[1] - 0.5) < 0.03 and abs(lag[0] - 0.4) < 0.06


@pytest.mark.slow
def test_cli_presets(tmp_path) -> None:
    out = tmp_path / "s" / "raw.mcap"
    res = subprocess.run([sys.executable, "-m", "kinlog.cli", "simulate", "-o", str(out), "--seconds", "2",
                          "--rig", "front-back", "--gait", "limp", "--body", "random", "--seed", "5"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert list(read_raw(out)) == ["kinect1", "kinect2"]
    bad = subprocess.run([sys.executable, "-m", "kinlog.cli", "simulate", "-o", str(tmp_path / "b.mcap"),
                          "--rig", "ring"], capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.startswith("error: --rig: unknown preset")
    assert not (tmp_path / "b.mcap").exists()
