"""Clock-search benchmark: how many short sessions stop at the clock search, and how far the
clocks that come out are from the truth, with host clocks roughly synchronised (the
simulator's NTP-like 1-90 ms offsets) and with every sensor's clock minutes apart.

    python benchmarks/bench_clocks.py [--quick] [--sessions 100] [--first-seed 300] [--modes host far]

Sessions: the paper rig, every simulator fault, durations spread evenly over 20-60 s, seeds
``first_seed ..``; each goes through the per-sensor clean and ``align_session`` (the whole
align stage: clocks, chaining, mirrors, fits). Modes:

- ``host``: the simulated host clocks as they are;
- ``far``: each sensor's timestamps shifted by its own random 30-400 s (either sign) on
  top, as device clocks that start at each camera's power-on or PCs without NTP.

Targets (issues 14 and 19): 0 sessions stop; every clock within 5 ms of the truth (60 s
sessions: bench_align's max 4.1 ms) and within its own stated error (|error| / std <= 3.5).
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import warnings  # noqa: E402

import numpy as np  # noqa: E402

from kinlog.errors import StageError  # noqa: E402
from kinlog.stages.align import AlignParams, align_session  # noqa: E402

REF = "kinect3"
Z_MAX = 3.5  # |error| / stated std beyond this: the stated error is not honest


def _session(seed: int, duration: float):
    from kinlog.adapters.simulate import SimConfig, simulate
    from kinlog.stages.clean import clean_session
    from kinlog.stages.clean.params import CleanParams

    sim = simulate(SimConfig(duration_s=duration, seed=seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cl = clean_session(sim.raws, CleanParams())
    return sim.truth, {s: r.skeletons for s, r in cl.items()}


def _shifts(seed: int, sensors: list[str]) -> dict[str, int]:
    """Per-sensor clock shifts (ns): 30-400 s of either sign, on a common 500 s base."""
    rng = np.random.default_rng(10_000 + seed)
    return {s: int((500.0 + rng.choice([-1.0, 1.0]) * rng.uniform(30.0, 400.0)) * 1e9) for s in sensors}


def run(seeds: list[int], durations: list[float], mode: str, params: AlignParams) -> dict:
    errors, zs, stops, per_dur = [], [], [], {}
    for seed, dur in zip(seeds, durations, strict=True):
        truth, clean = _session(seed, dur)
        shift = _shifts(seed, sorted(clean)) if mode == "far" else dict.fromkeys(clean, 0)
        clean = {s: sk.with_(t_ns=sk.t_ns + shift[s]) for s, sk in clean.items()}
        try:
            res = align_session(clean, params)
        except StageError as err:
            stops.append((seed, dur, str(err)[:160]))
            continue
        for s, cal in res.calibrations.items():
            if s == REF:
                continue
            tt = truth.true_t_ns[s][0]
            true = (truth.clock_offset_ns[s] - truth.clock_offset_ns[REF]
                    + (truth.clock_drift[s] - truth.clock_drift[REF]) * tt + shift[s] - shift[REF])
            err_ms = (cal.clock_offset_ns - true) / 1e6
            errors.append(err_ms)
            zs.append(abs(err_ms) / max(cal.clock_offset_std_ns / 1e6, 1e-9))
            per_dur.setdefault(dur, []).append(abs(err_ms))
    e = np.abs(np.array(errors)) if errors else np.zeros(0)
    z = np.array(zs)
    return {"n": len(seeds), "stops": stops, "abs_err_ms": e, "z": z, "per_dur": per_dur}


def report(mode: str, r: dict) -> list[dict]:
    e, z = r["abs_err_ms"], r["z"]
    print(f"clocks ({mode}): {r['n']} sessions, {len(r['stops'])} stopped; {e.size} sensor clocks")
    for seed, dur, msg in r["stops"]:
        print(f"  stop: seed {seed} ({dur:.0f} s): {msg}")
    if e.size:
        q = np.percentile(e, [50, 90, 99])
        print(f"  |error| ms: median {q[0]:.2f}, 90th {q[1]:.2f}, 99th {q[2]:.2f}, max {e.max():.2f}; "
              f"> 5 ms: {(e > 5).sum()}, > 20 ms (an alias): {(e > 20).sum()}")
        qz = np.percentile(z, [50, 90])
        print(f"  |error| / stated std: median {qz[0]:.2f}, 90th {qz[1]:.2f}, max {z.max():.2f}; "
              f"> {Z_MAX}: {(z > Z_MAX).sum()}")
        bins: dict[int, list[float]] = {}
        for d, v in r["per_dur"].items():
            bins.setdefault(min(int(d // 10) * 10, 50), []).extend(v)
        for lo in sorted(bins):
            v = np.array(bins[lo])
            hi = lo + 10 if lo < 50 else 60
            print(f"    {lo}-{hi} s sessions: max {v.max():.2f} ms, median {np.median(v):.2f} ms over {v.size} clocks")
    return [
        {"bench": "clocks", "case": f"{mode}: sessions stopped at the clock search of {r['n']}",
         "ratio": float(len(r["stops"])), "target": 0.0, "ok": not r["stops"]},
        {"bench": "clocks", "case": f"{mode}: clocks > {Z_MAX} stated std off",
         "ratio": float((z > Z_MAX).sum()), "target": 0.0, "ok": not (z > Z_MAX).any()},
        {"bench": "clocks", "case": f"{mode}: max clock error ms", "ratio": float(e.max()) if e.size else float("nan")},
    ]


def main(quick: bool = False, sessions: int | None = None, first_seed: int = 300,
         modes: list[str] | None = None) -> list[dict]:
    n = sessions or (10 if quick else 100)
    seeds = list(range(first_seed, first_seed + n))
    durations = [20.0 + 40.0 * i / max(n - 1, 1) for i in range(n)]
    durations = [float(round(d)) for d in durations]
    rows: list[dict] = []
    for mode in modes or ["host", "far"]:
        rows += report(mode, run(seeds, durations, mode, AlignParams()))
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sessions", type=int)
    ap.add_argument("--first-seed", type=int, default=300)
    ap.add_argument("--modes", nargs="*", choices=["host", "far"])
    args = ap.parse_args()
    main(quick=args.quick, sessions=args.sessions, first_seed=args.first_seed, modes=args.modes)
