"""Fuse-stage benchmark: speed, the paper's estimator under a calibration bias, and accuracy of
every method against the simulator's truth through the real clean and align stages.

    python benchmarks/bench_fuse.py [--quick] [--seeds 0,1,2,3,4,5] [--duration 20]

Prints figures and ratios (targets: batch 5 sensors x 1500 frames x 25 joints <= 50 ms,
streaming <= 0.2 ms per frame; default RMSE <= 0.8x average and <= 0.6x best single).
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np

from kinlog.stages.fuse import METHODS, FuseParams, StreamingFuser, fuse
from kinlog.stages.fuse import methods as m
from kinlog.stages.fuse.core import fuse_stacked, stack
from kinlog.stages.fuse.params import PairwiseVarianceParams
from kinlog.testing.aligned import default_mix, rmse, synth_session


def _best(fn, n: int, clock=time.perf_counter) -> float:  # noqa: ANN001
    fn()
    ts = []
    for _ in range(n):
        t = clock()
        fn()
        ts.append(clock() - t)
    return min(ts)


def bench_speed(repeats: int) -> None:
    ss = synth_session(default_mix(5), n_frames=1500, seed=0)
    st = stack(ss.aligned)
    print("== speed: 5 sensors x 1500 frames x 25 joints (best of", repeats, ")")
    for meth in METHODS:
        p = FuseParams(method=meth, sensor="kinect3")
        t_all = _best(lambda: fuse(ss.aligned, p), repeats)  # noqa: B023
        # CPU time of this process: what the fusion costs, without preemption by other jobs
        t_cpu = _best(lambda: fuse(ss.aligned, p), repeats, time.process_time)  # noqa: B023
        t_core = _best(lambda: fuse_stacked(st, p), repeats, time.process_time)  # noqa: B023
        flag = "  <= 50 ms ok" if t_cpu <= 0.05 else "  > 50 ms"
        print(f"  batch {meth:10s} wall {t_all * 1e3:6.1f} ms, CPU {t_cpu * 1e3:6.1f} ms "
              f"(stacked input CPU {t_core * 1e3:5.1f} ms){flag}")
    for meth in ("pairwise-variance", "awf-paper", "average", "kalman"):
        p = FuseParams(method=meth, sensor="kinect3")
        sf = StreamingFuser(p, st.sensors, 25)
        ts = np.empty(st.x.shape[0])
        frames = []
        for k in range(st.x.shape[0]):
            t = time.perf_counter()
            fr = sf.push(st.x[k], st.valid[k], st.state[k], t_ns=int(st.t_ns[k]))
            ts[k] = time.perf_counter() - t
            if fr is not None:
                frames.append(fr)
        frames += sf.flush()
        diff = np.nanmax(np.abs(np.stack([f.positions for f in frames]) - fuse(ss.aligned, p).fused.positions))
        # the median is the CPU cost per frame; the mean also counts preemption on a shared machine
        per = float(np.median(ts))
        print(f"  streaming {meth:10s} median {per * 1e3:.3f} ms/frame (mean {ts.mean() * 1e3:.3f}), "
              f"lag {sf.lag} frames, max |streaming - batch| {diff:.1e} m"
              + ("  <= 0.2 ms ok" if per <= 2e-4 else "  > 0.2 ms"))


def bench_paper_estimator() -> None:
    """Measure first: R_ii - mean R_ij at Kinect depths with a small bias between sensors."""
    print("== the paper's variance estimate vs pairwise differences (static joint, 3 sensors, 3000 frames)")
    rng = np.random.default_rng(0)
    stds = np.array([0.01, 0.02, 0.03])
    true = 3 * stds**2
    for centre, bias_cm in (((0, 0, 0), 0.0), ((0, 0, 2.5), 0.0), ((0, 0, 2.5), 0.5), ((0, 0, 2.5), 1.0)):
        x = np.zeros((3000, 3, 1, 3)) + np.asarray(centre, float)
        x += stds[None, :, None, None] * rng.standard_normal(x.shape)
        x[:, 0, :, 2] += bias_cm / 100
        x[:, 2, :, 2] -= bias_cm / 100
        valid = np.ones(x.shape[:3], bool)
        paper, nf = m.awf_paper_variances(x, valid, 1e-12)
        whole = PairwiseVarianceParams(window_frames=3000, centered=True, shrink_samples=0.0)
        pair, _ = m.pairwise_variances(x, valid, whole, 1e-12)  # the estimator itself, without the shrinkage
        ep = paper[-1, :, 0] / true
        ek = pair[1500, :, 0] / true
        print(f"  centre z={centre[2]:.1f} m, bias +-{bias_cm:.1f} cm: paper/true = {np.array2string(ep, precision=2)}"
              f" (floored {nf}), pairwise/true = {np.array2string(ek, precision=2)}")


def _sim_sessions(seeds: list[int], duration: float) -> list[tuple[int, dict, np.ndarray]]:
    from kinlog.adapters.simulate import SimConfig, simulate
    from kinlog.errors import StageError
    from kinlog.metrics.truth import truth_in_frame
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import CleanParams, clean_session

    out = []
    for seed in seeds:
        sim = simulate(SimConfig(duration_s=duration, seed=seed))
        cl = clean_session(sim.raws, CleanParams())
        try:
            al = align_session({s: r.skeletons for s, r in cl.items()}, AlignParams())
        except StageError as err:
            print(f"  seed {seed}: align failed ({err}); skipped")
            continue
        ref = al.reference
        out.append((seed, al.aligned, truth_in_frame(sim.truth, ref, al.aligned[ref].t_ns, ref)))
    return out


def bench_accuracy(seeds: list[int], duration: float) -> None:
    from kinlog.metrics.truth import coverage, joint_errors, rms

    print(f"== accuracy vs truth: simulate -> clean -> align -> fuse, {duration:.0f} s sessions, default faults")
    sessions = _sim_sessions(seeds, duration)
    variants = {m_: FuseParams(method=m_, sensor="kinect3") for m_ in METHODS}
    kp = PairwiseVarianceParams()
    variants["kinlog centred var window"] = replace(FuseParams(), pairwise_variance=replace(kp, centered=True))
    variants["kinlog no shrinkage"] = replace(FuseParams(), pairwise_variance=replace(kp, shrink_samples=0.0))
    variants["kinlog r per class (fixed)"] = replace(FuseParams(),
                                                     pairwise_variance=replace(kp, cv=replace(kp.cv, r_source="class")))
    variants["kinlog no pelvis bone"] = replace(FuseParams(),
                                                pairwise_variance=replace(kp, cv=replace(kp.cv, pelvis=False)))
    variants["kinlog round 1 (none of 3)"] = replace(FuseParams(), pairwise_variance=replace(
        kp, shrink_samples=0.0, cv=replace(kp.cv, r_source="class", pelvis=False)))
    variants["kinlog cv, no bone proj."] = replace(FuseParams(),
                                                   pairwise_variance=replace(kp, cv=replace(kp.cv, bones=False)))
    variants["kinlog no smoother"] = replace(FuseParams(), pairwise_variance=replace(kp, smoother="none"))
    variants["kinlog old (SG9, centred)"] = replace(FuseParams(), pairwise_variance=replace(
        kp, smoother="savgol", centered=True, shrink_samples=0.0))
    variants["kinlog no cross-view"] = replace(FuseParams(), consensus=replace(FuseParams().consensus, enabled=False))
    res: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    best_single = []
    oracle = []
    for seed, al, tru in sessions:
        # bound for any per-frame weighting: inverse of each sensor-joint's TRUE mean squared error
        st = stack(al)
        err2 = np.sum((st.x - tru[:, None]) ** 2, axis=-1)
        ok_t = st.valid & np.isfinite(err2)  # truth is NaN outside its time span
        mse = np.nanmean(np.where(ok_t, err2, np.nan), axis=0)
        fo, _, _ = m.combine(st.x, ok_t, np.broadcast_to(1.0 / np.where(np.isfinite(mse), mse, np.inf), st.valid.shape))
        ok = np.isfinite(fo).all(axis=-1) & np.isfinite(tru).all(axis=-1)
        oracle.append(float(np.sqrt(np.mean(np.sum((fo - tru) ** 2, axis=-1)[ok]))))
        singles = []
        for s in al:
            r = fuse(al, FuseParams(method="single", sensor=s)).fused
            singles.append(rms(joint_errors(r, tru)))
        best_single.append(min(singles))
        line = [f"  seed {seed}: best single {min(singles) * 100:.2f} cm"]
        for k, p in variants.items():
            r = fuse(al, p).fused
            res[k].append((rms(joint_errors(r, tru)), coverage(r)))
            if k in METHODS:
                line.append(f"{k} {res[k][-1][0] * 100:.2f}")
        print(", ".join(line))
    if not sessions:
        return
    avg = np.array([e for e, _ in res["average"]])
    bs = np.array(best_single)
    orc = np.array(oracle)
    print(f"  oracle per-frame weights (true per sensor-joint MSE, no smoothing): {orc.mean() * 100:.2f} cm, "
          f"{np.mean(orc / avg):.2f}x average")
    print("  method                       RMSE cm (mean)  /average  /best single  coverage")
    for k in variants:
        e = np.array([x for x, _ in res[k]])
        c = np.array([x for _, x in res[k]])
        print(f"  {k:28s} {e.mean() * 100:6.2f}       {np.mean(e / avg):6.3f}  {np.mean(e / bs):6.3f}      "
              f"{c.mean():.4f}  (per seed /avg max {np.max(e / avg):.3f}, /single max {np.max(e / bs):.3f})")
    bench_decomposition(sessions)


def _classes() -> dict[str, list[int]]:
    from kinlog.joints import KINECT_V2
    from kinlog.stages.fuse.smoother import CLASSES, joint_classes

    cls = joint_classes(KINECT_V2.joints)
    return {c: np.nonzero(cls == i)[0].tolist() for i, c in enumerate(CLASSES)} | {"all": list(range(25))}


def bench_decomposition(sessions: list) -> None:
    """Where the error is: per joint class, the mean squared error split into the per-joint
    time-mean (bias: calibration / view bias, which no smoothing removes) and the fluctuation
    (these two add up); the fluctuation's parts slower and faster than a 15-frame moving average
    (not orthogonal); the share from joint-frames > 10 cm."""
    print("== error decomposition (cm^2 per joint-frame, mean over sessions): total = bias + fluctuation;"
          " slow/fast = the fluctuation split by a 15-frame moving average (not additive)")
    rows: dict[str, dict[str, list[np.ndarray]]] = {}
    for _, al, tru in sessions:
        for name, p in (("average", FuseParams(method="average")), ("kinlog", FuseParams())):
            e = fuse(al, p).fused.positions - tru
            ok = np.isfinite(e).all(axis=-1)
            for c, idx in _classes().items():
                ee, oo = e[:, idx], ok[:, idx]
                ez = np.where(oo[..., None], ee, 0.0)
                b = ez.sum(0) / np.maximum(oo.sum(0), 1)[:, None]
                fl = np.where(oo[..., None], ee - b, 0.0)
                cs = np.concatenate([np.zeros((1, *fl.shape[1:])), np.cumsum(fl, 0)])
                cn = np.concatenate([np.zeros((1, oo.shape[1])), np.cumsum(oo, 0)])
                f = fl.shape[0]
                lo, hi = np.clip(np.arange(f) - 7, 0, f), np.clip(np.arange(f) + 8, 0, f)
                slow = (cs[hi] - cs[lo]) / np.maximum(cn[hi] - cn[lo], 1)[..., None]
                fast = np.where(oo[..., None], fl - slow, 0.0)
                slow = np.where(oo[..., None], slow, 0.0)
                n = max(int(oo.sum()), 1)
                d = np.sqrt(np.sum(ez**2, -1))
                rows.setdefault(name, {}).setdefault(c, []).append(1e4 * np.array([
                    np.sum(ez**2) / n, np.sum(oo.sum(0)[:, None] * b**2) / n, np.sum(slow**2) / n,
                    np.sum(fast**2) / n, np.sum(np.where(d > 0.1, d**2, 0.0)) / n]))
    for name, per in rows.items():
        print(f"  {name}")
        for c, v in per.items():
            t, b, sl, fa, big = np.mean(v, 0)
            print(f"    {c:6s} RMSE {np.sqrt(t):5.2f} cm: total {t:5.2f} = bias {b:5.2f} + fluct. {t - b:5.2f};"
                  f" slow {sl:5.2f}, fast {fa:5.2f}  (> 10 cm: {big:4.2f})")


def bench_synthetic(seeds: list[int]) -> None:
    print("== accuracy on the synthetic mix (kinlog.testing.aligned.default_mix), 900 frames")
    rows: dict[str, list[float]] = {k: [] for k in METHODS}
    for seed in seeds:
        ss = synth_session(default_mix(5), n_frames=900, seed=seed)
        for k in METHODS:
            rows[k].append(rmse(fuse(ss.aligned, FuseParams(method=k, sensor="kinect3")).fused, ss.truth))
    for k, v in rows.items():
        print(f"  {k:10s} {np.mean(v) * 100:.2f} cm")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="speed and the estimator demo only")
    ap.add_argument("--seeds", default="0,1,2,3,4,5")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args(argv)
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    bench_speed(a.repeats)
    bench_paper_estimator()
    if a.quick:
        return
    seeds = [int(s) for s in a.seeds.split(",")]
    bench_synthetic(seeds)
    bench_accuracy(seeds, a.duration)


if __name__ == "__main__":
    main()
