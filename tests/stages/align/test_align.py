"""Align stage on small synthetic sessions with an exactly known rig, clock and labels.

The generator here is deliberately simple (a stick-figure treadmill walker seen by rigidly
placed sensors) so that every truth is exact; the simulator-based checks live in
``test_align_sim.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinlog.errors import ParameterError, StageError
from kinlog.joints import KINECT_V2
from kinlog.stages.align import AlignParams, align_session, params_from_dict
from kinlog.stages.align.calibfile import dump_calibration, parse_calibration
from kinlog.stages.align.facing import mirror_score, relabel
from kinlog.stages.align.resample import dropped_frames, resample
from kinlog.stages.align.rigid import fit_rigid, weighted_procrustes
from kinlog.stages.align.timesync import ClockFit, estimate_clock
from kinlog.types import Calibration, Correction, Reason, RigidTransform, Skeletons

JS = KINECT_V2
J = {n: i for i, n in enumerate(JS.joints)}
UP = np.array([0.0, 1.0, 0.0])
FWD = np.array([1.0, 0.0, 0.0])
RIGHT = np.array([0.0, 0.0, 1.0])  # forward = up x right

# the truth here is relative to kinect3: these stage runs pin the reference ("auto" is
# tested in test_align_reference.py; on these all-TRACKED sessions it picks the sensor with most frames)
K3 = AlignParams(reference="kinect3")


def walker(t: np.ndarray, rng: np.random.Generator, still: bool = False) -> np.ndarray:
    """World joints (n, 25, 3) of a subject walking in place facing +x (y up, +z right)."""
    n = t.size
    # stride period wandering around 1.1 s so the gait is not exactly periodic
    period = 1.1 + 0.06 * np.sin(0.37 * t + rng.uniform(0, 6)) + 0.03 * np.sin(1.3 * t + rng.uniform(0, 6))
    phi = 2 * np.pi * np.cumsum(np.r_[0.0, np.diff(t)] / period)
    amp = 1.0 + 0.1 * np.sin(0.21 * t + rng.uniform(0, 6))
    if still:
        phi = np.zeros(n)
        amp = np.zeros(n)
    p = np.zeros((n, 25, 3))
    pel = np.stack([0.02 * np.sin(0.1 * t), 0.95 + 0.02 * np.cos(2 * phi), 0.02 * np.sin(phi)], axis=1)

    def put(name: str, v: np.ndarray) -> None:
        p[:, J[name]] = v

    put("SpineBase", pel)
    put("SpineMid", pel + 0.25 * UP + 0.01 * FWD)
    put("SpineShoulder", pel + 0.50 * UP + 0.03 * FWD)
    put("Neck", pel + 0.58 * UP + 0.04 * FWD)
    put("Head", pel + 0.72 * UP + 0.05 * FWD)
    for side, sgn, ph in (("Left", -1.0, 0.0), ("Right", 1.0, np.pi)):
        hip = pel + sgn * 0.09 * RIGHT
        th = amp * 0.4 * np.sin(phi + ph)
        tk = 0.1 + amp * 0.6 * np.clip(np.sin(phi + ph - 1.2), 0, None)
        if still:
            tk = np.full(n, 0.05)
        d1 = np.sin(th)[:, None] * FWD - np.cos(th)[:, None] * UP
        knee = hip + 0.43 * d1
        d2 = np.sin(th - tk)[:, None] * FWD - np.cos(th - tk)[:, None] * UP
        ankle = knee + 0.42 * d2
        foot = ankle + 0.07 * FWD - 0.03 * UP
        put(f"Hip{side}", hip)
        put(f"Knee{side}", knee)
        put(f"Ankle{side}", ankle)
        put(f"Foot{side}", foot)
        sh = pel + 0.47 * UP + sgn * 0.18 * RIGHT
        al = -amp * 0.3 * np.sin(phi + ph)
        e1 = np.sin(al)[:, None] * FWD - np.cos(al)[:, None] * UP
        elbow = sh + 0.28 * e1
        e2 = np.sin(al + 0.3)[:, None] * FWD - np.cos(al + 0.3)[:, None] * UP
        wrist = elbow + 0.25 * e2
        hand = wrist + 0.07 * e2
        put(f"Shoulder{side}", sh)
        put(f"Elbow{side}", elbow)
        put(f"Wrist{side}", wrist)
        put(f"Hand{side}", hand)
        put(f"HandTip{side}", hand + 0.06 * e2)
        put(f"Thumb{side}", hand + 0.03 * FWD - sgn * 0.02 * RIGHT)
    return p


def camera_pose(azimuth_deg: float, dist: float, height: float, roll_deg: float = 0.0) -> RigidTransform:
    """Sensor -> world for a camera on a circle around the subject looking at it."""
    a = np.radians(azimuth_deg)
    c = np.array([dist * np.cos(a), height, dist * np.sin(a)])
    fwd = np.array([0.0, 0.9, 0.0]) - c
    fwd /= np.linalg.norm(fwd)
    left = np.cross(UP, fwd)
    left /= np.linalg.norm(left)
    up = np.cross(fwd, left)
    r = np.stack([left, up, fwd], axis=1)
    r = Rotation.from_rotvec(np.radians(roll_deg) * fwd).as_matrix() @ r
    return RigidTransform(r, c)


RIG = (("kinect1", 90.0, 2.0, 0.9), ("kinect2", 133.0, 2.3, 1.1), ("kinect3", 180.0, 2.5, 1.0),
       ("kinect4", 228.0, 2.3, 1.2), ("kinect5", 270.0, 2.1, 0.85))


def session(seed: int = 0, duration: float = 24.0, noise: float = 0.005, offsets_ms: dict | None = None,
            drift_ppm: dict | None = None, swaps: bool = False, drops: float = 0.0, still: bool = False,
            rig=RIG) -> tuple[dict[str, Skeletons], dict]:
    """A clean-stage-like session and its truth (poses sensor->world, clocks, swap frames)."""
    rng = np.random.default_rng(seed)
    offsets_ms = offsets_ms if offsets_ms is not None else {s: rng.uniform(-80, 80) for s, *_ in rig}
    drift_ppm = drift_ppm if drift_ppm is not None else {s: rng.uniform(-50, 50) for s, *_ in rig}
    fine = np.arange(0.0, duration + 1.0, 1 / 600)
    world_fine = walker(fine, rng, still)
    out, poses, swapped, true_t = {}, {}, {}, {}
    for i, (s, az, d, h) in enumerate(rig):
        pose = camera_pose(az, d, h, roll_deg=0.8 * np.sin(3.0 * i + 1.0))  # the rig: the same in every session
        poses[s] = pose
        start = rng.uniform(0.2, 0.5)
        tt = start + np.arange(int((duration - 0.6) * 30)) / 30.0 + rng.uniform(0, 1 / 30)
        keep = rng.random(tt.size) >= drops
        tt = tt[keep]
        w = np.stack([np.stack([np.interp(tt, fine, world_fine[:, j, k]) for k in range(3)], -1)
                      for j in range(25)], axis=1)
        cam = pose.inverse().apply(w) + rng.normal(0, noise, w.shape)
        face = abs(((az + 180) % 360) - 180)
        mir = face > 100
        if mir:
            cam = cam[:, JS.mirror]
        sw = np.zeros(tt.size, dtype=bool)
        if swaps and 60 < face < 120:
            for st in rng.choice(tt.size - 20, 6, replace=False):
                sw[st:st + rng.integers(4, 15)] = True
            cam[sw] = cam[sw][:, JS.leg_mirror]
        host = tt + offsets_ms[s] / 1e3 + drift_ppm[s] * 1e-6 * tt
        t_ns = np.round(host * 1e9).astype(np.int64) + 10**15
        out[s] = Skeletons.from_positions(s, t_ns, cam, s, JS)
        swapped[s] = sw
        true_t[s] = tt
    truth = {"poses": poses, "offsets_ms": offsets_ms, "drift_ppm": drift_ppm, "swapped": swapped,
             "true_t": true_t, "mirrored": {s: abs(((az + 180) % 360) - 180) > 100 for s, az, *_ in rig}}
    return out, truth


def rel_truth(truth: dict, s: str, ref: str = "kinect3") -> RigidTransform:
    return truth["poses"][ref].inverse().compose(truth["poses"][s])


def rot_err_deg(a: RigidTransform, b: RigidTransform) -> float:
    return float(np.degrees(Rotation.from_matrix(a.rotation.T @ b.rotation).magnitude()))


def true_offset_ns(truth: dict, sk: Skeletons, s: str, ref: str = "kinect3") -> float:
    """host_s - host_ref at the sensor's first frame (the Calibration convention)."""
    tt = truth["true_t"][s][0]
    hs = tt + truth["offsets_ms"][s] / 1e3 + truth["drift_ppm"][s] * 1e-6 * tt
    hr = tt + truth["offsets_ms"][ref] / 1e3 + truth["drift_ppm"][ref] * 1e-6 * tt
    return (hs - hr) * 1e9


# --- analytic ------------------------------------------------------------------------------


def test_procrustes_recovers_exact_transform() -> None:
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    r = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    t = np.array([1.0, -2.0, 0.5])
    tf = weighted_procrustes(src, src @ r.T + t)
    assert np.allclose(tf.rotation, r, atol=1e-12)
    assert np.allclose(tf.translation, t, atol=1e-12)


def test_procrustes_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(2)
    src = rng.normal(size=(40, 3))
    dst = src * np.array([-1.0, 1.0, 1.0])  # a mirror image: the best proper rotation, not a reflection
    tf = weighted_procrustes(src, dst)
    assert np.isclose(np.linalg.det(tf.rotation), 1.0)


def test_irls_rejects_outliers() -> None:
    rng = np.random.default_rng(3)
    src = rng.uniform(-0.5, 0.5, size=(2000, 3))
    r = Rotation.from_rotvec([0.1, 0.7, -0.2]).as_matrix()
    t = np.array([0.3, 0.1, 2.0])
    dst = src @ r.T + t + rng.normal(0, 0.01, src.shape)
    bad = rng.random(2000) < 0.15
    dst[bad] += rng.normal(0, 0.3, (bad.sum(), 3))
    fit = fit_rigid(src, dst, AlignParams().rigid)
    plain = weighted_procrustes(src, dst)
    truth = RigidTransform(r, t)
    assert rot_err_deg(fit.transform, truth) < 0.1
    assert np.linalg.norm(fit.transform.translation - t) < 0.002
    assert rot_err_deg(fit.transform, truth) < rot_err_deg(plain, truth)
    assert fit.weights[bad].mean() < 0.2 < fit.weights[~bad].mean()


def _offset_pairs(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, RigidTransform, np.ndarray]:
    """20 "joints" whose small motion (~8 cm) is seen exactly, each with a constant 2 cm view bias."""
    rng = np.random.default_rng(seed)
    n_joints, n_frames = 20, 300
    means = rng.uniform(-0.4, 0.4, (n_joints, 3)) * np.array([0.6, 2.0, 0.3])
    motion = rng.normal(0.0, 0.08, (n_frames, n_joints, 3))
    src = (means[None] + motion).reshape(-1, 3)
    joint = np.tile(np.arange(n_joints), n_frames)
    truth = RigidTransform(Rotation.from_rotvec([0.2, -0.9, 0.4]).as_matrix(), np.array([1.5, 0.2, 2.3]))
    bias = rng.normal(0.0, 0.02, (n_joints, 3))
    return src, truth.apply(src) + bias[joint], joint, truth, bias


def test_free_joint_offsets_recover_the_rotation_exactly() -> None:
    """Constant per-joint biases and no noise: with free offsets (a flat prior) the rotation
    comes from the motion alone and is exact; plain Procrustes is tilted by the biases."""
    from dataclasses import replace

    src, dst, joint, truth, bias = _offset_pairs(5)
    rp = replace(AlignParams().rigid, robust="none", bias_prior_m=1e6)
    fit = fit_rigid(src, dst, rp, joint=joint)
    assert rot_err_deg(fit.transform, truth) < 1e-6
    # the translation's gauge: the offsets average out over the joints (pair-weighted)
    assert np.allclose(fit.transform.translation, truth.translation + bias.mean(axis=0), atol=1e-6)
    plain = fit_rigid(src, dst, replace(rp, joint_offsets=False), joint=joint)
    assert rot_err_deg(plain.transform, truth) > 0.5


def test_posterior_rotation_std_is_calibrated() -> None:
    """Joints with random view biases (the prior's size) and white noise: over repeated
    sessions the rotation errors match the fit's posterior standard error (the noise-only
    figure is too small here)."""
    from dataclasses import replace

    rng = np.random.default_rng(11)
    b, sigma = 0.01, 0.01
    rp = replace(AlignParams().rigid, robust="none", bias_prior_m=b, noise_corr_frames=1.0)
    ratios, noise_only = [], []
    for _ in range(40):
        src, _dst, joint, truth, _bias = _offset_pairs(int(rng.integers(1 << 30)))
        bias = rng.normal(0.0, b, (20, 3))
        dst = truth.apply(src) + bias[joint] + rng.normal(0.0, sigma, src.shape)
        fit = fit_rigid(src, dst, rp, joint=joint)
        err = rot_err_deg(fit.transform, truth)
        ratios.append(err / fit.posterior_rotation_std_deg)
        noise_only.append(err / fit.rotation_std_deg)
    # |3D error| / worst-axis std: about 1-1.6 for a calibrated std
    assert 0.6 < float(np.median(ratios)) < 2.0
    assert float(np.median(noise_only)) > 2.0
    assert fit.position_std_m > 0


def test_joint_offsets_closed_form_is_the_map_minimum() -> None:
    """With a finite prior the closed form minimises sum w|R p + t + d - q|^2 + shrink sum |d|^2:
    every perturbation of (R, t) with the offsets re-optimised costs more."""
    from kinlog.stages.align.rigid import _procrustes_offsets

    src, dst, joint, _truth, _bias = _offset_pairs(6)
    dst = dst + np.random.default_rng(7).normal(0.0, 0.01, dst.shape)
    w = np.ones(len(src))
    shrink = 40.0

    def cost(rot: np.ndarray, t: np.ndarray) -> float:
        r = src @ rot.T + t - dst
        sums = np.stack([np.bincount(joint, weights=r[:, k]) for k in range(3)], axis=1)
        d = -sums / (np.bincount(joint) + shrink)[:, None]
        return float(np.sum((r + d[joint]) ** 2) + shrink * np.sum(d ** 2))

    tf, off = _procrustes_offsets(src, dst, w, joint, 20, shrink)
    best = cost(tf.rotation, tf.translation)
    r0 = src @ tf.rotation.T + tf.translation + off - dst
    assert np.isclose(float(np.sum(r0 ** 2) + shrink * np.sum(off[:20] ** 2)) , best, rtol=1e-9)
    rng = np.random.default_rng(8)
    for _ in range(20):
        rot = Rotation.from_rotvec(rng.normal(0, 1e-3, 3)).as_matrix() @ tf.rotation
        assert cost(rot, tf.translation + rng.normal(0, 1e-3, 3)) > best

def test_rigid_degenerate_raises() -> None:
    rng = np.random.default_rng(4)
    src = np.zeros((1000, 3))
    src[:, 1] = rng.uniform(0, 1.7, 1000)  # collinear: a rotation about the line is unknown
    with pytest.raises(StageError, match="kinect9: degenerate"):
        fit_rigid(src, src + 1.0, AlignParams().rigid, name="kinect9")
    with pytest.raises(StageError, match="kinect9: only 10 joint pairs"):
        fit_rigid(src[:10], src[:10], AlignParams().rigid, name="kinect9")


def test_clock_offset_recovered_from_shifted_copy() -> None:
    """The same motion seen by two sensors, one stamped 37.5 ms late (off the frame grid)."""
    sk, truth = session(0, duration=20.0, noise=0.0, offsets_ms={s: 0.0 for s, *_ in RIG},
                        drift_ppm={s: 0.0 for s, *_ in RIG})
    ref = sk["kinect3"]
    shifted = ref.with_(sensor="kinectX", t_ns=ref.t_ns + 37_500_000)
    c = estimate_clock(ref, shifted, AlignParams().timesync)
    assert abs(c.offset_ns - 37_500_000) < 100_000  # 0.1 ms
    assert abs(c.drift) < 1e-6


def test_clock_offset_beyond_a_step_and_mirrored_labels() -> None:
    """0.31 s is more than half a step: the symmetric channels alone would alias; and the
    sensor's labels are mirrored relative to the reference (the lateral channels swap)."""
    sk, _ = session(3, duration=20.0, noise=0.003, offsets_ms={s: 0.0 for s, *_ in RIG},
                    drift_ppm={s: 0.0 for s, *_ in RIG})
    ref = sk["kinect1"]
    other = relabel(ref, JS.mirror, None, Correction.MIRRORED).with_(sensor="kinectX", t_ns=ref.t_ns + 310_000_000)
    c = estimate_clock(ref, other, AlignParams().timesync)
    assert abs(c.offset_ns - 310_000_000) < 500_000
    assert c.lateral_swapped and c.peak_margin > 0.2


def test_resample_exact_linear_and_gaps() -> None:
    t = np.array([0, 100, 200, 300, 700, 800], dtype=np.int64) * 1_000_000
    pos = np.zeros((6, 25, 3))
    pos[:, :, 0] = (t / 1e9)[:, None]  # x = t seconds: linear, so interpolation is exact
    sk = Skeletons.from_positions("s", t, pos, "s", JS)
    clock = ClockFit(offset_ns=20_000_000, drift=0.0, t0_ns=0)  # host = ref + 20 ms
    ref_t = np.array([30, 130, 230, 330, 630, 730, 900], dtype=np.int64) * 1_000_000
    out = resample(sk, ref_t, clock, max_gap_s=0.15)
    host = (ref_t + 20_000_000) / 1e9
    assert np.allclose(out.positions[:3, 0, 0], host[:3])
    assert out.valid[:3].all() and not out.valid[3:5].any()
    assert (out.reason[3:5] == Reason.GAP).all()
    assert np.isclose(out.positions[5, 0, 0], host[5]) and out.valid[5].all()
    assert (out.reason[6] == Reason.MISSING).all()
    assert (out.correction[:3] & Correction.INTERPOLATED).all()
    assert dropped_frames(np.arange(10) * 33_333_333) == 0
    assert dropped_frames(np.r_[np.arange(5), np.arange(8, 12)] * 33_333_333) == 3


def test_mirror_score_sign() -> None:
    sk, truth = session(1, duration=6.0)
    for s, a in sk.items():
        score, n = mirror_score(a)
        assert n > 100
        assert (score < -0.5) if truth["mirrored"][s] else (score > 0.5), (s, score)
        flipped = mirror_score(relabel(a, JS.mirror, None, Correction.MIRRORED))[0]
        assert np.isclose(flipped, -score, atol=0.05)


# --- the whole stage ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_align_session_recovers_rig_clock_mirrors_and_swaps(seed: int) -> None:
    sk, truth = session(seed, duration=40.0, swaps=True, drops=0.01)
    res = align_session(sk, K3)
    assert res.reference == "kinect3"
    for s in sk:
        cal = res.calibrations[s]
        tt = rel_truth(truth, s)
        assert rot_err_deg(cal.transform, tt) < 0.5, s
        assert np.linalg.norm(cal.transform.translation - tt.translation) < 0.01, s
        assert cal.mirrored == truth["mirrored"][s], s
        if s != "kinect3":
            assert abs(cal.clock_offset_ns - true_offset_ns(truth, sk[s], s)) < 5e6, s
        a = res.aligned[s]
        assert a.frame == "kinect3" and np.array_equal(a.t_ns, sk["kinect3"].t_ns)
        if truth["mirrored"][s]:
            assert (a.correction[a.valid.any(1)] & Correction.MIRRORED).all()
        sw = truth["swapped"][s]
        if sw.any():
            found = res.leg_swaps[s]
            assert found[sw].mean() >= 0.9, s
            assert found[~sw].mean() < 0.01, s
    assert sorted(res.summary["corrections"]["mirrored_sensors"]) == ["kinect2", "kinect3", "kinect4"]


def test_cross_sensor_vote_overrules_a_weak_wrong_facing_score(monkeypatch: pytest.MonkeyPatch) -> None:
    """One sensor's absolute detector is wrong (weakly): the pairwise fits and the vote fix it."""
    import kinlog.stages.align.session as align_mod

    real = align_mod.mirror_score

    def fake(sk: Skeletons) -> tuple[float, int]:
        score, n = real(sk)
        return (-0.3 * score, n) if sk.sensor == "kinect2" else (score, n)

    monkeypatch.setattr(align_mod, "mirror_score", fake)
    sk, truth = session(4, duration=12.0)
    res = align_session(sk, K3)
    assert {s for s, c in res.calibrations.items() if c.mirrored} == {s for s, m in truth["mirrored"].items() if m}
    assert res.summary["sensors"]["kinect2"]["mirror_relation"] == "flipped"


def test_compose_clocks_is_the_composition_of_the_two_maps() -> None:
    from kinlog.stages.align import compose_clocks

    t0 = 10**15
    a = ClockFit(31_400_000, 45e-6, t0 + 2_000_000, offset_std_ns=3e5, drift_std=1e-6)  # sensor -> via
    b = ClockFit(-12_700_000, -20e-6, t0 + 7_000_000, offset_std_ns=4e5, drift_std=2e-6)  # via -> reference
    host = t0 + 2_000_000 + np.arange(0, 600 * 10**9, 10**9 // 3, dtype=np.int64)
    c = compose_clocks(a, b, host, "kinect4")
    want = b.to_reference(a.to_reference(host))
    assert np.max(np.abs(c.to_reference(host) - want)) < 2.0  # ns, over ten minutes
    assert c.t0_ns == host[0] and c.method == "xcorr-via:kinect4"
    assert np.isclose(c.offset_std_ns, 5e5)


@pytest.mark.slow
def test_a_clock_without_a_clear_peak_is_synchronised_through_another_sensor(monkeypatch: pytest.MonkeyPatch) -> None:
    import kinlog.stages.align.session as align_mod

    real = align_mod.estimate_clock
    blocked = {("kinect3", "kinect1")}

    def fake(ref: Skeletons, sk: Skeletons, *args: object, **kw: object) -> ClockFit:
        if (ref.sensor, sk.sensor) in blocked or (sk.sensor, ref.sensor) in blocked:
            raise StageError(f"{sk.sensor}: no clear clock-offset peak against {ref.sensor}")
        return real(ref, sk, *args, **kw)

    monkeypatch.setattr(align_mod, "estimate_clock", fake)
    sk, truth = session(7, duration=24.0)
    res = align_session(sk, K3)
    c = res.calibrations["kinect1"]
    assert res.clocks["kinect1"].method.startswith("xcorr-via:")
    assert abs(c.clock_offset_ns - true_offset_ns(truth, sk["kinect1"], "kinect1")) < 5e6
    assert rot_err_deg(c.transform, rel_truth(truth, "kinect1")) < 0.5
    off = AlignParams(reference="kinect3", timesync=params_from_dict({"timesync": {"chain": False}}).timesync)
    with pytest.raises(StageError, match="kinect1: no clear clock-offset peak"):
        align_session(sk, off)
    blocked |= {(k, "kinect1") for k in sk}
    with pytest.raises(StageError, match="kinect1: no clear.*tried through the other sensors too: kinect"):
        align_session(sk, K3)


@pytest.mark.slow
def test_a_fit_on_a_wrong_clock_is_flagged_suspect(monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    import kinlog.stages.align.session as align_mod

    real = align_mod.estimate_clock

    def off_by_a_quarter_stride(ref: Skeletons, sk: Skeletons, *args: object, **kw: object) -> ClockFit:
        c = real(ref, sk, *args, **kw)
        return dataclasses.replace(c, offset_ns=c.offset_ns + 250_000_000) if sk.sensor == "kinect1" else c

    sk, _truth = session(7, duration=24.0)
    assert align_session(sk, K3).summary["suspect_fits"] == []
    monkeypatch.setattr(align_mod, "estimate_clock", off_by_a_quarter_stride)
    res = align_session(sk, K3)
    assert res.summary["suspect_fits"] == ["kinect1"]
    assert res.summary["sensors"]["kinect1"]["suspect_fit"] and not res.summary["sensors"]["kinect2"]["suspect_fit"]


@pytest.mark.slow
def test_align_with_a_given_calibration_matches() -> None:
    sk, truth = session(5, duration=30.0)
    res = align_session(sk, K3)
    cals = parse_calibration(dump_calibration(res.calibrations, "kinect3"), "rig.json")
    sk2, _ = session(6, duration=30.0)  # a later session of the same rig (same poses by construction)
    own = align_session(sk2, K3)
    reused = align_session(sk2, K3, calibrations=cals)
    assert reused.calibrations["kinect1"].method == "file:rig.json"

    def mean(r):
        st = np.stack([np.where(a.valid[..., None], a.positions, np.nan) for a in r.aligned.values()])
        return np.nanmean(st, axis=0)

    d = np.linalg.norm(mean(own) - mean(reused), axis=2)
    assert np.sqrt(np.nanmean(d ** 2)) < 0.001


def test_bad_reference_and_standing_still() -> None:
    sk, _ = session(7, duration=8.0)
    with pytest.raises(ParameterError, match="kinect9"):
        align_session(sk, AlignParams(reference="kinect9"))
    still, _ = session(8, duration=8.0, still=True)
    with pytest.raises(StageError, match="kinect1: cannot estimate its clock offset"):
        align_session(still, K3)
    nosync = params_from_dict({"timesync": {"enabled": False}})
    with pytest.raises(StageError, match="degenerate"):
        align_session(still, nosync)
    # Kinect-sized noise (1.5 cm) on a subject standing still is still no motion
    still, _ = session(8, duration=8.0, still=True, noise=0.015)
    with pytest.raises(StageError, match="degenerate"):
        align_session(still, nosync)


def test_too_little_overlap_raises() -> None:
    sk, _ = session(9, duration=10.0)
    s1 = sk["kinect1"]
    short = s1.with_(t_ns=s1.t_ns[:60], positions=s1.positions[:60], valid=s1.valid[:60], reason=s1.reason[:60],
                     state=s1.state[:60], correction=s1.correction[:60], body_id=s1.body_id[:60])
    sk["kinect1"] = short
    with pytest.raises(StageError, match="kinect1"):
        align_session(sk, K3)


def test_params_from_dict() -> None:
    p = params_from_dict({"reference": "kinect1", "resample": {"max_gap_s": 0.2}, "rigid": {"robust": "huber"}})
    assert p.reference == "kinect1" and p.resample.max_gap_s == 0.2 and p.rigid.robust == "huber"
    with pytest.raises(ParameterError, match=r"align\.rigid\.bogus"):
        params_from_dict({"rigid": {"bogus": 1}})
    with pytest.raises(ParameterError, match=r"align\.colour"):
        params_from_dict({"colour": 1})
    with pytest.raises(ParameterError, match="resample.max_gap_s"):
        params_from_dict({"resample": {"max_gap_s": -1}})
    with pytest.raises(ParameterError, match="rigid.robust"):
        params_from_dict({"rigid": {"robust": "cauchy"}})


def test_calibration_file_formats() -> None:
    pose = RigidTransform(Rotation.from_rotvec([0.1, 1.5, -0.05]).as_matrix(), np.array([1.2, 0.1, -2.0]))
    ext = pose.inverse()  # OpenCV extrinsics map the reference into the camera
    q = Rotation.from_matrix(pose.rotation).as_quat().tolist()
    docs = [
        {"reference": "kinect3", "sensors": {"kinect1": {"camera_to_reference": pose.matrix().tolist()}}},
        {"reference": "kinect3", "sensors": {"kinect1": {"reference_to_camera": ext.matrix().tolist()}}},
        {"reference": "kinect3", "sensors": {"kinect1": {"R": ext.rotation.tolist(), "t": ext.translation.tolist()}}},
        {"reference": "kinect3", "units": "mm",
         "sensors": {"kinect1": {"quaternion_xyzw": q, "translation": (pose.translation * 1000).tolist()}}},
    ]
    for doc in docs:
        c = parse_calibration(doc, "x.json")["kinect1"]
        assert np.allclose(c.transform.matrix(), pose.matrix(), atol=1e-9)
    # a board frame with OpenCV camera axes: both cameras' extrinsics, composed into kinect3's frame
    f = RigidTransform(np.diag([-1.0, -1.0, 1.0]), np.zeros(3))
    board_from_k1 = RigidTransform(Rotation.from_rotvec([0.2, 0.3, 0.1]).as_matrix(), np.array([0.5, 0.2, 2.0]))
    board_from_k3 = RigidTransform(Rotation.from_rotvec([-0.1, -0.6, 0.0]).as_matrix(), np.array([-0.4, 0.1, 2.4]))
    doc = {"reference": "kinect3", "frame": "board", "camera_convention": "opencv", "sensors": {
        "kinect1": {"camera_to_reference": board_from_k1.matrix().tolist()},
        "kinect3": {"camera_to_reference": board_from_k3.matrix().tolist()}}}
    c = parse_calibration(doc, "board.json")
    want = f.compose(board_from_k3.inverse().compose(board_from_k1)).compose(f)
    assert np.allclose(c["kinect1"].transform.matrix(), want.matrix(), atol=1e-9)
    assert np.allclose(c["kinect3"].transform.matrix(), np.eye(4))
    from kinlog.errors import FormatError
    with pytest.raises(FormatError, match="sensors.kinect1"):
        parse_calibration({"reference": "kinect3", "sensors": {"kinect1": {"R": np.eye(3).tolist()}}}, "bad.json")
    with pytest.raises(FormatError, match="not orthonormal"):
        parse_calibration({"reference": "kinect3",
                           "sensors": {"kinect1": {"camera_to_reference": (2 * np.eye(4)).tolist()}}}, "bad.json")


def test_calibration_reference_mismatch() -> None:
    sk, _ = session(10, duration=8.0)
    cal = {"kinect1": Calibration("kinect1", "kinect5", RigidTransform.identity(), np.zeros(0), "file:x")}
    with pytest.raises(ParameterError, match="kinect5"):
        align_session(sk, K3, calibrations=cal)
