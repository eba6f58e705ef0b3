"""``run_batch`` with 1 worker against 2: the speed-up, and where the CPU time goes.

Each worker count runs in a fresh interpreter (as ``kinlog batch`` would: its imports count)
over the same cached archive of simulated sessions (default 8 x 20 s x 5 sensors, default
pipeline, rerun logs and report on, ``force``). Printed per worker count: wall time, CPU time
of the parent and of its worker processes (``RUSAGE_CHILDREN``), the CPU time of each session
(measured inside the worker) and the load average around the run.

The machine this runs on may be shared, so the wall-time ratio can mislead both ways (another
job's load slows one run more than the other). Two CPU-based figures go beside it:

- CPU overhead = total CPU (parent + workers) with 2 workers / with 1: above 1 is work the
  parallel run adds (start-up imports in each worker, threads fighting over the cores);
- projected speed-up = total CPU with 1 worker / the 2-worker run's critical path, that is
  the parent's CPU plus the busiest worker's CPU (its sessions plus its share of the start-up):
  the wall-time ratio on a quiet machine where CPU is the only cost.

    python benchmarks/bench_batch.py                   # 8 x 20 s sessions, 1 vs 2 workers
    python benchmarks/bench_batch.py --sessions 4 --seconds 10
    python benchmarks/bench_batch.py --sessions 20 --seconds 50 --workers 2   # the paper's workload

With one worker count (``--workers 2``) only that run is made: its wall time, CPU and the
critical path (parent + busiest worker + its share of the start-up), the wall time a quiet
machine would show; the paper's workload (20 x 50 s, 2 workers) has the target <= 20 s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
REPO = HERE.parent
CACHE = HERE / "results"
SPEEDUP_TARGET = 1.7
WORKLOAD_TARGET_S = 20.0  # the paper's workload, 20 x 50 s sessions on 2 workers (issue 18)

from _common import table  # noqa: E402


def archive(n: int, seconds: float) -> Path:
    """A cached archive of ``n`` simulated sessions of ``seconds`` each."""
    from bench_pipeline import simulate_session

    root = CACHE / f"batch-{n}x{seconds:g}s"
    jobs = [(str(root / f"subject{i + 1:02d}"), 2000 + i, seconds) for i in range(n)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        list(pool.map(simulate_session, *zip(*jobs, strict=True)))
    return root


def _child(root: str, workers: int) -> None:
    """In a fresh interpreter: one ``run_batch`` over ``root``; prints one JSON line."""
    t0, c0 = time.perf_counter(), time.process_time()
    load0 = os.getloadavg()[0]
    from bench_pipeline import clear_outputs

    from kinlog.pipeline import load_pipeline, run_batch

    for s in Path(root).iterdir():
        if s.is_dir():
            clear_outputs(s)
    ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    summary = run_batch(load_pipeline(REPO / "pipelines" / "default.toml"), root, workers=workers, rrd=True,
                        force=True)
    ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(json.dumps({
        "wall": time.perf_counter() - t0, "parent_cpu": time.process_time() - c0,
        "workers_cpu": (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime),
        "sessions": [{k: r.get(k) for k in ("name", "cpu_seconds", "worker")} for r in summary.sessions],
        "failed": summary.failed, "load": [load0, os.getloadavg()[0]],
    }))


def run(root: Path, workers: int) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(root), str(workers)]
    # bytecode caches as an installed package has them (a worker's imports are part of the cost)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["RERUN_ANALYTICS"] = "false"
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    per_worker: dict[int, float] = defaultdict(float)
    for s in res["sessions"]:
        per_worker[s["worker"]] += s["cpu_seconds"] or 0.0
    res["per_worker"] = dict(per_worker)
    res["total_cpu"] = res["parent_cpu"] + res["workers_cpu"]
    # CPU in the workers outside their sessions: start-up imports, pickling, shutdown
    res["startup_cpu"] = res["workers_cpu"] - sum(per_worker.values()) if workers > 1 else 0.0
    return res


def critical_path(r: dict) -> float:
    """CPU seconds on the busiest worker's path: the parent, that worker's sessions and its
    share of the workers' start-up (the wall time where CPU is the only cost)."""
    n_workers = max(len(r["per_worker"]), 1)
    return r["parent_cpu"] + max(r["per_worker"].values(), default=0.0) + r["startup_cpu"] / n_workers


def main(n: int = 8, seconds: float = 20.0, workers: tuple[int, ...] = (1, 2)) -> list[dict]:
    root = archive(n, seconds)
    runs = {w: run(root, w) for w in workers}
    rows = []
    for w, r in runs.items():
        sess = sorted(s["cpu_seconds"] or 0.0 for s in r["sessions"])
        rows.append((f"{w} worker{'s' if w > 1 else ''}", f"{r['wall']:.1f} s", f"{r['parent_cpu']:.1f} s",
                     f"{r['workers_cpu']:.1f} s", f"{r['total_cpu']:.1f} s", f"{sess[len(sess) // 2]:.2f} s",
                     f"{r['startup_cpu']:.1f} s", f"{critical_path(r):.1f} s",
                     f"{r['load'][0]:.1f} -> {r['load'][1]:.1f}", ", ".join(r["failed"]) or "-"))
    print(f"{n} sessions x {seconds:g} s x 5 sensors, default pipeline, rerun logs and report on; "
          f"{os.cpu_count()} CPUs")
    print(table(rows, ("run", "wall", "parent CPU", "workers CPU", "total CPU", "session CPU median",
                       "worker start-up CPU", "critical path CPU", "load avg (1 min)", "failed")))
    if set(workers) != {1, 2}:
        target = WORKLOAD_TARGET_S * (n / 20) * (seconds / 50)  # the paper's workload's target, scaled
        for w, r in runs.items():
            print(f"{w} workers: wall {r['wall']:.1f} s, critical path {critical_path(r):.1f} s CPU "
                  f"(target <= {target:g} s wall on 2 cores)")
        return [{"bench": "batch", "case": f"batch {n} x {seconds:g} s, {w} workers", "seconds": r["wall"],
                 "critical_path": critical_path(r), "ok": r["wall"] <= target} for w, r in runs.items()]
    one, two = runs[1], runs[2]
    overhead = two["total_cpu"] / one["total_cpu"]
    critical = critical_path(two)
    projected = one["total_cpu"] / critical
    ratio = one["wall"] / two["wall"]
    print(f"wall-time speed-up 2 vs 1 workers: {ratio:.2f}x (target >= {SPEEDUP_TARGET:g}x; shared machine, "
          f"see the load)")
    print(f"CPU overhead of 2 workers: {overhead:.2f}x the 1-worker CPU; projected quiet-machine speed-up "
          f"{projected:.2f}x (1-worker CPU {one['total_cpu']:.1f} s / 2-worker critical path {critical:.1f} s)")
    return [{"bench": "batch", "case": f"batch {n} x {seconds:g} s, 2 vs 1 workers", "ratio": ratio,
             "projected": projected, "cpu_overhead": overhead, "ok": ratio >= SPEEDUP_TARGET}]


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="kinlog batch: 1 vs 2 workers")
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to run (default 1 2)")
    ap.add_argument("--child", nargs=2, metavar=("ARCHIVE", "WORKERS"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child[0], int(a.child[1]))
    else:
        main(a.sessions, a.seconds, tuple(a.workers))
