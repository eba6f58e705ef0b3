"""Align-stage benchmark: accuracy against the simulator's truth on the paper's 5-sensor rig
(several seeds, all faults and all faults but the per-joint view bias), the rig-calibration
reuse check, and speed.

    python benchmarks/bench_align.py [--quick] [--seeds 0 1 2 3 4] [--duration 60] [--long-minutes 10]

Targets (issue 5): rotation <= 0.5 deg and translation <= 1 cm per sensor, clock offset error
<= 5 ms, every mirrored sensor detected, per-frame leg swaps recall >= 0.9 (union with what
clean corrected), a session's calibration applied to another session of the same rig gives
the same fused (here: plain mean) result within 1 mm RMS. "body err" is the RMS displacement
of the true joints under the transform error, i.e. what the fusion sees.
"""

from __future__ import annotations

import argparse
import os
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import warnings  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from kinlog.stages.align import AlignParams, align_session  # noqa: E402
from kinlog.stages.align.calibfile import dump_calibration, parse_calibration  # noqa: E402
from kinlog.types import Correction, Fault  # noqa: E402

REF = "kinect3"


def _session(seed: int, duration: float, faults: str, passthrough: bool = False):
    from kinlog.adapters.simulate import FaultConfig, SimConfig, simulate
    from kinlog.stages.clean import clean_session
    from kinlog.stages.clean.params import CleanParams

    sim = simulate(SimConfig(duration_s=duration, seed=seed, faults=FaultConfig.from_names(faults)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cl = clean_session(sim.raws, CleanParams.passthrough() if passthrough else CleanParams())
    return sim, {s: r.skeletons for s, r in cl.items()}


def _mean(res) -> np.ndarray:
    st = np.stack([np.where(a.valid[..., None], a.positions, np.nan) for a in res.aligned.values()])
    n = np.isfinite(st).all(axis=3).sum(axis=0)
    return np.where((n > 0)[..., None], np.nansum(st, axis=0) / np.maximum(n, 1)[..., None], np.nan)


def accuracy(seeds: list[int], duration: float, faults: str, passthrough: bool = False) -> dict:
    rot, trans, body, clock, mirror_ok, recall_num, recall_den, false_pos, n_frames = [], [], [], [], [], 0, 0, 0, 0
    rot_std, pos_std = [], []
    for seed in seeds:
        sim, clean = _session(seed, duration, faults, passthrough)
        tr = sim.truth
        res = align_session(clean, AlignParams())
        mirrored = {s for s, c in res.calibrations.items() if c.mirrored}
        true_m = {s for s in clean if (tr.faults[s] & Fault.MIRRORED).any()}
        mirror_ok.append(mirrored == true_m)
        world_ref = tr.poses[REF].inverse().apply(tr.world)
        pts = world_ref.reshape(-1, 3)[:: 7]
        for s, cal in res.calibrations.items():
            truth = ((tr.faults[s] & Fault.LEG_SWAP) != 0).any(axis=1)
            final = ((clean[s].correction & Correction.LEG_SWAP) != 0) ^ res.leg_swaps[s]
            recall_num += int(final[truth].sum())
            recall_den += int(truth.sum())
            false_pos += int(final[~truth].sum())
            n_frames += int(truth.size)
            if s == REF:
                continue
            true = tr.poses[REF].inverse().compose(tr.poses[s])
            rot.append(np.degrees(Rotation.from_matrix(true.rotation.T @ cal.transform.rotation).magnitude()))
            trans.append(np.linalg.norm(true.translation - cal.transform.translation))
            rot_std.append(cal.extra.get("posterior_rotation_std_deg", float("nan")))
            pos_std.append(cal.extra.get("position_std_m", float("nan")))
            moved = cal.transform.apply(true.inverse().apply(pts))
            body.append(float(np.sqrt(np.nanmean(np.sum((moved - pts) ** 2, axis=1)))))
            off = (tr.clock_offset_ns[s] - tr.clock_offset_ns[REF]
                   + (tr.clock_drift[s] - tr.clock_drift[REF]) * tr.true_t_ns[s][0])
            clock.append(abs(cal.clock_offset_ns - off) / 1e6)
    return {"rot_max": max(rot), "rot_med": float(np.median(rot)), "trans_max": max(trans) * 100,
            "trans_med": float(np.median(trans)) * 100, "body_max": max(body) * 1000,
            "body_med": float(np.median(body)) * 1000, "clock_max": max(clock), "clock_med": float(np.median(clock)),
            "mirrors_ok": all(mirror_ok), "recall": recall_num / max(recall_den, 1), "n_swaps": recall_den,
            "false_pos_rate": false_pos / max(n_frames - recall_den, 1),
            "rot_std_med": float(np.nanmedian(rot_std)), "pos_std_med": float(np.nanmedian(pos_std)) * 100,
            "rot_z_med": float(np.nanmedian(np.array(rot) / np.array(rot_std))),
            "pos_z_med": float(np.nanmedian(np.array(trans) / np.array(pos_std)))}


def reuse(pairs: list[tuple[int, int]], duration: float, faults: str) -> list[float]:
    out = []
    for a, b in pairs:
        _, ca = _session(a, duration, faults)
        cals = parse_calibration(dump_calibration(align_session(ca, AlignParams()).calibrations, REF), "rig.json")
        _, cb = _session(b, duration, faults)
        own = align_session(cb, AlignParams())
        reused = align_session(cb, AlignParams(), calibrations=cals)
        d = np.linalg.norm(_mean(own) - _mean(reused), axis=2)
        out.append(float(np.sqrt(np.nanmean(d ** 2))) * 1000)
    return out


def speed(duration: float) -> tuple[float, float]:
    _, clean = _session(0, duration, "all")
    best = float("inf")
    for _ in range(3):
        t0 = time.process_time()
        align_session(clean, AlignParams())
        best = min(best, time.process_time() - t0)
    return best, duration / best


def scaling(minutes: float) -> tuple[float, float, float]:
    """(CPU s, traced peak MB, CPU s per hour extrapolated) of align_session on a long session."""
    import tracemalloc

    _, clean = _session(0, minutes * 60.0, "all")
    t0 = time.process_time()
    align_session(clean, AlignParams())
    sec = time.process_time() - t0
    tracemalloc.start()
    align_session(clean, AlignParams())
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return sec, peak, sec * 60.0 / minutes


def calibrated(duration: float) -> tuple[float, float]:
    """CPU s of re-aligning a session with its own calibrations, estimating vs taking the clocks."""
    _, clean = _session(0, duration, "all")
    cals = align_session(clean, AlignParams()).calibrations
    out = []
    for use in (False, True):
        t0 = time.process_time()
        align_session(clean, AlignParams(), calibrations=cals, use_calibration_clocks=use)
        out.append(time.process_time() - t0)
    return out[0], out[1]


def main(quick: bool = False, seeds: list[int] | None = None, duration: float | None = None,
         long_minutes: float | None = None) -> list[dict]:
    seeds = seeds or ([0, 1] if quick else [0, 1, 2, 3, 4])
    duration = duration or (30.0 if quick else 60.0)
    rows = []
    print(f"align accuracy: paper rig, seeds {seeds}, {duration:.0f} s sessions")
    for faults, passthrough in (("all", False), ("all,-bias", False), ("all", True)):
        a = accuracy(seeds, duration, faults, passthrough)
        label = faults + (" (passthrough clean)" if passthrough else "")
        print(f"  {label:28s} rot max {a['rot_max']:.2f} / med {a['rot_med']:.2f} deg | "
              f"trans max {a['trans_max']:.1f} / med {a['trans_med']:.1f} cm | "
              f"body err max {a['body_max']:.1f} / med {a['body_med']:.1f} mm | clock max "
              f"{a['clock_max']:.1f} / med {a['clock_med']:.1f} ms | mirrors {'ok' if a['mirrors_ok'] else 'WRONG'} | "
              f"leg-swap recall {a['recall']:.3f} of {a['n_swaps']} (false+ {a['false_pos_rate'] * 100:.2f}%)")
        print(f"  {'':28s} the fit's own standard errors: rotation {a['rot_std_med']:.2f} deg, position "
              f"{a['pos_std_med']:.1f} cm (median); error / std: rotation {a['rot_z_med']:.2f}, position "
              f"{a['pos_z_med']:.2f} (median; ~1 = honest)")
        rows += [
            {"bench": "align", "case": f"{label}: max rotation error deg", "ratio": a["rot_max"], "target": 0.5,
             "ok": a["rot_max"] <= 0.5},
            {"bench": "align", "case": f"{label}: max translation error cm", "ratio": a["trans_max"], "target": 1.0,
             "ok": a["trans_max"] <= 1.0},
            {"bench": "align", "case": f"{label}: max clock offset error ms", "ratio": a["clock_max"], "target": 5.0,
             "ok": a["clock_max"] <= 5.0},
            {"bench": "align", "case": f"{label}: mirrored sensors all detected", "ok": a["mirrors_ok"]},
            {"bench": "align", "case": f"{label}: leg-swap recall", "ratio": a["recall"], "target": 0.9,
             "ok": a["recall"] >= 0.9},
        ]
    pairs = [(seeds[i], seeds[i] + 100) for i in range(min(len(seeds), 3))]
    for faults in ("all", "all,-bias"):
        r = reuse(pairs, duration, faults)
        print(f"  reuse {faults:10s}: calibration of seed A on seed B, fused-mean RMS difference "
              + ", ".join(f"{v:.2f}" for v in r) + " mm")
        rows.append({"bench": "align", "case": f"reuse ({faults}): max fused RMS diff mm", "ratio": max(r),
                     "target": 1.0, "ok": max(r) <= 1.0})
    sec, rt = speed(duration)
    print(f"align speed: {sec:.2f} s CPU for a {duration:.0f} s 5-sensor session ({rt:.0f}x real time)")
    rows.append({"bench": "align", "case": f"align_session {duration:.0f} s, 5 sensors", "seconds": sec, "ratio": rt})
    est, given = calibrated(duration)
    print(f"align with the session's own calibrations: {est:.2f} s estimating the clocks, {given:.2f} s "
          f"with use_calibration_clocks")
    rows.append({"bench": "align", "case": "re-align with own calibrations and clocks", "seconds": given,
                 "ratio": est / max(given, 1e-9)})
    minutes = long_minutes if long_minutes is not None else (0.0 if quick else 10.0)
    if minutes > 0:
        sec_l, peak, per_hour = scaling(minutes)
        print(f"align scaling: {minutes:.0f} min 5-sensor session {sec_l:.1f} s CPU, traced peak {peak:.0f} MB; "
              f"linear extrapolation to 1 h: {per_hour:.0f} s, {peak * 60 / minutes:.0f} MB")
        rows.append({"bench": "align", "case": f"align_session {minutes:.0f} min (x{60 / minutes:.0f} = 1 h)",
                     "seconds": sec_l, "ratio": per_hour, "peak_mb": peak})
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="*")
    ap.add_argument("--duration", type=float)
    ap.add_argument("--long-minutes", type=float, help="scaling check on a session this long (default 10; 0 = off)")
    args = ap.parse_args()
    main(quick=args.quick, seeds=args.seeds, duration=args.duration, long_minutes=args.long_minutes)
