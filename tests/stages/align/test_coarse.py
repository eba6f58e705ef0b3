"""Align: the coarse clock search over the whole overlap (clocks any distance apart), its
joint choice over all sensor pairs, the prior on small offsets, and the errors where the data
cannot decide. Synthetic sessions from the walker of ``test_align`` (seeded)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.errors import ParameterError, StageError
from kinlog.joints import KINECT_V2
from kinlog.stages.align import AlignParams, align_session, params_from_dict
from kinlog.stages.align.calibfile import parse_calibration
from kinlog.stages.align.timesync import _trajectory_curve, coarse_lag, coarse_lags, estimate_clock
from kinlog.types import Skeletons
from tests.stages.align.test_align import RIG, rel_truth, rot_err_deg, session, true_offset_ns

SHIFT_S = {"kinect1": 137.25, "kinect2": -41.6, "kinect3": 0.0, "kinect4": 305.9, "kinect5": -388.05}

# the hand-built sessions score against kinect3-relative truth: pin the reference (auto has its own tests)
KINECT3 = AlignParams(reference="kinect3")


def test_trajectory_curve_is_one_for_a_rotated_copy_at_its_lag() -> None:
    rng = np.random.default_rng(4)
    n, k = 400, 37
    path = np.cumsum(rng.normal(size=(n + k, 2, 3)), axis=0) * 0.01  # a random (aperiodic) walk
    r = Rotation.from_euler("xyz", [20, -75, 140], degrees=True).as_matrix()
    a = path[k:] - path[k:].mean(axis=0)
    b = path @ r.T + np.array([1.0, -2.0, 3.0])  # b's sample i + k is a's sample i, rotated and moved
    b = b - b.mean(axis=0)
    ma, mb = np.ones((n, 2)), np.ones((n + k, 2))
    lags, score, count = _trajectory_curve((a, ma), (b, mb))
    assert lags[np.nanargmax(score)] == k
    assert abs(score[lags == k][0] - 1.0) < 1e-9
    assert count[lags == k][0] == n
    assert np.nanmax(score[np.abs(lags - k) > 5]) < 0.999


def _shifted(sk: dict[str, Skeletons], shift_s: dict[str, float]) -> dict[str, Skeletons]:
    return {s: x.with_(t_ns=x.t_ns + int(round(shift_s[s] * 1e9))) for s, x in sk.items()}


def test_a_clock_minutes_away_is_found_and_refined() -> None:
    sk, truth = session(5, duration=30.0)
    ref, sen = sk["kinect3"], sk["kinect1"]
    moved = sen.with_(t_ns=sen.t_ns + 137_250_000_000)
    true_ns = true_offset_ns(truth, sen, "kinect1") + 137_250_000_000
    c = coarse_lag(ref, moved, AlignParams().timesync)
    assert abs(c.lag_s * 1e9 - true_ns) < 20e6  # within the fine window, a frame or so
    assert c.margin > 0.005 and c.score > 0.5
    fit = estimate_clock(ref, moved, AlignParams().timesync)
    assert abs(fit.offset_ns - true_ns) < 2e6


@pytest.mark.slow
def test_align_session_with_every_clock_minutes_apart_equals_the_synchronised_one() -> None:
    sk, truth = session(6, duration=30.0)
    near = align_session(sk, KINECT3)
    far = align_session(_shifted(sk, SHIFT_S), KINECT3)
    for s, cal in far.calibrations.items():
        if s == "kinect3":
            continue
        true_ns = true_offset_ns(truth, sk[s], s) + (SHIFT_S[s] - SHIFT_S["kinect3"]) * 1e9
        assert abs(cal.clock_offset_ns - true_ns) < 3e6, s
        assert abs(cal.clock_offset_ns - near.calibrations[s].clock_offset_ns - SHIFT_S[s] * 1e9) < 1e5, s
        assert rot_err_deg(cal.transform, rel_truth(truth, s)) < 1.0, s


def test_recordings_without_overlap_cannot_decide() -> None:
    """A sensor whose recording is shorter than the overlap the search needs: no offset can
    be told, and the error says so and what to do instead."""
    sk, _ = session(7, duration=20.0)
    s1 = sk["kinect1"]
    k = 90  # 3 s of frames
    sk["kinect1"] = s1.with_(t_ns=s1.t_ns[:k] + 200 * 10**9, positions=s1.positions[:k], valid=s1.valid[:k],
                             reason=s1.reason[:k], state=s1.state[:k], correction=s1.correction[:k],
                             body_id=s1.body_id[:k])
    with pytest.raises(StageError, match=r"kinect1: .*overlap for 5.0 s.*cannot decide.*calibration.*sync event"):
        align_session(sk, KINECT3)


def test_two_different_walks_do_not_pass_silently() -> None:
    """Two sensors that saw two different walks (two simulated subjects, no faults): 20 s of
    treadmill gait can match at some lag by chance (the gait is alike, the wander is all
    that differs), but then the transform cannot be fitted: the session stops, naming the
    sensor, rather than fusing two different people."""
    from kinlog.adapters.simulate import FaultConfig, SimConfig, simulate

    def sensor(seed: int, s: str) -> Skeletons:
        raw = simulate(SimConfig(duration_s=20.0, seed=seed, faults=FaultConfig.none())).raws[s]
        return Skeletons.from_positions(s, raw.t_ns, raw.positions[:, 0], s, raw.joint_set)

    with pytest.raises(StageError, match="kinect1"):
        align_session({"kinect3": sensor(1, "kinect3"), "kinect1": sensor(2, "kinect1")}, KINECT3)


def test_standing_still_cannot_decide_and_says_what_to_do() -> None:
    still, _ = session(8, duration=12.0, still=True)
    with pytest.raises(StageError, match=r"kinect\d: cannot estimate its clock offset.*sync event"):
        align_session(still, KINECT3)


def _periodic(n_s: float, offset_s: float, rng: np.random.Generator) -> dict[str, Skeletons]:
    """Two sensors of a strictly periodic motion (1.1 s, no wander): every stride alias fits
    as well as the truth. The second sensor's clock is ``offset_s`` ahead."""
    amp = rng.normal(0.0, 0.05, size=(25, 3, 2))
    base = rng.normal(0.0, 0.3, size=(25, 3)) + np.array([0.0, 0.0, 2.5])

    def pos(t: np.ndarray) -> np.ndarray:
        w = 2 * np.pi * t / 1.1
        return base + amp[..., 0] * np.sin(w)[:, None, None] + amp[..., 1] * np.sin(2 * w + 1.0)[:, None, None]

    out = {}
    r = Rotation.from_euler("y", 70, degrees=True).as_matrix()
    for s, off, rot in (("kinect3", 0.0, np.eye(3)), ("kinect1", offset_s, r)):
        t = np.arange(0.0, n_s, 1 / 30)
        p = pos(t) @ rot.T + rng.normal(0.0, 0.003, size=(t.size, 25, 3))
        t_ns = np.round((t + off) * 1e9).astype(np.int64) + 10**12
        out[s] = Skeletons.from_positions(s, t_ns, p, s, KINECT_V2)
    return out


def test_the_prior_on_small_offsets_breaks_a_tie_and_only_a_tie() -> None:
    sk = _periodic(20.0, 0.04, np.random.default_rng(2))
    p = AlignParams().timesync
    got = coarse_lags(sk, "kinect3", p)["kinect1"]
    assert not isinstance(got, StageError)
    assert got.prior and abs(got.lag_s - 0.04) < 0.02
    # without the prior the aliases one stride apart are a tie the data cannot decide
    tie = coarse_lags(sk, "kinect3", dataclasses.replace(p, prior_window_s=0.0))["kinect1"]
    assert isinstance(tie, StageError) and "cannot decide" in str(tie)
    # clocks far apart: no candidate near 0, so no prior, the same tie
    far = {"kinect3": sk["kinect3"], "kinect1": sk["kinect1"].with_(t_ns=sk["kinect1"].t_ns + 250 * 10**9)}
    assert isinstance(coarse_lags(far, "kinect3", p)["kinect1"], StageError)


def test_max_offset_auto_or_a_number() -> None:
    assert AlignParams().timesync.max_offset_s == "auto"
    assert AlignParams().timesync.half_window_s == AlignParams().timesync.fine_window_s
    p = params_from_dict({"timesync": {"max_offset_s": 0.5}}).timesync
    assert p.max_offset_s == 0.5 and p.half_window_s == 0.5
    for bad in ("wide", -1.0, 20.0, True):
        with pytest.raises(ParameterError, match="max_offset_s"):
            params_from_dict({"timesync": {"max_offset_s": bad}})
    # a numeric window is the fine search alone, around search_center_s: a clock minutes
    # away is not found there
    sk, _ = session(5, duration=20.0)
    moved = sk["kinect1"].with_(t_ns=sk["kinect1"].t_ns + 137_250_000_000)
    with pytest.raises(StageError, match="kinect1"):
        estimate_clock(sk["kinect3"], moved, p)


def test_a_calibration_file_clock_is_taken_instead_of_searched() -> None:
    sk, truth = session(9, duration=20.0)
    given = int(true_offset_ns(truth, sk["kinect2"], "kinect2")) + 3_000_000  # ns, 3 ms off the data's
    doc = {"reference": "kinect3", "sensors": {
        s: {"camera_to_reference": rel_truth(truth, s).matrix().tolist(),
            **({"clock_offset_ns": given} if s == "kinect2" else {})} for s, *_ in RIG}}
    cals = parse_calibration(doc, "rig.json")
    assert cals["kinect2"].clock_offset_ns == given and cals["kinect2"].extra["clock_given"] == 1.0
    assert "clock_given" not in cals["kinect1"].extra
    res = align_session(sk, KINECT3, calibrations=cals)
    assert res.calibrations["kinect2"].clock_offset_ns == given
    assert res.clocks["kinect2"].method == "calibration" and res.clocks["kinect1"].method == "xcorr"
    with pytest.raises(Exception, match="clock_drift"):
        parse_calibration({"reference": "kinect3", "sensors": {"kinect2": {
            "camera_to_reference": np.eye(4).tolist(), "clock_offset_ns": 1, "clock_drift": "x"}}}, "rig.json")


def test_a_trunk_without_motion_falls_back_to_the_prior_window_only_near_zero() -> None:
    """A trunk that does not move carries no timing (an idealised walker): with recordings
    that began together the fine search alone within +-prior_window_s finds the clock (what
    the fixed window did); with clocks minutes apart the data cannot decide."""
    sk, truth = session(10, duration=20.0)
    rng = np.random.default_rng(1)
    frozen = {}
    for s, x in sk.items():
        p = x.positions.copy()
        for j in (KINECT_V2.index("SpineBase"), KINECT_V2.index("SpineMid")):
            p[:, j] = np.nanmean(p[:, j], axis=0) + rng.normal(0.0, 0.002, p[:, j].shape)
        frozen[s] = x.with_(positions=p)
    res = align_session(frozen, KINECT3)
    for s, cal in res.calibrations.items():
        if s != "kinect3":
            assert abs(cal.clock_offset_ns - true_offset_ns(truth, sk[s], s)) < 3e6, s
    with pytest.raises(StageError, match="cannot decide"):
        align_session(_shifted(frozen, SHIFT_S), KINECT3)
