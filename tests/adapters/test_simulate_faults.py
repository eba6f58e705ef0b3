"""Each fault appears at its configured rate and is labelled; labels agree with the geometry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kinlog.adapters.simulate import (
    FaultConfig,
    SimConfig,
    gross_outlier_mask,
    simulate,
    true_label_index,
    truth_in_sensor,
)
from kinlog.adapters.simulate.sim import KINECT_ID_BASE
from kinlog.joints import KINECT_V2
from kinlog.types import Fault, FrameFault, TrackingState

JS = KINECT_V2
U16 = np.uint16


def _only(name: str, **rates: float) -> FaultConfig:
    return replace(FaultConfig.from_names(name), **rates)


def _subject(r, s):
    raw = r.raws[s]
    slot = r.subject_slot[s]
    pos = raw.positions[np.arange(raw.n_frames), np.maximum(slot, 0)]
    st = raw.state[np.arange(raw.n_frames), np.maximum(slot, 0)]
    pos[slot < 0] = np.nan
    return pos, st, slot >= 0


def _has(flags, f):
    return (flags & U16(f)) != 0


@pytest.fixture(scope="module")
def full():
    return simulate(SimConfig(duration_s=30, seed=11))


def test_no_faults_is_exact_truth():
    r = simulate(SimConfig(duration_s=5, seed=2, faults=FaultConfig.none()))
    for s, raw in r.raws.items():
        assert raw.n_frames == r.config.n_frames
        assert raw.max_bodies == 1 and np.all(raw.body_count == 1)
        np.testing.assert_allclose(raw.positions[:, 0], r.sensor_truth[s], atol=1e-12)
        assert np.all(raw.state == TrackingState.TRACKED)
        assert np.all(r.truth.faults[s] == 0) and np.all(r.truth.frame_faults[s] == 0)
        np.testing.assert_array_equal(raw.t_ns, r.truth.true_t_ns[s])
        # interpolated truth agrees with the exact per-frame truth to about a millimetre
        assert np.abs(truth_in_sensor(r.truth, s) - r.sensor_truth[s]).max() < 2e-3


def test_gross_label_matches_its_definition(full):
    """GROSS = reported > 10 cm from the true place of the labelled joint, after undoing relabelling."""
    r = full
    for s in r.raws:
        pos, _, present = _subject(r, s)
        idx = true_label_index(r, s)
        true = np.take_along_axis(r.sensor_truth[s], idx[..., None], axis=1)
        err = np.linalg.norm(pos - true, axis=-1)
        expect = np.isfinite(err) & (err > r.config.faults.gross_threshold_m)
        got = gross_outlier_mask(r, s)
        np.testing.assert_array_equal(got, expect)
        f = r.truth.faults[s]
        # SPIKE and OCCLUDED_SNAP always come with GROSS, so Fault.gross() picks exactly GROSS
        assert np.all(got[_has(f, Fault.SPIKE)]) and np.all(got[_has(f, Fault.OCCLUDED_SNAP)])
        np.testing.assert_array_equal((f & U16(Fault.gross())) != 0, got)
        # missing joints are flagged NOT_TRACKED and never gross
        miss = ~np.isfinite(pos).all(-1)
        assert np.all(_has(f, Fault.NOT_TRACKED)[miss]) and not np.any(got[miss])


def test_mirroring_behind_only(full):
    r = full
    for p in r.config.rig.sensors:
        f = r.truth.faults[p.name]
        mirrored = _has(f, Fault.MIRRORED)
        behind = abs(((p.azimuth_deg + 180) % 360) - 180) > r.config.faults.mirror_min_azimuth_deg
        assert mirrored.all() if behind else not mirrored.any(), p.name
    # geometry stays where the body is: label ShoulderLeft of kinect3 is near the true right shoulder
    pos, _, present = _subject(r, "kinect3")
    f = r.truth.faults["kinect3"]
    sl, sr = JS.index("ShoulderLeft"), JS.index("ShoulderRight")
    ok = present & ~_has(f[:, sl], Fault.GROSS)
    d_right = np.linalg.norm(pos[ok, sl] - r.sensor_truth["kinect3"][ok, sr], axis=-1)
    assert np.median(d_right) < 0.05


def test_leg_swaps_side_views_at_rate():
    rate, dur = 0.3, (0.2, 1.0)
    fc = _only("leg_swap", leg_swap_rate_per_s=rate, leg_swap_duration_s=dur)
    counts, expected = 0, 0.0
    for seed in range(3):
        r = simulate(SimConfig(duration_s=60, seed=seed, faults=fc))
        for p in r.config.rig.sensors:
            f = r.truth.faults[p.name]
            swap = _has(f, Fault.LEG_SWAP)
            frames = swap.any(axis=1)
            legs = JS.leg_mirror != np.arange(len(JS))
            assert not swap[:, ~legs].any()  # only leg joints
            assert np.all(swap[frames][:, legs])
            side = p.azimuth_deg in (90.0, 270.0)
            if not side:
                assert not frames.any(), p.name
                continue
            starts = int(frames[0]) + int(np.sum(frames[1:] & ~frames[:-1]))
            counts += starts
            # positions are where the legs really are: label KneeLeft sits on the true right knee
            kl, kr = JS.index("KneeLeft"), JS.index("KneeRight")
            pos = r.raws[p.name].positions[:, 0]
            np.testing.assert_allclose(pos[frames, kl], r.sensor_truth[p.name][frames, kr])
            # edge_on of a full side view is ~1: expected starts T / (1/rate + mean duration)
            expected += 60.0 / (1 / (rate * 0.97) + np.mean(dur))
    assert counts == pytest.approx(expected, rel=0.25)


def test_spikes_at_rate():
    rate = 0.004
    fc = _only("spikes", spike_rate=rate)
    r = simulate(SimConfig(duration_s=30, seed=5, faults=fc))
    n = sum(raw.n_frames * len(JS) for raw in r.raws.values())
    k = sum(int(_has(r.truth.faults[s], Fault.SPIKE).sum()) for s in r.raws)
    assert abs(k - rate * n) < 5 * np.sqrt(rate * n)
    for s in r.raws:
        sp = _has(r.truth.faults[s], Fault.SPIKE)
        err = np.linalg.norm(r.raws[s].positions[:, 0] - r.sensor_truth[s], axis=-1)
        lo, hi = fc.spike_size_m
        assert np.all(err[sp] > fc.gross_threshold_m) and np.all(err[sp] < hi + 0.1)
        assert np.all(err[~sp] < 1e-12)  # nothing else is wrong


def test_drops_and_dropped_before_flags():
    rate = 0.02
    r = simulate(SimConfig(duration_s=60, seed=6, faults=_only("drops", drop_rate=rate)))
    n = r.config.n_frames
    lost = sum(n - raw.n_frames for raw in r.raws.values())
    total = n * len(r.raws)
    assert abs(lost - rate * total) < 5 * np.sqrt(rate * total)
    period = round(1e9 / r.config.rate_hz)
    for s, raw in r.raws.items():
        steps = np.round(np.diff(raw.device_t_ns) / period).astype(int)
        # device timestamps regular on the sensor's clock: gaps are whole frame periods
        np.testing.assert_allclose(np.diff(raw.device_t_ns), steps * period, atol=1)
        flagged = _has(r.truth.frame_faults[s], FrameFault.DROPPED_BEFORE)[1:]
        np.testing.assert_array_equal(flagged, steps > 1)


def test_body_lost_at_rate_and_new_ids():
    rate, dur = 0.2, (0.2, 0.6)
    fc = _only("body_lost", body_lost_rate_per_s=rate, body_lost_duration_s=dur)
    r = simulate(SimConfig(duration_s=60, seed=8, faults=fc))
    starts = 0
    for s, raw in r.raws.items():
        lost = _has(r.truth.frame_faults[s], FrameFault.BODY_LOST)
        np.testing.assert_array_equal(raw.body_count == 0, lost)
        assert np.all((r.truth.faults[s][lost] & ~U16(Fault.MIRRORED)) == U16(Fault.NOT_TRACKED))
        starts += int(lost[0]) + int(np.sum(lost[1:] & ~lost[:-1]))
        ids = raw.body_id[~lost, 0]
        # a new tracking id after each lost episode
        assert len(np.unique(ids)) == int(np.sum(lost[1:] & ~lost[:-1])) + 1 - int(lost[-1] and False)
    expected = len(r.raws) * 60.0 / (1 / rate + np.mean(dur))
    assert starts == pytest.approx(expected, rel=0.3)


def test_second_person():
    fc = _only("second_person", second_person_rate_per_min=6.0)
    r = simulate(SimConfig(duration_s=60, seed=9, faults=fc))
    seen = hidden = 0
    for s, raw in r.raws.items():
        sp = _has(r.truth.frame_faults[s], FrameFault.SECOND_PERSON)
        lost = _has(r.truth.frame_faults[s], FrameFault.BODY_LOST)  # only ever behind the passer-by
        assert not np.any(lost & ~sp)
        np.testing.assert_array_equal(raw.body_count, (~lost).astype(int) + sp)
        seen += int(sp.sum())
        hidden += int(lost.sum()) + int(_has(r.truth.faults[s], Fault.NOT_TRACKED)[~lost].sum())
        if not sp.any():
            continue
        slot = r.subject_slot[s]
        both = sp & ~lost
        rows = np.nonzero(both)[0]
        other = 1 - slot[both]
        ids = raw.body_id[rows, other]
        assert np.all(ids >= KINECT_ID_BASE + 1000) and not np.any(ids == raw.body_id[rows, slot[both]])
        # the subject's slot is exact truth even when the passer-by is listed first, except the
        # joints the passer-by hides (not given)
        pos = raw.positions[np.arange(raw.n_frames), np.maximum(slot, 0)][~lost]
        given = np.isfinite(pos).all(-1)
        np.testing.assert_array_equal(~given, _has(r.truth.faults[s], Fault.NOT_TRACKED)[~lost])
        np.testing.assert_allclose(pos[given], r.sensor_truth[s][~lost][given])
        # the passer-by is somewhere else (> 0.5 m from the subject's pelvis)
        p2 = raw.positions[rows, other, 0]
        p1 = r.sensor_truth[s][both, 0]
        assert np.nanmin(np.linalg.norm(p2 - p1, axis=-1)) > 0.5
    assert seen > 0 and hidden > 0


def test_clock_offset_drift_jitter():
    fc = _only("clock")
    r = simulate(SimConfig(duration_s=60, seed=10, faults=fc))
    offsets = []
    for s, raw in r.raws.items():
        tt = r.truth.true_t_ns[s].astype(np.float64)
        off, drift = r.truth.clock_offset_ns[s], r.truth.clock_drift[s]
        resid = raw.t_ns - (tt + off + drift * tt)
        assert abs(resid.mean()) < 0.5e6 and resid.std() == pytest.approx(fc.clock_jitter_ms * 1e6, rel=0.15)
        assert abs(drift) <= fc.clock_drift_ppm * 1e-6
        assert np.all(np.diff(raw.t_ns) > 0) and raw.t_ns[0] >= 0
        np.testing.assert_array_equal(r.truth.host_t_ns[s], raw.t_ns)
        offsets.append(off)
    assert np.ptp(offsets) > 1e6  # sensors differ by milliseconds at least
    assert max(offsets) < (fc.clock_offset_max_ms + 20) * 1e6


def test_occlusion_geometry_and_clusters(full):
    r = full
    li, ri = JS.index("ElbowLeft"), JS.index("ElbowRight")
    # kinect1 stands on the subject's right: the left elbow is hidden much more than the right
    f1 = r.truth.faults["kinect1"]
    occ = _has(f1, Fault.OCCLUDED_DRIFT | Fault.OCCLUDED_SNAP) | _has(f1, Fault.NOT_TRACKED)
    assert occ[:, li].mean() > 0.5 and occ[:, ri].mean() < 0.1
    # kinect3 behind: feet hidden often (Table I: Kinect-3 feet unusable), elbows rarely
    f3 = r.truth.faults["kinect3"]
    idx3 = true_label_index(r, "kinect3")
    occ3 = _has(f3, Fault.OCCLUDED_DRIFT | Fault.OCCLUDED_SNAP)
    fl = JS.index("FootLeft")
    assert occ3[idx3 == fl].mean() > 0.4 and occ3[:, li].mean() < 0.1
    # snapped joints sit on the other limb's joint: a small cluster far from their own truth
    pos, st, present = _subject(r, "kinect1")
    snap = _has(f1, Fault.OCCLUDED_SNAP)
    assert snap.sum() > 50
    rows, cols = np.nonzero(snap)
    twin = JS.mirror[cols]
    d_twin = np.linalg.norm(pos[rows, cols] - r.sensor_truth["kinect1"][rows, twin], axis=-1)
    d_own = np.linalg.norm(pos[rows, cols] - r.sensor_truth["kinect1"][rows, cols], axis=-1)
    assert np.median(d_twin) < 0.08 < np.median(d_own)
    # drift moves the joint towards the sensor (camera origin): its depth shrinks
    drift = _has(f1, Fault.OCCLUDED_DRIFT) & _has(f1, Fault.GROSS)
    dz = pos[..., 2] - r.sensor_truth["kinect1"][..., 2]
    assert np.median(dz[drift]) < -0.05
    # occluded joints are mostly reported INFERRED; visible ones TRACKED
    hidden = _has(f1, Fault.OCCLUDED_DRIFT | Fault.OCCLUDED_SNAP)
    assert np.mean(st[hidden] == TrackingState.INFERRED) > 0.7
    clean = (f1 == 0) & present[:, None]
    assert np.mean(st[clean] == TrackingState.TRACKED) > 0.99


def test_noise_grows_edge_on_and_with_distance():
    fc = _only("noise")
    r = simulate(SimConfig(duration_s=30, seed=12, faults=fc))
    err = {s: np.linalg.norm(raw.positions[:, 0] - r.sensor_truth[s], axis=-1) for s, raw in r.raws.items()}
    trunk = [JS.index("SpineBase"), JS.index("SpineMid")]
    # side views (kinect1/5) are noisier than the back view on the trunk (Table I pattern)
    assert np.sqrt(np.mean(err["kinect1"][:, trunk] ** 2)) > 1.4 * np.sqrt(np.mean(err["kinect3"][:, trunk] ** 2))
    # farther = noisier, same view: move kinect3 from 2.5 m to 4 m
    rig = r.config.rig
    far = replace(rig, sensors=tuple(replace(p, distance_m=4.0) if p.name == "kinect3" else p for p in rig.sensors))
    r2 = simulate(SimConfig(duration_s=30, seed=12, faults=fc, rig=far))
    e2 = np.linalg.norm(r2.raws["kinect3"].positions[:, 0] - r2.sensor_truth["kinect3"], axis=-1)
    assert np.sqrt(np.nanmean(e2 ** 2)) > 1.3 * np.sqrt(np.nanmean(err["kinect3"] ** 2))
    # noise is zero-mean apart from the (switched off) bias
    d = r.raws["kinect3"].positions[:, 0] - r.sensor_truth["kinect3"]
    assert np.abs(d.mean(axis=0)).max() < 0.01


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_table1_pattern(seed):
    """Over > 1/3 gross outliers exactly where the paper's Table I has '\\' (several seeds)."""
    r = simulate(SimConfig(duration_s=30, seed=seed))
    def frac(s, joint):
        g = gross_outlier_mask(r, s)
        idx = true_label_index(r, s)
        return g[idx == JS.index(joint)].mean()
    assert frac("kinect1", "ShoulderLeft") > 1 / 3 or frac("kinect1", "ElbowLeft") > 1 / 3
    assert frac("kinect5", "ShoulderRight") > 1 / 3 or frac("kinect5", "ElbowRight") > 1 / 3
    assert frac("kinect1", "KneeLeft") < 1 / 3 and frac("kinect3", "KneeLeft") < 1 / 3
    assert frac("kinect3", "SpineMid") < 0.05 and frac("kinect3", "ShoulderLeft") < 1 / 3
    assert max(frac("kinect3", "FootLeft"), frac("kinect3", "FootRight")) > 0.25


def test_deterministic_per_seed_and_seeds_differ():
    a = simulate(SimConfig(duration_s=5, seed=21))
    b = simulate(SimConfig(duration_s=5, seed=21))
    c = simulate(SimConfig(duration_s=5, seed=22))
    for s in a.raws:
        np.testing.assert_array_equal(a.raws[s].positions, b.raws[s].positions)
        np.testing.assert_array_equal(a.raws[s].t_ns, b.raws[s].t_ns)
        np.testing.assert_array_equal(a.truth.faults[s], b.truth.faults[s])
        assert not np.array_equal(a.raws[s].t_ns, c.raws[s].t_ns) or a.raws[s].n_frames != c.raws[s].n_frames
        assert np.nanmax(np.abs(a.sensor_truth[s] - c.sensor_truth[s])) > 0.01
    np.testing.assert_array_equal(a.truth.world, b.truth.world)


def test_switching_one_fault_off_keeps_the_others():
    on = simulate(SimConfig(duration_s=5, seed=3))
    off = simulate(SimConfig(duration_s=5, seed=3, faults=replace(FaultConfig(), spikes=False)))
    for s in on.raws:
        f = on.truth.faults[s]
        same = ~_has(f, Fault.SPIKE)
        a, b = on.raws[s].positions, off.raws[s].positions
        assert a.shape == b.shape
        pa, pb = _subject(on, s)[0], _subject(off, s)[0]
        np.testing.assert_array_equal(pa[same], pb[same])


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 6), seconds=st.floats(0.5, 3.0), rate=st.sampled_from([15.0, 30.0, 60.0]),
       seed=st.integers(0, 2**32), faults=st.sampled_from(["all", "none", "occlusion,spikes", "all,-mirror"]))
def test_invariants_for_any_config(n, seconds, rate, seed, faults):
    from kinlog.adapters.simulate import RigConfig

    r = simulate(SimConfig(duration_s=seconds, rate_hz=rate, seed=seed, rig=RigConfig.paper(n),
                           faults=FaultConfig.from_names(faults)))
    assert len(r.raws) == n and r.reference in r.raws
    for s, raw in r.raws.items():
        m = raw.n_frames
        assert np.all(np.diff(raw.t_ns) > 0) and np.all(np.diff(raw.device_t_ns) > 0)
        assert r.truth.faults[s].shape == (m, len(JS)) and r.truth.frame_faults[s].shape == (m,)
        np.testing.assert_array_equal(r.truth.host_t_ns[s], raw.t_ns)
        assert np.all(r.truth.true_t_ns[s] >= r.truth.t_ns[0]) and np.all(r.truth.true_t_ns[s] <= r.truth.t_ns[-1])
        pos, st_, present = _subject(r, s)
        finite = np.isfinite(pos).all(-1)
        # NaN exactly where NOT_TRACKED, and then the state says so
        np.testing.assert_array_equal(~finite, _has(r.truth.faults[s], Fault.NOT_TRACKED))
        assert np.all(st_[~finite & present[:, None]] == TrackingState.NOT_TRACKED)
        assert not np.any(gross_outlier_mask(r, s) & ~finite)


@pytest.mark.slow
def test_occlusion_episode_mix_matches_configuration():
    fc = _only("occlusion")
    snap_n = drift_n = nt_n = tracked_n = 0
    for seed in range(3):
        r = simulate(SimConfig(duration_s=30, seed=40 + seed, faults=fc))
        for s in r.raws:
            f = r.truth.faults[s]
            st = r.raws[s].state[:, 0]
            snappable = np.array(["Hip" not in n and ("Left" in n or "Right" in n) for n in JS.joints])
            snap = _has(f, Fault.OCCLUDED_SNAP)[:, snappable]
            # a snap landing within the threshold is labelled drift, so the SNAP share sits a
            # little under snap_probability
            drift = _has(f, Fault.OCCLUDED_DRIFT)[:, snappable]
            snap_n += int(snap.sum())
            drift_n += int(drift.sum())
            nt_n += int(_has(f, Fault.NOT_TRACKED).sum())
            hid = _has(f, Fault.OCCLUDED_SNAP | Fault.OCCLUDED_DRIFT)
            tracked_n += int((st[hid] == TrackingState.TRACKED).sum())
    occluded = snap_n + drift_n
    # episodes are ~0.7 s, so frame fractions scatter more than a binomial: loose bounds
    assert 0.20 < snap_n / occluded < fc.snap_probability + 0.05  # minus the close-limb snaps
    assert 0.02 < nt_n / (nt_n + occluded) < 0.10  # not_tracked_probability 0.05
    assert 0.08 < tracked_n / occluded < 0.25  # inferred_reported_tracked 0.15


def test_bias_is_constant_per_sensor_and_joint():
    fc = _only("bias")
    r = simulate(SimConfig(duration_s=5, seed=13, faults=fc))
    offs = []
    for s, raw in r.raws.items():
        d = raw.positions[:, 0] - r.sensor_truth[s]
        assert np.abs(d - d[0]).max() < 1e-12  # the same offset in every frame
        offs.append(d[0])
    offs = np.concatenate(offs)
    assert np.std(offs) == pytest.approx(fc.bias_sigma_m, rel=0.25)
