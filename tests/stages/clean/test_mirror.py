"""Mirrored-twin templates and the drift-direction rule of the gait-phase detector
(kinlog/stages/clean/phase.py: fit_reflection, mirror_template, phase_rejects with mirror)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.joints import KINECT_V2 as JS
from kinlog.stages.clean.params import PhaseParams
from kinlog.stages.clean.phase import fit_reflection, fit_reflection_trimmed, phase_rejects
from kinlog.types import TrackingState
from tests.stages.clean.clean_toy import walker

RATE = 30.0
N = 600  # 20 s, one stride per second (clean_toy.walker): 20 strides
J = JS.index("WristLeft")


def _reflection(seed: int) -> tuple[np.ndarray, np.ndarray]:
    r = Rotation.random(random_state=seed).as_matrix()
    return r @ np.diag([1.0, 1.0, -1.0]), np.array([0.3, -0.2, 2.5])


def test_fit_reflection_recovers_a_known_mirror() -> None:
    rng = np.random.default_rng(0)
    m, t = _reflection(1)
    a = rng.normal(0, 0.3, (40, 3))
    b = a @ m.T + t
    got = fit_reflection(a, b)
    assert got is not None
    np.testing.assert_allclose(got[0], m, atol=1e-9)
    np.testing.assert_allclose(got[1], t, atol=1e-9)
    assert np.linalg.det(got[0]) == pytest.approx(-1.0)
    # an improper map is what it fits even when the data are a rotation: det stays -1
    rot = Rotation.random(random_state=2).as_matrix()
    got = fit_reflection(a, a @ rot.T)
    assert got is not None and np.linalg.det(got[0]) == pytest.approx(-1.0)
    assert fit_reflection(a[:9], b[:9]) is None  # fewer than 10 pairs
    assert fit_reflection(np.zeros((20, 3)), np.zeros((20, 3))) is None  # degenerate


def test_trimmed_fit_ignores_a_few_bad_pairs() -> None:
    rng = np.random.default_rng(3)
    m, t = _reflection(4)
    a = rng.normal(0, 0.3, (200, 3))
    b = a @ m.T + t + rng.normal(0, 0.002, a.shape)
    b[:10] += 0.5  # 5 % of the pairs half a metre off (a mislabelled template)
    plain = fit_reflection(a, b)
    trimmed = fit_reflection_trimmed(a, b)
    assert plain is not None and trimmed is not None
    # the plain least-squares map is pulled by the bad pairs (its translation by ~2.5 cm),
    # the trimmed one is within the 2 mm noise
    assert np.abs(plain[1] - t).max() > 0.01
    np.testing.assert_allclose(trimmed[0], m, atol=0.01)
    np.testing.assert_allclose(trimmed[1], t, atol=0.003)


def _hidden_every_stride(direction: float = 1.0, size_m: float = 0.18, drift: bool = True
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A side view (yaw 90 deg) of a symmetric walker whose left wrist is hidden at the same
    phase of EVERY stride (frames 6..20 of each 30-frame stride), reported INFERRED and, when
    ``drift``, pulled towards the sensor (``direction`` = -1: away from it) horizontally with
    the simulator's ramp ``size * (1 - exp(-(k + 1) / 30 / 0.25))``.

    Returns (positions (N, 25, 3), state, t_ns, hidden bool (N,), drift size per frame (N,)).
    """
    pos = walker(N, yaw_deg=90.0, dist=2.5, noise=0.002, seed=0)
    t = np.round(np.arange(N) * 1e9 / RATE).astype(np.int64)
    state = np.full((N, 25), TrackingState.TRACKED, dtype=np.uint8)
    k = np.arange(N) % 30
    hidden = (k >= 6) & (k < 21)
    ramp = np.where(hidden, size_m * (1.0 - np.exp(-(k - 6 + 1) / RATE / 0.25)), 0.0)
    state[hidden, J] = TrackingState.INFERRED
    if drift:
        to_sensor = -pos[:, J].copy()
        to_sensor[:, 1] = 0.0
        to_sensor /= np.linalg.norm(to_sensor, axis=1, keepdims=True)
        pos[:, J] += direction * ramp[:, None] * to_sensor
    return pos, state, t, hidden, ramp


def test_drift_recurring_every_stride_is_found_only_against_the_mirrored_twin() -> None:
    pos, state, t, hidden, ramp = _hidden_every_stride()
    ok = np.ones((N, 25), dtype=bool)
    info: dict = {}
    bad, resid = phase_rejects(pos, ok, state, t, JS, PhaseParams(), info)
    # the twin (right wrist, always TRACKED) half a stride later, mirrored, is the left wrist's
    # clean path, so the residual is the drift (measured: within 2 mm of it, median, 1 cm at
    # most); rejected where the ramp is beyond the 11.5 cm line
    sure = hidden & (ramp > 0.125)
    never = ~hidden | (ramp < 0.095)
    assert sure.sum() > 50
    assert bad[sure, J].mean() > 0.95
    assert not bad[never, J].any()
    assert info["mirror_calls"] >= bad[:, J].sum() * 0.9  # measured 159 of 167
    other = bad.copy()
    other[:, J] = False
    assert not other.any()  # nothing else: TRACKED samples are not judged
    # the first version's template (median of every sample) learns the drift, which recurs
    # identically in every stride: the residual stays small and nothing is found
    bad_old, resid_old = phase_rejects(pos, ok, state, t, JS, PhaseParams(mirror=False, toward_cos=-1.0))
    assert bad_old[sure, J].mean() < 0.05
    assert np.nanmedian(resid_old[sure, J]) < 0.03
    assert np.nanmedian(resid[sure, J]) > 0.10


def test_hidden_but_not_drifted_is_not_flagged() -> None:
    pos, state, t, hidden, _ = _hidden_every_stride(drift=False)
    ok = np.ones((N, 25), dtype=bool)
    bad, resid = phase_rejects(pos, ok, state, t, JS, PhaseParams())
    assert not bad.any()
    assert np.nanmax(resid[hidden, J]) < 0.05  # the mirrored twin predicts the hidden wrist


def test_drift_direction_towards_the_sensor() -> None:
    # the same drift away from the sensor is not what occlusion does: with toward_cos = 0 it
    # is not rejected, while the drift towards the sensor still is; with any direction allowed
    # (toward_cos = -1, the default) both are
    away = _hidden_every_stride(direction=-1.0)
    towards = _hidden_every_stride(direction=1.0)
    ok = np.ones((N, 25), dtype=bool)
    for (pos, state, t, hidden, ramp), expect in ((away, False), (towards, True)):
        sure = hidden & (ramp > 0.125)
        bad, _ = phase_rejects(pos, ok, state, t, JS, PhaseParams(toward_cos=0.0))
        assert bad[sure, J].mean() > 0.95 if expect else not bad.any()
        bad_any, _ = phase_rejects(pos, ok, state, t, JS, PhaseParams(toward_cos=-1.0))
        assert bad_any[sure, J].mean() > 0.95


def test_mirror_params_validated() -> None:
    from kinlog.errors import ParameterError

    with pytest.raises(ParameterError, match="phase.coverage"):
        PhaseParams(coverage=0.0)
    with pytest.raises(ParameterError, match="phase.mirror_floor_m"):
        PhaseParams(mirror_floor_m=0.0)
    with pytest.raises(ParameterError, match="phase.toward_cos"):
        PhaseParams(toward_cos=1.5)
    with pytest.raises(ParameterError, match="phase.mirror_min_pairs"):
        PhaseParams(mirror_min_pairs=-1)
