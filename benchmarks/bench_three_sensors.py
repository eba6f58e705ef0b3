"""Few-sensor rigs: the fused accuracy of kinlog against RO+AF (the average of the cleaned data)
on simulated 3-sensor rigs, against the truth and leave-one-sensor-out, and the cleaner's
precision / recall with the cross-view pass (the two-others rule of a 3-sensor rig).

    python benchmarks/bench_three_sensors.py [--sensors 3] [--seeds 40 41 42 43] [--duration 30]
    python benchmarks/bench_three_sensors.py --duration 2 --seeds 0 1 2 3 4 5 6 7   # the NTU clip's length

Each session: simulate (``RigConfig.paper(n)``, all faults) -> clean -> align -> clean with the
cross-view pass -> align -> fuse ``kinlog`` and ``average``. Sessions shorter than 5 s (too short
for the clock search) are simulated with exact host clocks and aligned without it, as
``pipelines/ntu.toml`` does for the index-aligned NTU clips. Targets (issue 14): truth RMSE
<= 0.85x RO+AF's; the LOO ratio is printed beside it (the held-out sensor's own error stays in
it, so it sits closer to 1). ``--two-others`` sets ``[clean.cross_view] two_others``.
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import replace

import numpy as np
from _common import verdict


def session(seed: int, n_sensors: int, duration: float, two_others: str | None) -> dict | None:
    """Figures of one simulated session, or None when align refuses it."""
    from bench_clean import score

    from kinlog.adapters.simulate import FaultConfig, SimConfig, simulate
    from kinlog.adapters.simulate.config import RigConfig
    from kinlog.errors import StageError
    from kinlog.metrics.loo import leave_one_out
    from kinlog.metrics.truth import joint_errors, rms, truth_in_frame
    from kinlog.stages.align import AlignParams, align_session
    from kinlog.stages.clean import CleanParams, clean_session, cross_view_pass
    from kinlog.stages.fuse import FuseParams, fuse

    short = duration < 5.0
    faults = FaultConfig.from_names("all,-clock") if short else FaultConfig()
    sim = simulate(SimConfig(duration_s=duration, seed=seed, rig=RigConfig.paper(n_sensors), faults=faults))
    ap = AlignParams(reference=sim.reference)
    if short:
        ap = replace(ap, timesync=replace(ap.timesync, enabled=False),
                     rigid=replace(ap.rigid, max_rotation_std_deg=1.0))
    cp = CleanParams()
    if two_others is not None:
        cp = replace(cp, cross_view=replace(cp.cross_view, two_others=two_others))
    first = clean_session(sim.raws, cp)
    try:
        al1 = align_session({s: r.skeletons for s, r in first.items()}, ap)
        res, _ = cross_view_pass(first, al1.calibrations, cp.cross_view)
        al = align_session({s: r.skeletons for s, r in res.items()}, ap)
    except StageError as err:
        print(f"  seed {seed}: align failed ({err}); skipped")
        return None
    tru = truth_in_frame(sim.truth, sim.reference, al.aligned[sim.reference].t_ns, sim.reference)
    out = {}
    for name, p in (("kinlog", FuseParams()), ("average", FuseParams(method="average"))):
        out[name] = (rms(joint_errors(fuse(al.aligned, p).fused, tru)),
                     leave_one_out(al.aligned, lambda rest, p=p: fuse(rest, p).fused).rmse_m)
    out["pr_first"] = score(sim, first)[:2]
    out["pr_cv"] = score(sim, res)[:2]
    out["rules"] = {}
    for r in res.values():
        for k, v in r.summary.get("cross_view", {}).get("rules", {}).items():
            acc = out["rules"].setdefault(k, [0, 0])
            acc[0] += v["decided"]
            acc[1] += v["calls"]
    return out


def main(quick: bool = False) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensors", type=int, default=3)
    ap.add_argument("--seeds", type=int, nargs="*", default=[40, 41, 42, 43])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--two-others", default=None, choices=["evidence", "small_rigs", "off"])
    a = ap.parse_args()
    seeds = a.seeds[:1] if quick else a.seeds
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    print(f"== {a.sensors} sensors, {a.duration:g} s sessions, seeds {seeds}, all faults"
          + (f", two_others = {a.two_others}" if a.two_others else ""))
    rows = []
    for seed in seeds:
        o = session(seed, a.sensors, a.duration, a.two_others)
        if o is None:
            continue
        (kt, kl), (at, al) = o["kinlog"], o["average"]
        rows.append((kt / at, kl / al, kt, at, kl, al, *o["pr_first"], *o["pr_cv"]))
        print(f"  seed {seed}: truth RMSE kinlog {kt * 100:.2f} / RO+AF {at * 100:.2f} cm = {kt / at:.3f}; "
              f"LOO {kl * 100:.2f} / {al * 100:.2f} cm = {kl / al:.3f}; clean P/R {o['pr_cv'][0]:.3f}/"
              f"{o['pr_cv'][1]:.3f} (first pass {o['pr_first'][0]:.3f}/{o['pr_first'][1]:.3f}); rules "
              + ", ".join(f"{k} {d}/{c}" for k, (d, c) in o["rules"].items() if d))
    if not rows:
        return []
    r = np.array(rows)
    m = r.mean(axis=0)
    print(f"  mean: truth ratio {m[0]:.3f} (max {r[:, 0].max():.3f}) {verdict(m[0], 0.85)}; LOO ratio {m[1]:.3f}; "
          f"truth {m[2] * 100:.2f} / {m[3] * 100:.2f} cm, LOO {m[4] * 100:.2f} / {m[5] * 100:.2f} cm; "
          f"clean P/R {m[8]:.3f}/{m[9]:.3f} (first pass {m[6]:.3f}/{m[7]:.3f})")
    return [{"bench": "three_sensors", "case": f"{a.sensors} sensors {a.duration:g} s truth / RO+AF", "ratio": m[0],
             "target": 0.85, "ok": bool(m[0] <= 0.85)},
            {"bench": "three_sensors", "case": f"{a.sensors} sensors {a.duration:g} s LOO / RO+AF", "ratio": m[1]}]


if __name__ == "__main__":
    main()
