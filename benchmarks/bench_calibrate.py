"""Pooled rig calibration (``kinlog calibrate``) on the simulator: accuracy against the true
poses when 5 and 10 sessions of one rig are pooled, the pool's own standard errors, and each
session's fused RMSE with the rig calibration against its own self-calibration.

    nice -n 10 python benchmarks/bench_calibrate.py [--blocks 5] [--sessions 10] [--duration 60] [--first-block 0]

Sessions: the paper rig (poses fixed across seeds), 60 s, all faults, each with a subject of
its own (``SubjectConfig.drawn``: height 1.55-1.95 m, arm swing, lean, pelvis motion) and its
own per-joint view biases and noise (seeded by the session seed); block b holds seeds
1000 b + 0..9; the 5-session pool is the first 5 of a block. Clean is the per-sensor pass
(no cross-view second pass: it changes little for the transforms and doubles the time).
Targets (issue 19): worst sensor over the 5 blocks <= 0.5 deg / 1 cm with 5 sessions,
<= 0.3 deg / 0.6 cm with 10; every session's fused RMSE with the rig calibration <= with its
own. Also printed: the mean over sessions of each sensor's per-session rotation error vector
(a bias component shared by all sessions would not average out; it shows here) and the
pool's error / std.
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import warnings  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from kinlog.stages.align import AlignParams, align_session  # noqa: E402
from kinlog.stages.align.pool import PoolParams, pool_rig, session_pairs  # noqa: E402
from kinlog.types import Calibration  # noqa: E402

REF = "kinect3"


def bumped_rig(sensor: str = "kinect2", yaw_deg: float = 2.0, shift_m: float = 0.05):
    """The paper rig with one sensor turned ``yaw_deg`` about the vertical and moved ``shift_m``
    away from the treadmill (a tripod knocked between two sessions)."""
    from dataclasses import replace

    from kinlog.adapters.simulate import RigConfig

    rig = RigConfig()
    return replace(rig, sensors=tuple(replace(p, yaw_error_deg=p.yaw_error_deg + yaw_deg,
                                              distance_m=p.distance_m + shift_m) if p.name == sensor else p
                                      for p in rig.sensors))


def session(seed: int, duration: float, rig=None):
    """(truth, clean skeletons, own AlignResult) of one simulated session."""
    from kinlog.adapters.simulate import FaultConfig, RigConfig, SimConfig, SubjectConfig, simulate
    from kinlog.stages.clean import clean_session
    from kinlog.stages.clean.params import CleanParams

    sim = simulate(SimConfig(duration_s=duration, seed=seed, subject=SubjectConfig.drawn(seed), rig=rig or RigConfig(),
                             faults=FaultConfig.from_names("all")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cl = clean_session(sim.raws, CleanParams())
        clean = {s: r.skeletons for s, r in cl.items()}
        res = align_session(clean, AlignParams())
    return sim.truth, clean, res


def fused_rmse(truth, res) -> float:
    from kinlog.metrics.truth import joint_errors, rms, truth_in_frame
    from kinlog.stages.fuse import FuseParams, fuse

    fused = fuse(res.aligned, FuseParams()).fused
    return rms(joint_errors(fused, truth_in_frame(truth, REF, fused.t_ns, REF)))


def errors(truth, transforms: dict) -> dict[str, tuple[float, float, np.ndarray]]:
    """sensor -> (rotation error deg, sensor position error m, rotation error vector rad).

    The position is the camera centre (the translation of camera -> reference)."""
    out = {}
    for s, tf in transforms.items():
        true = truth.poses[REF].inverse().compose(truth.poses[s])
        v = Rotation.from_matrix(tf.rotation @ true.rotation.T).as_rotvec()
        out[s] = (float(np.degrees(np.linalg.norm(v))), float(np.linalg.norm(tf.translation - true.translation)), v)
    return out


def subject_error(truth, sensor: str, tf, centre: np.ndarray) -> float:
    """Distance (m) between where ``tf`` and the true pose put ``centre`` (float64 (3,), the
    subject's mean joint in the sensor's frame, m): the calibration's error where fusion uses it."""
    true = truth.poses[REF].inverse().compose(truth.poses[sensor])
    return float(np.linalg.norm(tf.apply(centre) - true.apply(centre)))


def main(blocks: int = 5, n_sessions: int = 10, duration: float = 60.0, quick: bool = False,
         first_block: int = 0) -> list[dict]:
    """Print the figures; ``quick`` (run_all --quick): 2 blocks of 5 sessions of 30 s;
    ``first_block``: blocks first_block .. first_block + blocks - 1 (5-9 were tuned on by nothing)."""
    if quick:
        blocks, n_sessions, duration = 2, 5, 30.0
    rows = []
    worst = {5: [0.0, 0.0], n_sessions: [0.0, 0.0]}
    worst_subject = {5: 0.0, n_sessions: 0.0}
    rmse_rows = []
    shared = []
    z_rot, z_pos = [], []
    all_pairs: dict[str, dict] = {}
    all_vecs: dict[str, list[np.ndarray]] = {}
    print(f"pooled rig calibration: paper rig, {blocks} blocks x {n_sessions} sessions of {duration:.0f} s, "
          "each with its own subject and biases")
    for b in range(first_block, first_block + blocks):
        seeds = [1000 * b + i for i in range(n_sessions)]
        runs = [session(s, duration) for s in seeds]
        truth0 = runs[0][0]
        pairs = {f"s{s}": session_pairs(r.aligned, {k: c.transform for k, c in r.calibrations.items()}, REF,
                                        AlignParams().rigid) for s, (_t, _c, r) in zip(seeds, runs, strict=True)}
        own_err = [errors(t, {k: c.transform for k, c in r.calibrations.items() if k != REF}) for t, _c, r in runs]
        sensors = sorted(own_err[0])
        all_pairs.update(pairs)
        for e in own_err:
            for s in sensors:
                all_vecs.setdefault(s, []).append(e[s][2])
        for s in sensors:
            vecs = np.array([e[s][2] for e in own_err])
            shared.append((b, s, np.degrees(np.linalg.norm(vecs.mean(axis=0))),
                           np.degrees(np.linalg.norm(vecs, axis=1)).mean() / np.sqrt(len(vecs))))
        for n in sorted({5, n_sessions}):
            names = list(pairs)[:n]
            pool = pool_rig({k: pairs[k] for k in names}, REF, PoolParams())
            err = errors(truth0, {s: p.fit.transform for s, p in pool.sensors.items()})
            rot = max(e[0] for e in err.values())
            pos = max(e[1] for e in err.values())
            subj = max(subject_error(truth0, s, p.fit.transform, p.fit.centre_m) for s, p in pool.sensors.items())
            worst[n] = [max(worst[n][0], rot), max(worst[n][1], pos)]
            worst_subject[n] = max(worst_subject[n], subj)
            for s, p in pool.sensors.items():
                z_rot.append(err[s][0] / p.fit.posterior_rotation_std_deg)
                z_pos.append(err[s][1] / p.fit.position_std_m)
            excl = sum(len(p.excluded) for p in pool.sensors.values())
            print(f"  block {b}, {n:2d} sessions: worst sensor rotation {rot:.2f} deg, position {pos * 100:.2f} cm, "
                  f"at the subject {subj * 100:.2f} cm | "
                  "per sensor " + ", ".join(f"{s} {err[s][0]:.2f}/{err[s][1] * 100:.1f}" for s in sorted(err))
                  + " | pool std rot "
                  f"{np.median([p.fit.posterior_rotation_std_deg for p in pool.sensors.values()]):.2f} "
                  f"deg, pos {np.median([p.fit.position_std_m for p in pool.sensors.values()]) * 100:.2f} cm"
                  f" | sessions left out {excl}" + (f": {'; '.join(pool.findings)}" if pool.findings else ""))
            if n == n_sessions:
                rig = {s: Calibration(s, REF, p.fit.transform, np.array([]), "pooled")
                       for s, p in pool.sensors.items()}
                for seed, (t, clean, r) in zip(seeds, runs, strict=True):
                    own = fused_rmse(t, r)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        withrig = fused_rmse(t, align_session(clean, AlignParams(), rig))
                    own_worst = max(e[0] for e in errors(t, {k: c.transform for k, c in r.calibrations.items()
                                                            if k != REF}).values())
                    rmse_rows.append((seed, own, withrig, own_worst))
        del runs
    print(f"worst sensor over {blocks} blocks: 5 sessions {worst[5][0]:.2f} deg / {worst[5][1] * 100:.2f} cm "
          f"(target 0.5 / 1.0); {n_sessions} sessions {worst[n_sessions][0]:.2f} deg / "
          f"{worst[n_sessions][1] * 100:.2f} cm (target 0.3 / 0.6); position = the camera centre; at the subject's "
          f"mean joint (what fusion sees) {worst_subject[5] * 100:.2f} / {worst_subject[n_sessions] * 100:.2f} cm")
    print(f"pool error / own std (median): rotation {np.median(z_rot):.2f}, position {np.median(z_pos):.2f} "
          f"(90th percentile {np.percentile(z_rot, 90):.2f} / {np.percentile(z_pos, 90):.2f}; ~1 = honest)")
    sh = np.array([r[2] for r in shared])
    ex = np.array([r[3] for r in shared])
    print(f"mean of the {n_sessions} per-session rotation error vectors per sensor: median {np.median(sh):.2f} deg, "
          f"max {sh.max():.2f}; independent errors would leave ~{np.median(ex):.2f} (mean |error| / sqrt(n))")
    # a knocked sensor: the first block with kinect2 turned 2 deg and moved 5 cm from its 8th session on
    if n_sessions >= 8:
        names0 = [f"s{1000 * first_block + i}" for i in range(n_sessions)]
        bumped = dict((k, all_pairs[k]) for k in names0[:7])
        for i in range(7, n_sessions):
            _t, _c, r = session(1000 * first_block + i, duration, bumped_rig())
            bumped[names0[i]] = session_pairs(r.aligned, {k: c.transform for k, c in r.calibrations.items()}, REF,
                                              AlignParams().rigid)
        pool = pool_rig(bumped, REF, PoolParams())
        e2 = errors(truth0, {"kinect2": pool.sensors["kinect2"].fit.transform})["kinect2"]
        print(f"kinect2 turned 2 deg and moved 5 cm from session {names0[7]} on (block {first_block}): findings: "
              f"{'; '.join(pool.findings) or 'NONE'}; the pool's kinect2 is {e2[0]:.2f} deg / {e2[1] * 100:.2f} cm "
              f"from its earlier pose")
        rows.append({"bench": "calibrate", "case": "2 deg / 5 cm bump named", "ok": any(
            f.startswith(f"kinect2 moved between sessions {names0[6]} and {names0[7]}") for f in pool.findings)})
    # a bias shared by every session would not average out: pool ALL sessions and compare the
    # error with the pool's own standard error; and the mean of the per-session error vectors
    big = pool_rig(all_pairs, REF, PoolParams())
    n_all = len(all_pairs)
    err = errors(truth0, {s: p.fit.transform for s, p in big.sensors.items()})
    print(f"all {n_all} sessions pooled: " + ", ".join(
        f"{s} {err[s][0]:.3f} deg (std {p.fit.posterior_rotation_std_deg:.3f}) / {err[s][1] * 100:.2f} cm "
        f"(std {p.fit.position_std_m * 100:.2f})" for s, p in sorted(big.sensors.items()))
        + f"; sessions left out {sum(len(p.excluded) for p in big.sensors.values())}")
    for s, v in sorted(all_vecs.items()):
        v = np.degrees(np.array(v))
        m, se = v.mean(axis=0), v.std(axis=0, ddof=1) / np.sqrt(len(v))
        print(f"  {s}: mean per-session rotation error vector over {len(v)} sessions (x, y, z in the reference frame) "
              f"{m[0]:+.3f} {m[1]:+.3f} {m[2]:+.3f} deg, standard error {se[0]:.3f} {se[1]:.3f} {se[2]:.3f} "
              f"(z {np.abs(m / se).max():.1f})")
    ratios = np.array([w / o for _s, o, w, _e in rmse_rows])
    worse = [(s, o, w) for s, o, w, _e in rmse_rows if w > o]
    print(f"fused RMSE (kinlog default fuse), rig calibration ({n_sessions}-session pool of the block) vs own: "
          f"ratio median {np.median(ratios):.4f}, min {ratios.min():.4f}, max {ratios.max():.4f}; "
          f"mean {np.mean([w for _s, _o, w, _e in rmse_rows]) * 100:.3f} vs "
          f"{np.mean([o for _s, o, _w, _e in rmse_rows]) * 100:.3f} cm; "
          f"worse in {len(worse)} of {len(rmse_rows)}"
          + (": " + ", ".join(f"seed {s} {o * 100:.3f} -> {w * 100:.3f} cm" for s, o, w in worse) if worse else ""))
    own_w = np.array([e for *_x, e in rmse_rows])
    print(f"  own self-calibration's worst-sensor rotation error: median {np.median(own_w):.2f} deg over all sessions; "
          f"in the sessions made worse: " + ", ".join(f"{e:.2f}" for s, o, w, e in rmse_rows if w > o))
    rows += [
        {"bench": "calibrate", "case": "5 sessions: worst rotation deg", "ratio": worst[5][0], "target": 0.5,
         "ok": worst[5][0] <= 0.5},
        {"bench": "calibrate", "case": "5 sessions: worst position cm", "ratio": worst[5][1] * 100, "target": 1.0,
         "ok": worst[5][1] <= 0.01},
        {"bench": "calibrate", "case": f"{n_sessions} sessions: worst rotation deg", "ratio": worst[n_sessions][0],
         "target": 0.3, "ok": worst[n_sessions][0] <= 0.3},
        {"bench": "calibrate", "case": f"{n_sessions} sessions: worst position cm",
         "ratio": worst[n_sessions][1] * 100, "target": 0.6, "ok": worst[n_sessions][1] <= 0.006},
        {"bench": "calibrate", "case": "sessions with fused RMSE worse under the rig calibration",
         "ratio": float(len(worse)), "target": 0.0, "ok": not worse},
    ]
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", type=int, default=5)
    ap.add_argument("--sessions", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--first-block", type=int, default=0, help="block b holds seeds 1000 b + 0..; 5-9 are held out")
    a = ap.parse_args()
    main(a.blocks, a.sessions, a.duration, first_block=a.first_block)
