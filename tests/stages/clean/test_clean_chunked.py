"""The chunked clean's pieces (kinlog.stages.clean.chunked) against the whole-session computation.

Analytic: a session's Table I rule from per-chunk counts equals ``unusable_joints`` over the
whole reason array; a session cut into cores and joined again is the session; a window whose
data is the whole session cleans to exactly the whole-session result.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinlog.joints import KINECT_V2 as JS
from kinlog.stages.chunks import plan_chunks
from kinlog.stages.clean import CleanParams, clean_session
from kinlog.stages.clean.chunked import Tally, concat, core_of, window_params, with_unusable
from kinlog.stages.clean.rules import unusable_joints
from kinlog.types import Reason
from tests.stages.clean.clean_toy import as_raw, walker


def _result(n: int = 300, seed: int = 0):
    pos = walker(n, seed=seed)
    pos[np.random.default_rng(seed).random(pos.shape[:2]) < 0.02] += 0.5
    return clean_session({"k": as_raw("k", pos)}, window_params(CleanParams()))["k"]


def test_tally_of_cores_gives_the_whole_sessions_table_i_rule() -> None:
    rng = np.random.default_rng(4)
    n, nj = 900, len(JS)
    reason = np.zeros((n, nj), dtype=np.uint8)
    # joint j rejected in a fraction j/50 of its frames (crossing 1/3 at j = 17), some missing
    for j in range(nj):
        reason[rng.random(n) < j / 50, j] = Reason.SIGMA3
    reason[rng.random((n, nj)) < 0.1] = Reason.MISSING
    reason[:, 3] = Reason.MISSING  # never reported
    reason[:5, 4] = Reason.OK      # 5 reported samples: < min_points
    reason[5:, 4] = Reason.MISSING
    base = _result(n)
    sk = base.skeletons.with_(reason=reason, valid=reason == Reason.OK)
    res = dataclasses.replace(base, skeletons=sk)
    params = CleanParams()
    tally = Tally.empty("k", tuple(JS.joints))
    for sl in (slice(0, 250), slice(250, 251), slice(251, 700), slice(700, n)):
        tally.add(core_of(res, sl), res)
    want = unusable_joints(reason, reason != Reason.MISSING, params.unusable_fraction,
                           max(params.min_points, params.kmeans.k))
    np.testing.assert_array_equal(tally.unusable(params), want)
    assert want[3] and want[4] and want[20] and not want[10]  # the hand-made cases
    assert tally.frames == n
    counts = tally.joint_counts()
    assert counts[JS.joints[10]]["rejected"] == int((reason[:, 10] == Reason.SIGMA3).sum())
    assert counts[JS.joints[10]]["reported"] == int((reason[:, 10] != Reason.MISSING).sum())


def test_cores_joined_are_the_session() -> None:
    res = _result(400)
    t = res.skeletons.t_ns
    chunks = plan_chunks(int(t[0]), int(t[-1]), 3.0)
    assert len(chunks) >= 3
    cores = [core_of(res, c.core_slice(t)) for c in chunks]
    assert sum(c.skeletons.n_frames for c in cores) == len(t)
    back = concat(cores, int(t[0]), int(t[-1]) + 1)
    for f in ("t_ns", "positions", "valid", "reason", "state", "correction", "body_id"):
        np.testing.assert_array_equal(getattr(back.skeletons, f), getattr(res.skeletons, f))
    np.testing.assert_array_equal(back.input_positions, res.input_positions)
    mid = concat(cores, int(t[100]), int(t[200]))
    np.testing.assert_array_equal(mid.skeletons.t_ns, t[100:200])


def test_with_unusable_matches_clean_session() -> None:
    pos = walker(300, seed=2)
    pos[np.random.default_rng(2).random(300) < 0.5, 7] += 0.8  # joint 7 wrong in half the frames
    raw = as_raw("k", pos)
    whole = clean_session({"k": raw}, CleanParams())["k"]
    assert whole.unusable[7]
    part = clean_session({"k": raw}, window_params(CleanParams()))["k"]
    assert not part.unusable.any()
    again = with_unusable(part, whole.unusable)
    for f in ("valid", "reason"):
        np.testing.assert_array_equal(getattr(again.skeletons, f), getattr(whole.skeletons, f))
    np.testing.assert_allclose(again.skeletons.positions, whole.skeletons.positions, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("cut", [0, 137])
def test_core_of_cuts_every_per_frame_array(cut: int) -> None:
    res = _result(300)
    sl = slice(cut, cut + 50)
    c = core_of(res, sl)
    assert c.skeletons.n_frames == 50
    np.testing.assert_array_equal(c.skeletons.reason, res.skeletons.reason[sl])
    np.testing.assert_array_equal(c.raw_positions, res.raw_positions[sl])
    assert c.clusters is not None and res.clusters is not None
    np.testing.assert_array_equal(c.clusters.labels, res.clusters.labels[sl])
    np.testing.assert_array_equal(c.clusters.centres, res.clusters.centres)
