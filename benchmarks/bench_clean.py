"""Clean-stage benchmark: speed on a 5-sensor 1500-frame session, and accuracy on simulated
sessions with truth (several seeds and fault mixes), default vs the paper's configuration, and
the default followed by the cross-view pass ("default+cv": a first-pass align's calibrations,
then ``cross_view_pass``).

    python benchmarks/bench_clean.py [--accuracy-only | --speed-only] [--seeds 0 1 2] [--duration 30]

Speed: the whole stage (``clean_session``) and its clustering, against a plain batched numpy
K-means over all 125 (sensor, joint) series (k-means++ + Lloyd, the same code path without
the rules), and against scikit-learn's KMeans in a per-series loop (same initial centres).
Single-threaded BLAS is requested so that "one core" holds.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from kinlog.joints import KINECT_V2 as JS  # noqa: E402
from kinlog.stages.clean import CleanParams, clean_session  # noqa: E402
from kinlog.stages.clean.kmeans import kmeans_batched, kmeanspp_init  # noqa: E402
from kinlog.types import Correction, Reason  # noqa: E402

CLOCK = time.process_time  # CPU time of this process: the shared machine's load does not count


def _best(fn, repeat: int = 5) -> float:
    """Best of ``repeat`` runs, seconds of CPU time (``--wall`` for wall-clock time)."""
    t = []
    for _ in range(repeat):
        t0 = CLOCK()
        fn()
        t.append(CLOCK() - t0)
    return min(t)


def speed() -> list[dict]:
    from kinlog.adapters.simulate import SimConfig, simulate

    sim = simulate(SimConfig(duration_s=50.0, seed=0))  # 1500 frames at 30 Hz, 5 sensors
    raws = sim.raws
    n = {s: r.n_frames for s, r in raws.items()}
    print(f"session: {len(raws)} sensors, frames {n}")
    p = CleanParams()
    stage = _best(lambda: clean_session(raws, p))
    paper = _best(lambda: clean_session(raws, CleanParams.paper()))
    # the clustering input: every (sensor, joint) series as the stage builds it
    from kinlog.stages.clean.subject import select_subject, subject_arrays

    xs = []
    for r in raws.values():
        pos, _ = subject_arrays(r, select_subject(r, p.subject))
        x = np.full((25, max(n.values()), 3), np.nan)
        x[:, : r.n_frames] = pos.transpose(1, 0, 2)
        xs.append(x)
    x = np.concatenate(xs)
    mask = np.isfinite(x).all(axis=2)
    k = p.kmeans.k
    plain = _best(lambda: kmeans_batched(x, mask, k, seed=0, tol=p.kmeans.tol_m, float32=p.kmeans.float32))
    plain64 = _best(lambda: kmeans_batched(x, mask, k, seed=0, tol=p.kmeans.tol_m))
    from kinlog.stages.clean import _cluster_all, _prepare  # noqa: PLC0415 (internal on purpose)

    preps = [_prepare(r, p) for r in raws.values()]
    reasons = [pp.reason.copy() for pp in preps]

    def clustering() -> None:
        for pp, r0 in zip(preps, reasons, strict=True):
            pp.reason[:] = r0
        _cluster_all(preps, p)

    clus = _best(clustering)
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import cross_view_pass

    first = clean_session(raws, p)
    al = align_session({s: r.skeletons for s, r in first.items()}, AlignParams())
    cv = _best(lambda: cross_view_pass(first, al.calibrations, p.cross_view), repeat=3)
    print(f"whole stage, default params : {stage * 1e3:7.1f} ms  (target <= 250 ms)")
    print(f"whole stage, paper params   : {paper * 1e3:7.1f} ms")
    print(f"stage clustering + rules    : {clus * 1e3:7.1f} ms")
    print(f"cross-view pass (2nd pass)  : {cv * 1e3:7.1f} ms  (after a first align; separate from the target)")
    print(f"plain batched numpy K-means : {plain * 1e3:7.1f} ms  (125 series, K={k})")
    print(f"ratio clustering / plain    : {clus / plain:7.2f}  (target <= 1.5)")
    print(f"plain K-means, float64 only : {plain64 * 1e3:7.1f} ms  (exact scikit-learn fixed point)")
    rows = [
        {"bench": "clean", "case": "whole stage, default, 5x1500 frames (CPU s)", "seconds": stage,
         "target": "<= 0.25 s", "ok": stage <= 0.25},
        {"bench": "clean", "case": "whole stage, paper (CPU s)", "seconds": paper, "target": "<= 0.25 s",
         "ok": paper <= 0.25},
        {"bench": "clean", "case": "clustering + rules / plain batched K-means", "seconds": clus, "ratio": clus / plain,
         "target": "<= 1.5", "ok": clus / plain <= 1.5},
        {"bench": "clean", "case": "cross-view pass, 5x1500 frames (CPU s)", "seconds": cv},
    ]
    try:
        from sklearn.cluster import KMeans
    except ImportError:
        return rows
    init = kmeanspp_init(np.where(mask[:, :, None], x, 0.0), mask, k, np.random.default_rng(0))

    def sk_loop() -> None:
        for i in range(x.shape[0]):
            if mask[i].sum() >= k:
                KMeans(n_clusters=k, init=init[i], n_init=1, algorithm="lloyd").fit(x[i][mask[i]])

    skt = _best(sk_loop, repeat=2)
    print(f"scikit-learn per-series loop: {skt * 1e3:7.1f} ms  ({skt / plain:.1f}x the batched numpy K-means)")
    rows.append({"bench": "clean", "case": "scikit-learn KMeans per-series loop / batched", "seconds": skt,
                 "ratio": skt / plain})
    return rows


def score(sim, results, *, count_unusable: bool = False) -> tuple[float, float, float, float]:
    """(precision, recall, strict precision, strict recall) of the cleaner's outlier calls.

    Headline definition (``kinlog.metrics.truth.headline_outlier_score``): recall over the
    INJECTED gross outliers (GROSS and SPIKE|OCCLUDED_SNAP|OCCLUDED_DRIFT), precision with any
    > 10 cm error (GROSS) as positive; strict: GROSS both ways. Raw label order (leg swaps
    undone). Default scope: the joints the cleaner kept usable; ``count_unusable``: every
    reported joint-frame, an unusable joint counting as called in all its frames (the scope
    of the report's ``truth.outliers``).
    """
    from kinlog.metrics.truth import OutlierScore, headline_outlier_score, reasons_in_raw_labels, strict_outlier_score

    h, st = OutlierScore(0, 0, 0, 0), OutlierScore(0, 0, 0)
    for s, r in results.items():
        rs = reasons_in_raw_labels(r.skeletons)
        rep = np.isfinite(r.raw_positions).all(axis=2)
        if not count_unusable:
            rep &= ~r.unusable[None]
        h = h + headline_outlier_score(rs, sim.truth.faults[s], rep)
        st = st + strict_outlier_score(rs, sim.truth.faults[s], rep)
    return h.precision, h.recall, st.precision, st.recall


def recall_by_kind(sim, results, displaced=None) -> dict[str, tuple[int, int]]:
    """(hits, total) of the gross outliers by what made them (spike, snap, drift, plain noise),
    on the joints kept usable, raw label order; with ``displaced`` (sensor -> bool (n, J), the
    joint-frames whose injected displacement ALONE is > 10 cm: the GROSS label of the same
    session simulated without noise and bias), also "drift>10cm", the drift joint-frames among
    them, and "drift:<class>", the drift joint-frames by joint class (Thumb, HandTip, ...)."""
    from kinlog.metrics.truth import outlier_mask, reasons_in_raw_labels
    from kinlog.types import Fault

    kinds = {"spike": Fault.SPIKE, "snap": Fault.OCCLUDED_SNAP, "drift": Fault.OCCLUDED_DRIFT}
    out = {k: [0, 0] for k in (*kinds, "noise")}
    for s, r in results.items():
        f = sim.truth.faults[s]
        rep = np.isfinite(r.raw_positions).all(axis=2) & ~r.unusable[None]
        g = ((f & np.uint16(Fault.GROSS)) != 0) & rep
        called = outlier_mask(reasons_in_raw_labels(r.skeletons))
        other = g.copy()
        for k, bit in kinds.items():  # a joint-frame counts for its first cause in this order
            m = other & ((f & np.uint16(bit)) != 0)
            other &= ~m
            out[k][0] += int((m & called).sum())
            out[k][1] += int(m.sum())
            if k == "drift" and displaced is not None:
                big = m & displaced[s]
                v = out.setdefault("drift>10cm", [0, 0])
                v[0] += int((big & called).sum())
                v[1] += int(big.sum())
                for j, name in enumerate(JS.joints):
                    v = out.setdefault("drift:" + name.replace("Left", "").replace("Right", ""), [0, 0])
                    v[0] += int((m[:, j] & called[:, j]).sum())
                    v[1] += int(m[:, j].sum())
        out["noise"][0] += int((other & called).sum())
        out["noise"][1] += int(other.sum())
    return {k: (v[0], v[1]) for k, v in out.items()}


def spike_and_swap(sim, results) -> tuple[float, float, float]:
    """(recall of Fault.SPIKE joint-frames, precision and recall of leg-swap frames)."""
    from kinlog.adapters.simulate.labels import relabel_mask
    from kinlog.types import Fault

    hit = tot = stp = sfp = sfn = 0
    for s, r in results.items():
        spike = (sim.truth.faults[s] & np.uint16(Fault.SPIKE)) != 0
        sk = r.skeletons
        rej = sk.reason != Reason.OK
        sw = (sk.correction & Correction.LEG_SWAP) != 0
        rej[sw] = rej[sw][:, JS.leg_mirror]
        hit += int((spike & rej).sum())
        tot += int(spike.sum())
        true_swap, _ = relabel_mask(sim, s)
        stp += int((sw & true_swap).sum())
        sfp += int((sw & ~true_swap).sum())
        sfn += int((~sw & true_swap).sum())
    nan = float("nan")
    return (hit / tot if tot else nan, stp / (stp + sfp) if stp + sfp else nan,
            stp / (stp + sfn) if stp + sfn else nan)


MIXES = {
    "all": "all",
    "occlusion only": "noise,bias,occlusion",
    "spikes only": "noise,bias,spikes",
    "all,-occlusion": "all,-occlusion",
    "occlusion, no noise": "occlusion",
    "spikes, no noise": "spikes",
}


def accuracy(seeds: list[int], duration: float) -> list[dict]:
    from kinlog.adapters.simulate import FaultConfig, SimConfig, simulate
    from kinlog.errors import StageError
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import cross_view_pass

    configs = {"default": CleanParams(), "paper": CleanParams.paper()}
    # the cross-view pass over the default's first pass, with a first-pass align's calibrations
    derived = {"default+cv": "default"}
    print(f"accuracy, {duration:.0f} s sessions, seeds {seeds}; P = precision over GROSS, R = recall over "
          "injected GROSS (headline); sP/sR strict (GROSS both); 'usable' = joints kept usable, "
          "'all' = unusable joints counted as rejected")
    print(f"{'faults':20s} {'config':8s} {'P':>6s} {'R':>6s} {'sP':>6s} {'sR':>6s} {'P all':>6s} {'R all':>6s} "
          f"{'spikeR':>6s} {'swapP':>6s} {'swapR':>6s}  min over seeds P / R")
    rows = []
    for mix, spec in MIXES.items():
        acc: dict[str, list[tuple[float, ...]]] = {c: [] for c in (*configs, *derived)}
        kinds: dict[str, dict[str, list[int]]] = {c: {} for c in (*configs, *derived)}
        cv_cpu: list[float] = []
        for seed in seeds:
            sim = simulate(SimConfig(duration_s=duration, seed=seed, faults=FaultConfig.from_names(spec)))
            displaced = None
            if mix == "all":
                # the same session without noise and bias: its GROSS label is "the injected
                # displacement alone is > 10 cm" (every random stream is drawn either way)
                from kinlog.adapters.simulate.labels import gross_outlier_mask

                bare = simulate(SimConfig(duration_s=duration, seed=seed,
                                          faults=FaultConfig.from_names("all,-noise,-bias")))
                displaced = {s: gross_outlier_mask(bare, s) for s in sim.raws}
            results = {c: clean_session(sim.raws, p) for c, p in configs.items()}
            for c, base in derived.items():
                try:
                    al = align_session({s: r.skeletons for s, r in results[base].items()}, AlignParams())
                except StageError as err:
                    print(f"  {mix} seed {seed}: first-pass align failed ({err}); no cross-view figures")
                    continue
                t0 = CLOCK()
                results[c], _ = cross_view_pass(results[base], al.calibrations, configs[base].cross_view)
                cv_cpu.append(CLOCK() - t0)
            for c, res in results.items():
                acc[c].append((*score(sim, res), *score(sim, res, count_unusable=True)[:2], *spike_and_swap(sim, res)))
                if mix == "all":
                    for k, (h, t) in recall_by_kind(sim, res, displaced).items():
                        v = kinds[c].setdefault(k, [0, 0])
                        v[0] += h
                        v[1] += t
        for c, v in acc.items():
            if not v:
                continue
            a = np.array(v)
            with warnings.catch_warnings():
                # a column that is all NaN (e.g. no leg-swap frames in a mix) stays NaN, silently
                warnings.simplefilter("ignore", RuntimeWarning)
                m = np.nanmean(a, axis=0)
                lo = np.nanmin(a, axis=0)
            print(f"{mix:20s} {c:8s} {m[0]:6.3f} {m[1]:6.3f} {m[2]:6.3f} {m[3]:6.3f} {m[4]:6.3f} {m[5]:6.3f} "
                  f"{m[6]:6.3f} {m[7]:6.3f} {m[8]:6.3f}  {lo[0]:.3f} / {lo[1]:.3f}")
            rows.append({"bench": "clean", "case": f"accuracy {mix} {c}", "precision": m[0], "recall": m[1],
                         "strict_precision": m[2], "strict_recall": m[3]})
        if cv_cpu:
            print(f"  cross-view pass CPU time: {np.mean(cv_cpu):.3f} s per {duration:.0f} s session "
                  "(after the per-sensor pass and a first align; not part of the 0.25 s per-sensor target)")
        if mix == "all":
            for c in (*configs, *derived):
                print(f"  recall by cause ({c}, pooled over seeds): " + ", ".join(
                    f"{k} {h / t:.3f} (n={t})" if t else f"{k} - (n=0)" for k, (h, t) in kinds[c].items()
                    if not k.startswith("drift:")))
                print(f"  drift recall by joint class ({c}): " + ", ".join(
                    f"{k[6:]} {h / t:.2f} (n={t})" for k, (h, t) in kinds[c].items() if k.startswith("drift:") and t))
                rows.append({"bench": "clean", "case": f"recall by cause, all, {c}",
                             **{k: h / t for k, (h, t) in kinds[c].items() if t}})
    return rows


def main(quick: bool = False) -> list[dict]:
    """Print the figures; returns rows for benchmarks/run_all.py. ``quick``: one seed, 10 s."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--accuracy-only", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--wall", action="store_true", help="time with the wall clock instead of CPU time")
    a = ap.parse_args()
    global CLOCK
    if a.wall:
        CLOCK = time.perf_counter
    print(f"timing: {'wall clock' if a.wall else 'process CPU time'}, BLAS threads 1")
    rows: list[dict] = []
    if not a.accuracy_only:
        rows += speed()
    if not a.speed_only:
        rows += accuracy([a.seeds[0]] if quick else a.seeds, 10.0 if quick else a.duration)
    return rows


if __name__ == "__main__":
    main()
