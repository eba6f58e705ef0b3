"""clean_session on a toy walker: output contract, spikes, leg swaps, subject, bad input."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from kinlog.errors import ParameterError
from kinlog.joints import KINECT_V2
from kinlog.stages.clean import CleanParams, clean_sensor, clean_session
from kinlog.stages.clean.params import params_from_dict
from kinlog.types import Correction, RawBodies, Reason, TrackingState
from tests.stages.clean.clean_toy import as_raw, walker

JS = KINECT_V2


def _spiky(seed: int, n: int = 600, rate: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    truth = walker(n, seed=seed, noise=0.008)
    pos = truth.copy()
    sp = rng.random(pos.shape[:2]) < rate
    v = rng.normal(size=(int(sp.sum()), 3))
    pos[sp] += v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0.15, 0.5, size=(int(sp.sum()), 1))
    return truth, pos, sp


def test_output_contract() -> None:
    _, pos, _ = _spiky(0)
    pos[10:20] = np.nan  # body lost for 10 frames
    raw = as_raw("kinect2", pos)
    res = clean_sensor(raw)
    sk = res.skeletons
    assert sk.n_frames == raw.n_frames
    np.testing.assert_array_equal(sk.t_ns, raw.t_ns)
    assert sk.frame == "kinect2" and sk.sensor == "kinect2"
    assert np.isnan(sk.positions[~sk.valid]).all()
    assert np.isfinite(sk.positions[sk.valid]).all()
    assert ((sk.reason == Reason.OK) == sk.valid).all()
    assert (sk.reason[10:20] == Reason.MISSING).all()
    assert (sk.body_id[10:20] == 0).all() and (np.delete(sk.body_id, np.arange(10, 20)) == 7).all()
    assert res.unusable.shape == (25,) and not res.unusable.any()
    # accepted values are the raw values, untouched
    np.testing.assert_array_equal(sk.positions[sk.valid], pos[sk.valid])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_default_finds_spikes(seed: int) -> None:
    truth, pos, sp = _spiky(seed)
    res = clean_sensor(as_raw("kinect1", pos))
    rej = ~res.skeletons.valid
    gross = np.linalg.norm(pos - truth, axis=2) > 0.10
    recall = (rej & gross).sum() / gross.sum()
    false_rate = (rej & ~gross).sum() / (~gross).sum()
    assert recall >= 0.95
    # what remains is mostly the Pauta rule cutting the tail of clean clusters (~0.4 %)
    assert false_rate <= 0.01


def test_paper_rules_reject_far_spikes_only_via_clusters() -> None:
    truth, pos, sp = _spiky(4)
    res = clean_sensor(as_raw("kinect1", pos), CleanParams.paper())
    reasons = set(np.unique(res.skeletons.reason).tolist())
    assert reasons <= {Reason.OK, Reason.REGION, Reason.SMALL_CLUSTER, Reason.SIGMA3}
    gross = np.linalg.norm(pos - truth, axis=2) > 0.25
    assert (~res.skeletons.valid[gross]).mean() >= 0.8


def test_passthrough_rejects_nothing() -> None:
    _, pos, _ = _spiky(5)
    pos[3, 4] = np.nan
    res = clean_sensor(as_raw("kinect1", pos), CleanParams.passthrough())
    r = res.skeletons.reason
    assert r[3, 4] == Reason.MISSING
    assert (np.delete(r.ravel(), 3 * 25 + 4) == Reason.OK).all()


@pytest.mark.parametrize("yaw", [0.0, 60.0, 90.0, -90.0])
def test_leg_swap_is_relabelled(yaw: float) -> None:
    truth = walker(300, seed=7, yaw_deg=yaw, noise=0.008)
    pos = truth.copy()
    swap = np.zeros(300, dtype=bool)
    swap[50:70] = True
    swap[200:230] = True
    pos[swap] = pos[swap][:, JS.leg_mirror]
    res = clean_sensor(as_raw("kinect1", pos))
    sk = res.skeletons
    flagged = (sk.correction & Correction.LEG_SWAP) != 0
    assert (flagged == swap).mean() >= 0.97
    ok = sk.valid
    err = np.linalg.norm(np.where(ok[:, :, None], sk.positions, truth) - truth, axis=2)
    assert err[swap][ok[swap]].max() < 0.05  # back on the right legs


def test_whole_body_mirror_is_left_alone() -> None:
    truth = walker(300, seed=8, yaw_deg=180.0, noise=0.008)
    mirrored = truth[:, JS.mirror]  # a sensor behind the subject: every label swapped
    res = clean_sensor(as_raw("kinect3", mirrored))
    assert not ((res.skeletons.correction & Correction.LEG_SWAP) != 0).any()
    assert res.skeletons.valid.mean() > 0.97


def test_subject_is_the_treadmill_walker() -> None:
    truth = walker(300, seed=9)
    other = np.full_like(truth, np.nan)
    # a passer-by crossing the view 1.2 m behind the subject for 100 frames
    walk = walker(100, seed=10) + np.array([0.0, 0.0, 1.2])
    walk[:, :, 0] += np.linspace(-2.0, 2.0, 100)[:, None]
    other[100:200] = walk
    raw = as_raw("kinect1", truth, extra=other)
    res = clean_sensor(raw)
    assert res.summary["subject"]["chosen_id"] == 7
    assert "inside the walking region" in res.summary["subject"]["why"]
    assert (res.skeletons.body_id == 7).all()


def test_subject_followed_across_an_id_change() -> None:
    truth = walker(200, seed=11)
    raw = as_raw("kinect1", truth)
    ids = raw.body_id.copy()
    ids[120:, 0] = 99  # the Kinect re-acquired the body with a new id
    raw = RawBodies(raw.sensor, raw.t_ns, raw.device_t_ns, raw.body_count, ids, raw.positions, raw.state)
    res = clean_sensor(raw)
    assert res.summary["subject"]["chosen_id"] == 7
    assert (res.skeletons.body_id[120:] == 99).all()
    assert res.skeletons.valid[120:].mean() > 0.95


def test_bad_input_never_crashes(caplog: pytest.LogCaptureFixture) -> None:
    truth = walker(120, seed=12)
    never = truth.copy()
    never[:, JS.index("HandTipLeft")] = np.nan  # never tracked
    few = truth.copy()
    few[3:, JS.index("ThumbLeft")] = np.nan  # 3 points: fewer than K = 4
    outside = truth.copy()
    outside[:, JS.index("Head")] += np.array([0.0, 3.0, 0.0])  # always 3 m too high
    empty = as_raw("kinect5", truth[:0])
    nobody = as_raw("kinect4", np.full_like(truth, np.nan))
    raws = {"kinect1": as_raw("kinect1", never), "kinect2": as_raw("kinect2", few),
            "kinect3": as_raw("kinect3", outside), "kinect4": nobody, "kinect5": empty}
    with caplog.at_level(logging.WARNING):
        out = clean_session(raws)
    assert out["kinect1"].unusable[JS.index("HandTipLeft")]
    assert out["kinect2"].unusable[JS.index("ThumbLeft")]
    assert out["kinect3"].unusable[JS.index("Head")]
    assert out["kinect4"].unusable.all() and out["kinect5"].unusable.all()
    assert out["kinect5"].skeletons.n_frames == 0
    assert not out["kinect4"].skeletons.valid.any()
    for s in ("kinect1", "kinect2", "kinect3"):
        un = out[s].unusable
        assert un.sum() == 1
        sk = out[s].skeletons
        assert (sk.reason[:, un] == Reason.UNUSABLE_JOINT).all() and np.isnan(sk.positions[:, un]).all()
    text = caplog.text
    assert "kinect1" in text and "HandTipLeft" in text and "kinect4" in text and "kinect5" in text


def test_tracking_state_rules() -> None:
    truth = walker(200, seed=13)
    state = np.full((200, 25), TrackingState.TRACKED, dtype=np.uint8)
    pos = truth.copy()
    j = JS.index("KneeRight")
    state[50:60, j] = TrackingState.INFERRED  # inferred but on its trajectory: kept
    state[100:110, j] = TrackingState.INFERRED
    pos[100:110, j] += np.array([0.0, 0.0, 0.10]) * (1 + (np.arange(10) % 2))[:, None]  # jittering guess
    state[150, j] = TrackingState.NOT_TRACKED
    sk = clean_sensor(as_raw("kinect1", pos, state=state)).skeletons
    assert sk.valid[50:60, j].all()
    assert sk.reason[150, j] == Reason.TRACKING_STATE
    ev = params_from_dict({"tracking": {"inferred": "evidence"}})
    sk = clean_sensor(as_raw("kinect1", pos, state=state), ev).skeletons
    assert sk.valid[50:60, j].all()
    assert (sk.reason[100:110, j] != Reason.OK).sum() >= 5
    rj = params_from_dict({"tracking": {"inferred": "reject"}})
    sk = clean_sensor(as_raw("kinect1", pos, state=state), rj).skeletons
    assert (sk.reason[50:60, j] == Reason.TRACKING_STATE).all()
    # the paper ignores the tracking state
    sk = clean_sensor(as_raw("kinect1", pos, state=state), CleanParams.paper()).skeletons
    assert sk.valid[150, j]


def test_params_from_dict() -> None:
    p = params_from_dict({"kmeans": {"k": 5, "k_mode": "silhouette"}, "velocity": {"enabled": False}})
    assert p.kmeans.k == 5 and p.kmeans.k_mode == "silhouette" and not p.velocity.enabled
    assert p.tracking == CleanParams().tracking
    assert params_from_dict({"preset": "paper"}) == CleanParams.paper()
    assert params_from_dict({"preset": "passthrough"}) == CleanParams.passthrough()
    p = params_from_dict({"region": {"boxes": {"Head": [-1, 1, 0, 1, 1, 3]}}})
    assert p.region.boxes["Head"] == (-1, 1, 0, 1, 1, 3)
    with pytest.raises(ParameterError, match="kmeans.kk"):
        params_from_dict({"kmeans": {"kk": 3}})
    with pytest.raises(ParameterError, match="clean.bogus"):
        params_from_dict({"bogus": 1})
    with pytest.raises(ParameterError, match="kmeans.k"):
        params_from_dict({"kmeans": {"k": 0}})
    with pytest.raises(ParameterError, match="tracking.inferred"):
        params_from_dict({"tracking": {"inferred": "maybe"}})
    with pytest.raises(ParameterError, match="velocity.enabled"):
        params_from_dict({"velocity": {"enabled": "yes"}})


def test_explicit_boxes_replace_derived_region() -> None:
    truth = walker(100, seed=14)
    box = {"*": (-5.0, 5.0, -5.0, 5.0, 0.0, 2.6)}  # cuts the far half of the body off (z > 2.6 m)
    p = params_from_dict({"region": {"boxes": box}, "kmeans": {"enabled": False}, "unusable": False})
    sk = clean_sensor(as_raw("kinect1", truth), p).skeletons
    far = truth[:, :, 2] > 2.6
    assert (sk.reason[far] == Reason.REGION).all()
    assert (sk.reason[~far] == Reason.OK).mean() > 0.99


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 60), bodies=st.integers(1, 3),
       preset=st.sampled_from(["default", "paper", "passthrough"]))
def test_contract_holds_on_random_input(seed: int, n: int, bodies: int, preset: str) -> None:
    from tests.conftest import make_raw

    raw = make_raw("kinect1", n, np.random.default_rng(seed), bodies=bodies, nan_share=0.2)
    res = clean_sensor(raw, params_from_dict({"preset": preset}))
    sk = res.skeletons
    assert sk.n_frames == raw.n_frames
    np.testing.assert_array_equal(sk.t_ns, raw.t_ns)
    assert ((sk.reason == Reason.OK) == sk.valid).all()
    assert np.isnan(sk.positions[~sk.valid]).all() and np.isfinite(sk.positions[sk.valid]).all()
    # every accepted value is one the sensor reported for that frame (never made up)
    for f, j in zip(*np.nonzero(sk.valid), strict=True):
        assert np.isclose(raw.positions[f, :, :, :], sk.positions[f, j]).all(axis=-1).any()
