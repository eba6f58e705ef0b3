"""The two-others rule of the cross-view pass (kinlog.stages.clean.two_others): a 3-sensor rig
of toy sensors with known transforms and clocks, and the rule's pure helpers on hand-made arrays."""

from __future__ import annotations

import numpy as np

from kinlog.joints import KINECT_V2 as JS
from kinlog.stages.clean import CleanResult, CrossViewParams, cross_view_pass
from kinlog.stages.clean.two_others import Rule, bone_error, decide, session_bone_lengths, window_share
from kinlog.types import TrackingState
from tests.stages.clean.test_crossview import _displace, _flags, _toy

K = JS.index("KneeLeft")


def _set_state(res: dict[str, CleanResult], s: str, joint: int, frames: slice, state: int) -> None:
    sk = res[s].skeletons
    st = sk.state.copy()
    st[frames, joint] = state
    res[s] = CleanResult(skeletons=sk.with_(state=st), unusable=res[s].unusable, summary=res[s].summary)


def test_pair_rejects_the_odd_sensor_and_majority_keeps_the_others() -> None:
    """kinlog2's left knee 40 cm off in frames 100-140: kinect1 and kinect3 agree (pair), so
    kinect2 is rejected there and nowhere else; judging kinect1 or kinect3, the others split
    and the judged one agrees with the good other (majority): kept."""
    res, cals, _ = _toy(3)
    _displace(res, "kinect2", "KneeLeft", slice(100, 140), np.array([0.0, 0.0, -0.40]))
    out, info = cross_view_pass(res, cals, CrossViewParams())
    f = _flags(out)
    assert f["kinect2"][:, K].sum() == 40 and f["kinect2"][100:140, K].all()
    assert not f["kinect1"].any() and not f["kinect3"].any()
    assert (info["kinect2"].rule[100:140, K] == Rule.PAIR).all()
    # the second round leaves kinect2's calls out: kinect1's knee has one other there (not judged)
    assert (info["kinect1"].rule[100:140, K] == Rule.NONE).all()
    _, info1 = cross_view_pass(res, cals, CrossViewParams(rounds=1))
    assert (info1["kinect1"].rule[100:140, K] == Rule.MAJORITY).all()
    rules = out["kinect2"].summary["cross_view"]["rules"]
    assert rules["pair"]["calls"] == 40 and rules["majority"]["calls"] == 0
    assert sum(v["decided"] for v in rules.values()) == int((info["kinect2"].rule > 0).sum())


def test_all_three_disagree_the_agreed_track_decides() -> None:
    """kinect2 and kinect3 wrong in different directions in frames 100-106: no two of the three
    agree there, and the agreed track of frames 99 and 107 (all agree) puts kinect1 right:
    kinect1 kept, kinect2 and kinect3 rejected, all by continuity."""
    res, cals, _ = _toy(3)
    _displace(res, "kinect2", "KneeLeft", slice(100, 107), np.array([0.30, 0.0, 0.0]))
    _displace(res, "kinect3", "KneeLeft", slice(100, 107), np.array([0.0, 0.0, -0.30]))
    out, _ = cross_view_pass(res, cals, CrossViewParams())
    f = _flags(out)
    assert not f["kinect1"].any()
    for s in ("kinect2", "kinect3"):
        assert f[s][:, K].sum() == 7 and f[s][100:107, K].all(), s
    # the rules of the first round (the second leaves both calls out: one other each; the
    # calls stand). kinect1's frame times fall between the others' (0.37 frame apart): the
    # frames at the episode's edges interpolate across it, so count the clear inside
    _, info = cross_view_pass(res, cals, CrossViewParams(rounds=1))
    assert (info["kinect1"].rule[101:106, K] == Rule.CONTINUITY).all()


def test_long_split_the_tracking_state_and_bones_decide() -> None:
    """Frames 100-200 (longer than the window: no agreed track inside): kinect2 30 cm off and
    TRACKED, kinect3 30 cm off the other way and INFERRED, kinect1 right and TRACKED. kinect3
    loses on its state, kinect2 on its bones (kinect1's knee fits the session's thigh and
    shank lengths), kinect1 is kept by its bones."""
    res, cals, _ = _toy(3)
    frames = slice(100, 200)
    _displace(res, "kinect2", "KneeLeft", frames, np.array([0.30, 0.0, 0.0]))
    _displace(res, "kinect3", "KneeLeft", frames, np.array([0.0, 0.0, -0.30]))
    _set_state(res, "kinect3", K, frames, TrackingState.INFERRED)
    out, _ = cross_view_pass(res, cals, CrossViewParams())
    f = _flags(out)
    assert not f["kinect1"].any()
    inner = slice(120, 180)  # beyond the window of the episode's edges
    assert f["kinect2"][frames, K].all() and f["kinect3"][frames, K].all()
    _, info = cross_view_pass(res, cals, CrossViewParams(rounds=1))  # the first round's rules
    assert (info["kinect3"].rule[inner, K] == Rule.STATE).all()
    assert (info["kinect2"].rule[inner, K] == Rule.BONES).all()
    # kinect1 is kept by its bones, or where noise leaves the 2 cm margin unmet, by its window share
    r1 = info["kinect1"].rule[inner, K]
    assert np.isin(r1, [Rule.BONES, Rule.WINDOW]).all() and (r1 == Rule.BONES).mean() > 0.9


def test_two_others_off_keeps_the_old_rule_and_five_sensors_are_unchanged() -> None:
    res, cals, _ = _toy(3)
    _displace(res, "kinect2", "KneeLeft", slice(100, 140), np.array([0.0, 0.0, -0.40]))
    out, _ = cross_view_pass(res, cals, CrossViewParams(two_others="off"))
    assert not any(v.any() for v in _flags(out).values())
    res5, cals5, _ = _toy(5)
    _displace(res5, "kinect2", "KneeLeft", slice(100, 140), np.array([0.0, 0.0, -0.40]))
    a, ia = cross_view_pass(res5, cals5, CrossViewParams())
    b, ib = cross_view_pass(res5, cals5, CrossViewParams(two_others="off"))
    for s in a:
        np.testing.assert_array_equal(_flags(a)[s], _flags(b)[s])
        np.testing.assert_array_equal(ia[s].deviation_m, ib[s].deviation_m)
        assert set(np.unique(ia[s].rule)) <= {Rule.NONE, Rule.CONSENSUS}


def test_session_bone_lengths_and_bone_error() -> None:
    bones = np.array([[0, 1], [1, 2]])
    p = np.zeros((4, 3, 3))
    p[:, 1, 0] = 0.4  # bone 0-1: 0.4 m
    p[:, 2, 0] = 0.4 + np.array([0.3, 0.3, 0.3, 0.9])  # bone 1-2: 0.3 m, one frame 0.9 m
    ok = np.ones((4, 3), bool)
    lengths = session_bone_lengths([p, p[:2]], [ok, ok[:2]], bones)
    np.testing.assert_allclose(lengths, [0.4, 0.3])  # medians over 6 frames of both sensors
    cand = p.copy()
    cand[:, 1, 0] = 0.45  # the middle joint 5 cm along the chain: bone 0-1 +5 cm, 1-2 -5 cm (frames 0-2)
    err = bone_error(cand, p, bones, lengths)
    np.testing.assert_allclose(err[:3, 1], [0.05, 0.05, 0.05])  # |0.45 - 0.4|, |0.25 - 0.3| averaged
    np.testing.assert_allclose(err[3, 1], (0.05 + 0.55) / 2)
    np.testing.assert_allclose(err[:3, 0], [0.0, 0.0, 0.0])  # the end joint against the true middle one


def test_window_share_counts_agreeing_compared_frames() -> None:
    agree = np.array([1, 1, 0, 0, 1, 0], bool)[:, None]
    compared = np.array([1, 1, 1, 1, 1, 0], bool)[:, None]
    sh = window_share(agree, compared, 1)[:, 0]
    # frame 0: frames 0-1 -> 2/2; frame 2: 1-3 -> 1/3; frame 5: 4-5 -> 1/1 (5 not compared)
    np.testing.assert_allclose(sh, [1.0, 2 / 3, 1 / 3, 1 / 3, 1 / 2, 1.0])


def test_decide_by_hand() -> None:
    """One joint, four frames: pair, majority, state (o INFERRED) and undecided."""
    p = CrossViewParams()
    z = np.zeros((4, 1, 3))
    o, a, b = z.copy(), z.copy(), z.copy()
    a[:, 0, 0] = [0.02, 0.0, 0.5, 0.5]
    b[:, 0, 0] = [0.04, 0.5, -0.5, -0.5]
    o[:, 0, 0] = [0.5, 0.05, 0.0, 0.0]
    o_inf = np.array([[False], [False], [True], [False]])
    f = np.zeros((4, 1), bool)
    nan = np.full((4, 1), np.nan)
    anchor, rule, fit = decide(o, o_inf, a, b, f, f, np.ones((4, 1)), np.array([[3.0]] * 4), np.ones((4, 1), bool),
                               z, f, (nan, nan, nan), (nan, nan, nan), p)
    assert list(rule[:, 0]) == [Rule.PAIR, Rule.MAJORITY, Rule.STATE, Rule.UNDECIDED]
    np.testing.assert_allclose(anchor[0, 0], [0.035, 0, 0])  # weights 1 and 3
    np.testing.assert_allclose(anchor[1, 0], a[1, 0])
    np.testing.assert_allclose(anchor[2, 0], a[2, 0])  # both others TRACKED, unknown bones: a
    np.testing.assert_allclose(anchor[3, 0], o[3, 0])  # kept
    assert fit[0, 0] and not fit[1:].any()  # bones unknown: the pair's INFERRED threshold is not lowered
