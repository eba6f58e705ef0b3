"""Pooled rig calibration (kinlog.stages.align.pool) on synthetic sessions of one rig."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.errors import ParameterError, StageError
from kinlog.stages.align import RigidParams
from kinlog.stages.align.pool import PoolParams, pool_rig, session_pairs
from kinlog.stages.align.rigid import fit_rigid
from tests.stages.align.pool_toy import BUMP, REF, TRUE, toy_session

RP = RigidParams()


def _sessions(n: int, seed0: int = 0, moved_from: int | None = None, moved_only: int | None = None,
              sensor: str = "kinect2") -> dict:
    out = {}
    for i in range(n):
        bump = (moved_from is not None and i >= moved_from) or (moved_only is not None and i == moved_only)
        al, used = toy_session(seed0 + i, moved={sensor: BUMP} if bump else None)
        out[f"s{i + 1:02d}"] = session_pairs(al, used, REF, RP)
    return out


def _rot_err(a, b) -> float:
    return float(np.degrees(Rotation.from_matrix(a.rotation @ b.rotation.T).magnitude()))


def test_session_pairs_undo_the_session_transform() -> None:
    al, used = toy_session(3, n=300)
    pairs = session_pairs(al, used, REF, RP)
    assert set(pairs) == set(TRUE)
    p = pairs["kinect1"]
    # src back in the sensor's own frame: the TRUE transform maps it onto the reference's view
    # within bias + noise: per coordinate sqrt(2 (8^2 + 10^2)) mm, 3.13 cm RMS in 3-D; the
    # session's stand-in fit is off by ~1 cm and 0.2 deg on top of that
    d = np.linalg.norm(TRUE["kinect1"].apply(p.src) - p.dst, axis=1)
    assert p.src.shape == p.dst.shape == (300 * 25, 3) and p.n_frames == 300
    assert 0.028 < np.sqrt(np.mean(d ** 2)) < 0.035


@pytest.mark.slow
def test_pool_beats_sessions_and_its_errors_shrink() -> None:
    sessions = _sessions(8)
    pool = pool_rig(sessions, REF)
    assert pool.findings == ()
    for s, tf in TRUE.items():
        fit = pool.sensors[s].fit
        own = [fit_rigid(p.src, p.dst, RP, joint=p.joint) for p in (sessions[n][s] for n in sessions)]
        own_err = np.median([_rot_err(f.transform, tf) for f in own])
        err = _rot_err(fit.transform, tf)
        assert err < own_err
        # honest standard errors: within 3 sigma of the truth, ~1/sqrt(8) of a session's
        assert err < 3 * fit.posterior_rotation_std_deg
        ratio = fit.posterior_rotation_std_deg / np.median([f.posterior_rotation_std_deg for f in own])
        assert 0.25 < ratio < 0.5
        assert np.linalg.norm(fit.transform.translation - tf.translation) < 3 * fit.position_std_m
        assert all(not c.disagrees for c in pool.sensors[s].checks)


@pytest.mark.slow
def test_a_sensor_moved_between_two_sessions_is_named() -> None:
    # kinect2 turned 2 deg and shifted 5 cm from the 6th of 8 sessions on
    sessions = _sessions(8, seed0=20, moved_from=5)
    pool = pool_rig(sessions, REF)
    p2 = pool.sensors["kinect2"]
    assert p2.excluded == ("s06", "s07", "s08")
    assert p2.finding.startswith("kinect2 moved between sessions s05 and s06")
    assert pool.sensors["kinect1"].excluded == () and pool.sensors["kinect1"].finding == ""
    assert _rot_err(p2.fit.transform, TRUE["kinect2"]) < 3 * p2.fit.posterior_rotation_std_deg
    assert len(pool.findings) == 1
    # the checks of the moved sessions see the bump: ~2 deg, several cm at the subject
    moved = [c for c in p2.checks if c.session in p2.excluded]
    assert all(1.5 < c.rotation_deg < 2.5 and c.disagrees for c in moved)


@pytest.mark.slow
def test_a_move_before_the_last_sessions_keeps_the_later_pose_when_they_are_most() -> None:
    sessions = _sessions(7, seed0=40, moved_from=2)  # s01, s02 differ from s03..s07
    pool = pool_rig(sessions, REF)
    p2 = pool.sensors["kinect2"]
    assert p2.excluded == ("s01", "s02")
    assert p2.finding.startswith("kinect2 moved between sessions s02 and s03")
    assert _rot_err(p2.fit.transform, BUMP.compose(TRUE["kinect2"])) < 0.3


@pytest.mark.slow
def test_one_odd_session_is_named_and_left_out() -> None:
    sessions = _sessions(6, seed0=60, moved_only=2, sensor="kinect1")
    pool = pool_rig(sessions, REF)
    assert pool.sensors["kinect1"].excluded == ("s03",)
    assert "session(s) s03 disagrees" in pool.sensors["kinect1"].finding
    assert pool.sensors["kinect2"].excluded == ()


def test_two_sessions_that_disagree_are_reported_without_guessing() -> None:
    sessions = _sessions(2, seed0=80, moved_only=1)
    pool = pool_rig(sessions, REF)
    p2 = pool.sensors["kinect2"]
    assert p2.excluded == () and p2.sessions == ("s01", "s02")
    assert "sessions s01, s02 still disagree" in p2.finding and "too few" in p2.finding
    assert pool.sensors["kinect1"].finding == ""


def test_sessions_of_different_rigs_are_refused() -> None:
    sessions = _sessions(2)
    del sessions["s02"]["kinect1"]
    with pytest.raises(StageError, match="session s02: sensors .* differ .*kinect1"):
        pool_rig(sessions, REF)
    with pytest.raises(ParameterError, match="no sessions"):
        pool_rig({}, REF)
    with pytest.raises(ParameterError, match="max_disagreement_chi2"):
        PoolParams(max_disagreement_chi2=0.0)
