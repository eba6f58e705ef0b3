"""The gait-phase template detector on hand-built periodic walkers (kinlog/stages/clean/phase.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinlog.joints import KINECT_V2 as JS
from kinlog.stages.clean.params import CleanParams, PhaseParams
from kinlog.stages.clean.phase import gait_phase, phase_rejects, stride_period
from kinlog.types import TrackingState

RATE = 30.0
STRIDE_S = 1.1
N = 600  # 20 s, ~18 strides


def walker(seed: int = 0, noise_m: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """A periodic treadmill walker in a sensor frame: (positions (N, 25, 3), t_ns (N,)).

    The pelvis is fixed at (0, 0, 2.5); each joint loops around its own offset with the stride
    period; the left leg leads the right by half a stride (the gait signal).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(N) / RATE
    w = 2 * np.pi * t / STRIDE_S
    base = rng.uniform(-0.5, 0.5, (25, 3))
    phi = rng.uniform(0, 2 * np.pi, 25)
    amp = rng.uniform(0.02, 0.15, 25)
    pos = base[None] + amp[None, :, None] * np.stack(
        [np.sin(w[:, None] + phi), 0.5 * np.cos(2 * w[:, None] + phi), np.cos(w[:, None] + phi)], axis=2)
    for name, sign in (("KneeLeft", 1), ("AnkleLeft", 1), ("KneeRight", -1), ("AnkleRight", -1)):
        j = JS.index(name)
        pos[:, j] = [0.1 * sign, -0.5, 0.0] + np.stack([0 * w, 0 * w, sign * 0.3 * np.sin(w)], axis=1)
    pos[:, JS.index("SpineBase")] = 0.0
    pos += rng.normal(0, noise_m, pos.shape)
    pos += np.array([0.0, 0.0, 2.5])
    return pos, np.round(t * 1e9).astype(np.int64)


def drift(a: int, b: int, size_m: float = 0.15, tau_s: float = 0.25) -> np.ndarray:
    """The simulator's occlusion drift ramp over frames a..b-1: size * (1 - exp(-(k+1) dt / tau))."""
    k = np.arange(b - a)
    return size_m * (1.0 - np.exp(-(k + 1) / RATE / tau_s))


def test_stride_period_and_phase_of_a_sine():
    t = np.arange(N) / RATE
    sig = np.sin(2 * np.pi * t / STRIDE_S)
    per = stride_period(sig, RATE)
    assert per == pytest.approx(STRIDE_S * RATE, abs=0.3)
    ph = gait_phase(sig, t, per)
    # phase 0 at the maxima (t = STRIDE_S / 4 + k STRIDE_S), 0.5 half a stride later
    i = int(round((STRIDE_S / 4 + 3 * STRIDE_S) * RATE))
    assert ph[i] == pytest.approx(0.0, abs=0.03)
    j = int(round((STRIDE_S / 4 + 3.5 * STRIDE_S) * RATE))
    assert ph[j] == pytest.approx(0.5, abs=0.03)
    # the maximum at frame 8.25 is too near the start to be trusted (within 0.35 period), so
    # frames before the next one (41.25) count back from it with the median stride (33 frames)
    assert ph[20] == pytest.approx((20 - 8.25) / 33, abs=0.03)
    assert np.isnan(ph[:8]).all()  # more than one stride before the first trusted maximum


def test_inferred_slow_drift_is_flagged_and_clean_cycles_are_not():
    pos, t = walker()
    j = JS.index("WristLeft")
    a, b = 300, 330
    d = drift(a, b)
    pos[a:b, j, 0] += d  # 15 cm smooth drift sideways, ~1 s: no velocity spike
    state = np.full((N, 25), TrackingState.TRACKED, dtype=np.uint8)
    state[a:b, j] = TrackingState.INFERRED
    ok = np.ones((N, 25), dtype=bool)
    bad, resid = phase_rejects(pos, ok, state, t, JS, PhaseParams())
    # hand-computed: the template is the clean loop (1 mm noise, median over ~18 cycles), so the
    # residual is the drift; the inferred threshold is max(10 cm, med + 2 * 1.4826 MAD) = 10 cm
    # (med, MAD ~ 1 mm): flagged exactly where the ramp exceeds 10 cm, i.e. from frame a + 8
    # ((k + 1) / 30 / 0.25 > ln 3 <=> k >= 8), give or take a frame at the boundary
    sure = a + np.flatnonzero(d > 0.105)
    maybe = a + np.flatnonzero(d > 0.095)
    assert bad[sure, j].all()
    assert set(np.flatnonzero(bad[:, j])) <= set(maybe)
    assert np.flatnonzero(d > 0.10)[0] == 8  # d[7] = 9.84 cm, d[8] = 10.48 cm
    assert np.flatnonzero(bad[:, j])[0] in (a + 8, a + 9)
    # nothing else anywhere: clean cycles stay within a few mm of their templates
    other = bad.copy()
    other[:, j] = False
    assert not other.any()
    clean = np.isfinite(resid)
    clean[a:b, j] = False
    assert np.nanmax(resid[clean]) < 0.02
    # the pelvis is judged against its own loop about its median position (here: still)
    assert np.nanmax(resid[:, JS.index("SpineBase")]) < 0.01


def test_tracked_drift_judged_only_when_asked():
    pos, t = walker(seed=1)
    j = JS.index("KneeLeft")
    a, b = 200, 240
    pos[a:b, j, 0] += drift(a, b)
    state = np.full((N, 25), TrackingState.TRACKED, dtype=np.uint8)
    ok = np.ones((N, 25), dtype=bool)
    bad, _ = phase_rejects(pos, ok, state, t, JS, PhaseParams())
    assert not bad.any()  # default: TRACKED samples are not judged (only confirmed)
    bad, resid = phase_rejects(pos, ok, state, t, JS, PhaseParams(tracked=True))
    # floor 12 cm: (k + 1) / 30 / 0.25 > ln 5 <=> k >= 12
    assert bad[a + 13:b, j].all() and not bad[a:a + 11, j].any()
    assert bad[:, j].sum() == pytest.approx(b - a - 12, abs=1)
    other = bad.copy()
    other[:, j] = False
    assert not other.any()


def test_not_walking_judges_nothing():
    pos, t = walker()
    pos[:] = pos[:1]  # a statue: no stride period
    state = np.full((N, 25), TrackingState.INFERRED, dtype=np.uint8)
    bad, resid = phase_rejects(pos, np.ones((N, 25), bool), state, t, JS, PhaseParams())
    assert not bad.any() and np.isnan(resid).all()


def test_rejected_samples_do_not_shape_the_template():
    """Samples already rejected (ok False) are left out of the template, but get a residual."""
    pos, t = walker(seed=2)
    j = JS.index("AnkleRight")
    ok = np.ones((N, 25), dtype=bool)
    pos[::7, j, 1] += 0.3  # every 7th frame 30 cm up: would bend the median of some bins
    ok[::7, j] = False
    state = np.full((N, 25), TrackingState.INFERRED, dtype=np.uint8)
    bad, resid = phase_rejects(pos, ok, state, t, JS, PhaseParams())
    assert not bad.any()  # only ok samples can be rejected, and those are clean
    f = np.isfinite(resid[::7, j])
    assert f.sum() > 50 and resid[::7, j][f] == pytest.approx(0.3, abs=0.02)


def test_phase_params_validated_and_presets():
    from kinlog.errors import ParameterError

    with pytest.raises(ParameterError, match="phase.bins"):
        PhaseParams(bins=2)
    with pytest.raises(ParameterError, match="phase.confirm_m"):
        PhaseParams(confirm_m=-1.0)
    assert CleanParams().phase.enabled
    assert not CleanParams.paper().phase.enabled
    assert not CleanParams.passthrough().phase.enabled
    assert dataclasses.asdict(CleanParams())["phase"]["confirm_m"] == PhaseParams().confirm_m
