"""align's ``reference = "auto"``: the rule on hand-built sessions (counts worked out here), and
on the paper's simulated rig, where it must pick the paper's Kinect-3."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.errors import EmptyInputError, ParameterError
from kinlog.stages.align import AlignParams, align_session
from kinlog.stages.align.reference import choose_reference
from kinlog.types import Skeletons, TrackingState

T, INFERRED = TrackingState.TRACKED, TrackingState.INFERRED
PERIOD = 33_333_333


def sk(name: str, n: int, *, start: int = 0, seen: slice = slice(None), inferred: int = 0) -> Skeletons:
    """n frames from frame ``start``; joints ``seen`` valid (all TRACKED but the first
    ``inferred`` of them, INFERRED), the others missing."""
    pos = np.full((n, 25, 3), np.nan)
    pos[:, seen] = 1.0
    st = np.zeros((n, 25), np.uint8)
    st[:, seen] = T
    idx = np.arange(25)[seen][:inferred]
    st[:, idx] = INFERRED
    return Skeletons.from_positions(name, (start + np.arange(n)) * PERIOD, pos, name, state=st)


def test_most_tracked_joint_frames_wins() -> None:
    # a: 100 frames x 25 TRACKED = 2500; b: 100 x (25 - 5 inferred) = 2000; c: 100 x 22 = 2200
    ch = choose_reference({"a": sk("a", 100, inferred=0), "b": sk("b", 100, inferred=5),
                           "c": sk("c", 100, seen=slice(0, 22))})
    assert ch.name == "a" and ch.tracked == {"a": 2500, "b": 2000, "c": 2200}
    assert ch.candidates == ("a", "b", "c") and ch.overlaps["b"] == {"time": 2, "space": 2}
    assert ch.rule == ("auto: most TRACKED joint-frames (2500) of the 3 sensors overlapping every other "
                       "in time and space")


def test_ties_go_to_the_first_name() -> None:
    assert choose_reference({"zed": sk("zed", 50), "alpha": sk("alpha", 50)}).name == "alpha"


def test_a_sensor_that_misses_most_of_the_session_is_not_the_reference() -> None:
    # late: 400 x 25 = 10000 TRACKED, but it spans frames 250-649 and the others 0-299: an
    # overlap of 49 periods of the shorter span's 299, 0.16 < 0.5. a and b overlap one other
    # each (each other), late none: a (7500) beats b (300 x 24 = 7200).
    clean = {"a": sk("a", 300), "b": sk("b", 300, inferred=1), "late": sk("late", 400, start=250)}
    ch = choose_reference(clean)
    assert ch.overlaps["late"]["time"] == 0 and ch.overlaps["a"]["time"] == 1
    assert ch.candidates == ("a", "b") and ch.name == "a" and ch.tracked["late"] == 10000
    assert "overlapping the most others (in time 1 of 2, in space 2 of 2)" in ch.rule


def test_a_sensor_sharing_too_few_joints_with_another_is_not_the_reference() -> None:
    # low sees joints 0-15 (1600 TRACKED joint-frames, the most), high 13-24: they share 13-15,
    # 3 < 4, so neither can anchor the other; mid (8-19) shares 8 with low and 7 with high.
    clean = {"low": sk("low", 100, seen=slice(0, 16)), "high": sk("high", 100, seen=slice(13, 25)),
             "mid": sk("mid", 100, seen=slice(8, 20))}
    ch = choose_reference(clean)
    assert ch.tracked == {"low": 1600, "high": 1200, "mid": 1200}
    assert ch.overlaps["low"]["space"] == 1 and ch.overlaps["mid"]["space"] == 2 and ch.name == "mid"


def test_clocks_apart_leave_every_sensor_a_candidate() -> None:
    # device clocks minutes apart: no span overlaps another, so time decides nothing
    clean = {"a": sk("a", 100, inferred=3), "b": sk("b", 100, start=10_000), "c": sk("c", 100, start=20_000)}
    ch = choose_reference(clean)
    assert ch.candidates == ("a", "b", "c") and ch.name == "b" and "in time 0 of 2, in space 2 of 2" in ch.rule


def test_no_tracked_joint_anywhere_is_a_clear_error() -> None:
    empty = {s: sk(s, 10, seen=slice(0, 0)) for s in ("a", "b")}
    with pytest.raises(EmptyInputError, match=r"no sensor has a valid TRACKED joint \(a, b\).*--reference"):
        choose_reference(empty)


def test_given_reference_not_in_the_session_says_what_to_do() -> None:
    clean = {"a": sk("a", 10), "b": sk("b", 10)}
    with pytest.raises(ParameterError, match=r"'kinect3' is not in the session \(sensors: a, b\); give one of them "
                                             r"with --reference NAME, or --reference auto"):
        align_session(clean, AlignParams(reference="kinect3"))


def test_auto_picks_kinect3_on_the_papers_rig() -> None:
    """The paper's reference is Kinect-3, behind the subject: it sees both sides of the body.
    Measured over seeds 0-5 (20 s): kinect3 every time, 3-7 % more TRACKED joint-frames than
    the runner-up, with kinlog's cleaning and with the paper's."""
    from kinlog.adapters.simulate import SimConfig, simulate
    from kinlog.stages.clean import CleanParams, clean_session

    res = simulate(SimConfig(duration_s=10.0, seed=21))
    for params in (CleanParams(), CleanParams.paper()):
        out = clean_session(res.raws, params)
        assert choose_reference({s: r.skeletons for s, r in out.items()}).name == "kinect3"
