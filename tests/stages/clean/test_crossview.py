"""The cross-view pass (kinlog.stages.clean.crossview): toy cases with known transforms and
clocks, a mirrored sensor, too few sensors, and simulated sessions against the truth labels."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from kinlog.errors import ParameterError
from kinlog.joints import KINECT_V2 as JS
from kinlog.stages.clean import (
    CleanParams,
    CleanResult,
    CrossViewParams,
    clean_session,
    cross_view_pass,
)
from kinlog.stages.clean.crossview import label_index
from kinlog.types import Calibration, Reason, RigidTransform, Skeletons, TrackingState
from tests.stages.clean.clean_toy import walker

RATE = 30.0
N = 300
T0 = 1_000_000_000


def _rot_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _toy(n_sensors: int, *, mirrored: tuple[int, ...] = (), noise: float = 0.01, seed: int = 0,
         ) -> tuple[dict[str, CleanResult], dict[str, Calibration], np.ndarray]:
    """Sensors seeing one walker (reference frame = kinect1's), each with its own rigid pose,
    host-clock offset (not a whole number of frames: the others are interpolated) and noise.

    A sensor in ``mirrored`` reports the body with left/right labels exchanged (as a Kinect
    behind the subject does) and its calibration says so. Returns (first-pass results as the
    per-sensor cleaner would give them, calibrations, the truth in the reference frame at the
    reference's frame times (n, 25, 3))."""
    rng = np.random.default_rng(seed)
    truth_fn = walker(N + 40, noise=0.0, seed=seed)  # reference frame, 1/30 s apart
    t_true = np.arange(N + 40) / RATE
    results: dict[str, CleanResult] = {}
    cals: dict[str, Calibration] = {}
    for i in range(n_sensors):
        s = f"kinect{i + 1}"
        tf = RigidTransform.identity() if i == 0 else RigidTransform(_rot_y(35.0 * i), np.array([0.3 * i, 0.05, 0.2]))
        offset_ns = 0 if i == 0 else int(11e6 * i + 3e6)  # host = reference + offset
        # frame k of sensor s is taken at reference time (k + 0.37 i) / RATE
        t_ref = (np.arange(N) + 0.37 * i) / RATE + 0.5
        world = np.stack([np.stack([np.interp(t_ref, t_true, truth_fn[:, j, c]) for c in range(3)], axis=1)
                          for j in range(len(JS))], axis=1)
        pos = tf.inverse().apply(world) + rng.normal(0, noise, size=world.shape)
        if i in mirrored:
            pos = pos[:, JS.mirror]  # clean label j holds the body's mirror[j]
        host = (T0 + np.rint(t_ref * 1e9) + offset_ns).astype(np.int64)
        sk = Skeletons.from_positions(s, host, pos, s, JS)
        results[s] = CleanResult(skeletons=sk, unusable=np.zeros(len(JS), dtype=bool), summary={"joints": {}})
        cals[s] = Calibration(sensor=s, reference="kinect1", transform=tf, rms_residual_m=np.zeros(len(JS)),
                              method="toy", clock_offset_ns=offset_ns, clock_drift=0.0, mirrored=i in mirrored,
                              extra={"clock_t0_ns": float(host[0])})
    ref_truth = np.stack([np.stack([np.interp(np.arange(N) / RATE + 0.5, t_true, truth_fn[:, j, c]) for c in range(3)],
                                   axis=1) for j in range(len(JS))], axis=1)
    return results, cals, ref_truth


def _displace(res: dict[str, CleanResult], s: str, joint: str, frames: slice, by: np.ndarray) -> None:
    sk = res[s].skeletons
    pos = sk.positions.copy()
    pos[frames, JS.index(joint)] += by
    res[s] = CleanResult(skeletons=sk.with_(positions=pos), unusable=res[s].unusable, summary=res[s].summary)


def _flags(out: dict[str, CleanResult]) -> dict[str, np.ndarray]:
    return {s: r.skeletons.reason == Reason.CROSS_VIEW for s, r in out.items()}


@pytest.mark.parametrize(("n_sensors", "min_others"), [(3, 2), (4, 3), (5, 3), (5, 2)])
def test_displaced_joint_flagged_there_and_nowhere_else(n_sensors: int, min_others: int) -> None:
    res, cals, _ = _toy(n_sensors)
    _displace(res, "kinect2", "KneeLeft", slice(100, 140), np.array([0.0, 0.0, -0.20]))
    out, info = cross_view_pass(res, cals, CrossViewParams(min_others=min_others))
    f = _flags(out)
    expect = np.zeros((N, len(JS)), dtype=bool)
    expect[100:140, JS.index("KneeLeft")] = True
    np.testing.assert_array_equal(f["kinect2"], expect)
    for s in out:
        if s != "kinect2":
            assert not f[s].any(), s
    sk = out["kinect2"].skeletons
    assert not sk.valid[expect].any() and np.isnan(sk.positions[expect]).all()
    assert sk.valid[~expect].all()
    # the deviation there is the displacement (noise 1 cm), elsewhere the noise
    e = info["kinect2"].deviation_m[:, JS.index("KneeLeft")]
    assert np.allclose(e[100:140], 0.20, atol=0.05)
    assert np.nanmax(np.delete(info["kinect2"].deviation_m, np.s_[100:140], axis=0)) < 0.08
    assert out["kinect2"].summary["joints"]["KneeLeft"]["cross_view"] == 40
    assert out["kinect2"].summary["cross_view"]["calls"] == 40


def test_mirrored_sensor_labels_are_handled() -> None:
    res, cals, _ = _toy(4, mirrored=(2,))
    # kinect3 reports mirrored labels: its clean label ElbowLeft is the body's right elbow
    _displace(res, "kinect3", "ElbowLeft", slice(50, 80), np.array([0.0, 0.20, 0.0]))
    out, _ = cross_view_pass(res, cals, CrossViewParams())
    f = _flags(out)
    expect = np.zeros((N, len(JS)), dtype=bool)
    expect[50:80, JS.index("ElbowLeft")] = True
    np.testing.assert_array_equal(f["kinect3"], expect)
    assert not any(f[s].any() for s in ("kinect1", "kinect2", "kinect4"))
    # without the mirror flag every lateral joint of kinect3 disagrees with the others
    wrong = dict(cals)
    c = cals["kinect3"]
    wrong["kinect3"] = Calibration(c.sensor, c.reference, c.transform, c.rms_residual_m, c.method, c.clock_offset_ns,
                                   c.clock_drift, mirrored=False, extra=c.extra)
    out_w, _ = cross_view_pass(res, wrong, CrossViewParams())
    assert _flags(out_w)["kinect3"][:, JS.index("HandLeft")].mean() > 0.9


def test_inferred_samples_have_the_lower_threshold() -> None:
    res, cals, _ = _toy(4, noise=0.002)
    _displace(res, "kinect4", "WristRight", slice(0, 100), np.array([0.13, 0.0, 0.0]))  # 13 cm: between 11.5 and 15
    sk = res["kinect4"].skeletons
    st = sk.state.copy()
    st[50:100, JS.index("WristRight")] = TrackingState.INFERRED
    res["kinect4"] = CleanResult(skeletons=sk.with_(state=st), unusable=res["kinect4"].unusable, summary={})
    out, _ = cross_view_pass(res, cals, CrossViewParams())
    f = _flags(out)["kinect4"][:, JS.index("WristRight")]
    assert not f[:50].any() and f[50:100].all() and not f[100:].any()


def test_only_accepted_samples_are_judged_and_unusable_joints_left_alone() -> None:
    res, cals, _ = _toy(4)
    _displace(res, "kinect2", "AnkleRight", slice(0, N), np.array([0.0, 0.0, 0.3]))
    _displace(res, "kinect2", "KneeRight", slice(200, 240), np.array([0.0, 0.0, 0.3]))
    r = res["kinect2"]
    unusable = r.unusable.copy()
    unusable[JS.index("AnkleRight")] = True
    reason = r.skeletons.reason.copy()
    reason[200:220, JS.index("KneeRight")] = Reason.SIGMA3
    valid = reason == Reason.OK
    res["kinect2"] = CleanResult(skeletons=r.skeletons.with_(reason=reason, valid=valid), unusable=unusable, summary={})
    out, _ = cross_view_pass(res, cals, CrossViewParams())
    sk = out["kinect2"].skeletons
    knee = sk.reason[:, JS.index("KneeRight")]
    assert (knee[200:220] == Reason.SIGMA3).all() and (knee[220:240] == Reason.CROSS_VIEW).all()
    assert not (sk.reason[:, JS.index("AnkleRight")] == Reason.CROSS_VIEW).any()


def test_label_index_composes_mirror_and_leg_swap() -> None:
    swaps = np.array([False, True])
    idx = label_index(2, JS.mirror, JS.leg_mirror, True, swaps)
    np.testing.assert_array_equal(idx[0], JS.mirror)
    # aligned joint KneeLeft in a swapped frame of a mirrored sensor: mirror, then leg swap
    k = JS.index("KneeLeft")
    assert idx[1, k] == JS.mirror[JS.leg_mirror[k]] == JS.index("KneeLeft")
    assert idx[1, JS.index("HandLeft")] == JS.index("HandRight")


@pytest.mark.parametrize(("n_sensors", "min_others", "two_others"), [(2, 2, "small_rigs"), (2, 3, "evidence"),
                                                                    (3, 3, "off")])
def test_too_few_sensors_warn_and_flag_nothing(n_sensors: int, min_others: int, two_others: str,
                                               caplog: pytest.LogCaptureFixture) -> None:
    res, cals, _ = _toy(3)
    if n_sensors == 2:
        res.pop("kinect3")
        cals.pop("kinect3")
    _displace(res, "kinect2", "KneeLeft", slice(100, 140), np.array([0.0, 0.0, -0.5]))
    with caplog.at_level(logging.WARNING):
        out, _ = cross_view_pass(res, cals, CrossViewParams(min_others=min_others, two_others=two_others))
    assert not any(_flags(out)[s].any() for s in out)
    need = min_others if two_others == "off" else 2
    assert f"consensus needs {need} others" in caplog.text
    assert any("nothing flagged" in w for w in out["kinect2"].summary["warnings"])


def test_two_agreeing_others_are_no_consensus() -> None:
    """Five sensors, kinect2's left knee 20 cm off in frames 100-140; in frames 120-140
    kinect3 and kinect4 lost that knee, so only kinect1 and kinect5 remain as others there.
    Default (min_others = 3): judged and rejected in 100-120 only, kept (not compared) in
    120-140; with min_others = 2 the two others suffice and all 40 frames are rejected."""
    res, cals, _ = _toy(5)
    k = JS.index("KneeLeft")
    _displace(res, "kinect2", "KneeLeft", slice(100, 140), np.array([0.0, 0.0, -0.20]))
    for s in ("kinect3", "kinect4"):
        sk = res[s].skeletons
        valid, pos = sk.valid.copy(), sk.positions.copy()
        valid[118:142, k] = False  # a margin: the others are interpolated at kinect2's times
        pos[118:142, k] = np.nan
        res[s] = CleanResult(skeletons=sk.with_(valid=valid, positions=pos), unusable=res[s].unusable, summary={})
    f3 = _flags(cross_view_pass(res, cals, CrossViewParams())[0])["kinect2"][:, k]
    f2 = _flags(cross_view_pass(res, cals, CrossViewParams(min_others=2))[0])["kinect2"][:, k]
    assert f3[100:117].all() and not f3[121:140].any() and not f3[:100].any() and not f3[140:].any()
    np.testing.assert_array_equal(np.flatnonzero(f2), np.arange(100, 140))


def test_weighted_consensus_standard_error_by_hand() -> None:
    """Three others at one frame and joint, per-sensor deviation scales 2, 2 and 4 cm (median
    3-D distances): weights 1/s^2 = 2500, 2500, 625 (sum 5625); the consensus is the weighted
    mean and its per-axis SE is sqrt(1/5625) / 1.5381722 (the median of |N(0, I_3)|) = 8.668 mm."""
    from kinlog.stages.clean.crossview import _weighted_others

    x = np.array([[0.00, 0.0, 0.0], [0.02, 0.0, 0.0], [0.04, 0.0, 0.0]])[:, None, None, :]  # (m, 1, 1, 3)
    ok = np.ones((3, 1, 1), dtype=bool)
    cons, var = _weighted_others(x, ok, np.array([[0.02], [0.02], [0.04]]), CrossViewParams())
    assert cons[0, 0, 0] == pytest.approx((2500 * 0.0 + 2500 * 0.02 + 625 * 0.04) / 5625)
    assert np.sqrt(var[0, 0]) == pytest.approx(np.sqrt(1 / 5625) / 1.5381722, rel=1e-6)
    assert np.sqrt(var[0, 0]) == pytest.approx(0.008668, abs=1e-6)


def test_threshold_plus_standard_errors_keeps_what_the_consensus_cannot_resolve() -> None:
    """``se_k`` (off by default): the criterion is 10 cm (both states) and each sample's
    threshold grows by se_k = 3 standard errors of its consensus, calibration error
    se_cal_m = 1 cm included: 0.10 + 3 sqrt(se^2 + 0.01^2) >= 13 cm. An 11.5 cm displacement
    (beyond 10 cm, within the consensus' uncertainty) is kept, a 16 cm one rejected; with
    se_k = 0 both are rejected."""
    res, cals, _ = _toy(5, noise=0.002)
    _displace(res, "kinect2", "WristRight", slice(50, 100), np.array([0.115, 0.0, 0.0]))
    _displace(res, "kinect2", "KneeLeft", slice(150, 200), np.array([0.0, 0.0, 0.16]))
    p = CrossViewParams(max_dev_m=0.10, max_dev_inferred_m=0.10, se_k=3.0, se_cal_m=0.01)
    out, info = cross_view_pass(res, cals, p)
    f = _flags(out)["kinect2"]
    w, kn = JS.index("WristRight"), JS.index("KneeLeft")
    assert not f[:, w].any()
    np.testing.assert_array_equal(np.flatnonzero(f[:, kn]), np.arange(150, 200))
    assert f.sum() == 50 and not any(_flags(out)[s].any() for s in out if s != "kinect2")
    # the rule as documented, sample by sample: e > t + se_k * sqrt(se^2 + se_cal^2)
    i = info["kinect2"]
    thr = 0.10 + 3.0 * np.sqrt(i.se_m ** 2 + 0.01 ** 2)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(i.flagged, i.deviation_m > thr)
    assert np.nanmin(thr) > 0.13 and np.isfinite(i.se_m[50:100, w]).all()
    f0 = _flags(cross_view_pass(res, cals, CrossViewParams(max_dev_m=0.10, max_dev_inferred_m=0.10))[0])["kinect2"]
    assert f0[50:100, w].all() and f0[150:200, kn].all()


def test_bad_calibrations_and_parameters() -> None:
    res, cals, _ = _toy(3)
    with pytest.raises(ParameterError, match="no calibration for kinect3"):
        cross_view_pass(res, {k: v for k, v in cals.items() if k != "kinect3"}, CrossViewParams())
    c = cals["kinect2"]
    other = dict(cals)
    other["kinect2"] = Calibration(c.sensor, "kinect9", c.transform, c.rms_residual_m, c.method)
    with pytest.raises(ParameterError, match="different references"):
        cross_view_pass(res, other, CrossViewParams())
    with pytest.raises(ParameterError, match="min_others"):
        CrossViewParams(min_others=1)
    with pytest.raises(ParameterError, match="consensus"):
        CrossViewParams(consensus="mean")
    with pytest.raises(ParameterError, match="se_k"):
        CrossViewParams(se_k=-1.0)
    assert CrossViewParams().min_others == 3 and CrossViewParams().se_k == 0.0
    assert CleanParams.paper().cross_view.enabled is False


# --- simulated sessions ---------------------------------------------------------------------

@pytest.fixture
def sim_mod():
    """The simulator."""
    import kinlog.adapters.simulate

    return kinlog.adapters.simulate


def _headline(sim: object, results: dict) -> tuple[float, float]:
    from kinlog.metrics.truth import (
        OutlierScore,
        headline_outlier_score,
        reasons_in_raw_labels,
    )

    h = OutlierScore(0, 0, 0, 0)
    for s, r in results.items():
        rep = np.isfinite(r.raw_positions).all(axis=2) & ~r.unusable[None]
        h = h + headline_outlier_score(reasons_in_raw_labels(r.skeletons), sim.truth.faults[s], rep)
    return h.precision, h.recall


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3, 41])
def test_cross_view_pass_on_simulated_sessions(seed: int, sim_mod) -> None:
    """Measured on these 20 s sessions when written (headline scoring, usable joints): first pass
    P 0.905-0.930 / R 0.832-0.856, with the cross-view pass P 0.888-0.919 / R 0.898-0.919
    (docs/clean.md has the 30 s figures); the bars are those minus a margin."""
    from kinlog.stages.align import AlignParams, align_session

    sim = sim_mod.simulate(sim_mod.SimConfig(duration_s=20.0, seed=seed))
    first = clean_session(sim.raws, CleanParams())
    al = align_session({s: r.skeletons for s, r in first.items()}, AlignParams())
    out, _ = cross_view_pass(first, al.calibrations, CleanParams().cross_view)
    p0, r0 = _headline(sim, first)
    p1, r1 = _headline(sim, out)
    assert r1 >= 0.88 and r1 > r0 + 0.04, (r0, r1)
    assert p1 >= 0.87 and p1 > p0 - 0.03, (p0, p1)


@pytest.mark.slow
def test_run_clean_with_cross_view_records_the_aligned_input(tmp_path, sim_mod) -> None:
    from kinlog.errors import InputError
    from kinlog.io import Recording, read_skeletons
    from kinlog.tasks.align import run_align
    from kinlog.tasks.clean import run_clean
    from kinlog.tasks.simulate import run_simulate

    raw = tmp_path / "raw.mcap"
    run_simulate(sim_mod.SimConfig(duration_s=12.0, seed=5), raw)
    run_clean(raw, tmp_path / "clean.pass1.mcap")
    run_align(tmp_path / "clean.pass1.mcap", tmp_path / "aligned.pass1.mcap")
    summ = run_clean(raw, tmp_path / "clean.mcap", cross_view_path=tmp_path / "aligned.pass1.mcap")
    rec = Recording(tmp_path / "clean.mcap")
    assert [i["name"] for i in rec.provenance.inputs] == ["raw.mcap", "aligned.pass1.mcap"]
    sk = read_skeletons(rec, "clean")
    n_cv = sum(int((v.reason == Reason.CROSS_VIEW).sum()) for v in sk.values())
    assert n_cv == summ["cross_view"]["calls"] > 0
    one = read_skeletons(tmp_path / "clean.pass1.mcap", "clean")
    for s, v in sk.items():  # the first pass' decisions are kept; CROSS_VIEW only adds rejections
        keep = v.reason != Reason.CROSS_VIEW
        np.testing.assert_array_equal(v.reason[keep], one[s].reason[keep])
        assert (one[s].reason[~keep] == Reason.OK).all()
    # an aligned file of another session, a file that is not an aligned one, the paper's params
    other = tmp_path / "o"
    other.mkdir()
    run_simulate(sim_mod.SimConfig(duration_s=8.0, seed=6), other / "raw.mcap")
    with pytest.raises(InputError, match="not the session being cleaned"):
        run_clean(other / "raw.mcap", other / "clean.mcap", cross_view_path=tmp_path / "aligned.pass1.mcap")
    with pytest.raises(InputError, match="not an aligned.mcap"):
        run_clean(raw, tmp_path / "x.mcap", cross_view_path=tmp_path / "clean.pass1.mcap")
    with pytest.raises(ParameterError, match="cross_view.enabled is false"):
        run_clean(raw, tmp_path / "x.mcap", CleanParams.paper(), cross_view_path=tmp_path / "aligned.pass1.mcap")


@pytest.mark.slow
def test_cli_cross_view_option(tmp_path, sim_mod) -> None:
    from typer.testing import CliRunner

    import kinlog.cli.clean as cli
    from kinlog.tasks.align import run_align
    from kinlog.tasks.clean import run_clean
    from kinlog.tasks.simulate import run_simulate
    from tests.conftest import command_app

    raw = tmp_path / "raw.mcap"
    run_simulate(sim_mod.SimConfig(duration_s=10.0, seed=7), raw)
    run_clean(raw, tmp_path / "clean.pass1.mcap")
    run_align(tmp_path / "clean.pass1.mcap", tmp_path / "aligned.pass1.mcap")
    app = command_app(cli)
    res = CliRunner().invoke(app, ["clean", str(raw), "-o", str(tmp_path / "clean.mcap"), "--cross-view",
                                   str(tmp_path / "aligned.pass1.mcap")], env={"COLUMNS": "240"})
    assert res.exit_code == 0, res.output
    assert "cross_view" in res.output
    bad = CliRunner().invoke(app, ["clean", str(raw), "-o", str(tmp_path / "x.mcap"), "--preset", "paper",
                                   "--cross-view", str(tmp_path / "aligned.pass1.mcap")])
    assert bad.exit_code != 0 and "cross_view.enabled is false" in str(bad.exception)
