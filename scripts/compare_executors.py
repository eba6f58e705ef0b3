"""Run one pipeline over the same simulated archive on local processes and on a local Dask
cluster, and check the two archive summaries agree (issue 9's acceptance check).

    python scripts/compare_executors.py [--sessions 20] [--seconds 50] [--workers 2] [--out DIR]

Prints the per-method means and exits 1 if the summaries (timings aside) differ by more than
1e-9 anywhere.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in ("timing", "seconds", "archive", "executor")}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _diff(a, b, path="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _diff(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if abs(a - b) <= 1e-9 * max(1.0, abs(a)) else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=50.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    from dask.distributed import LocalCluster

    from kinlog.adapters.simulate import SimConfig
    from kinlog.pipeline.batch import run_batch
    from kinlog.pipeline.config import load_pipeline
    from kinlog.tasks.simulate import run_simulate

    root = args.out or Path(tempfile.mkdtemp(prefix="kinlog-executors-"))
    local, dask_dir = root / "local", root / "dask"
    for i in range(args.sessions):
        run_simulate(SimConfig(duration_s=args.seconds, seed=100 + i), local / f"subject{i:02d}" / "raw.mcap")
    shutil.copytree(local, dask_dir)
    pipe = load_pipeline(Path(__file__).resolve().parents[1] / "pipelines" / "default.toml")

    t = time.perf_counter()
    run_batch(pipe, local, workers=args.workers)
    t_local = time.perf_counter() - t
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        t = time.perf_counter()
        run_batch(pipe, dask_dir, scheduler=cl.scheduler_address)
        t_dask = time.perf_counter() - t
    sa = json.loads((local / "summary.json").read_text())
    sb = json.loads((dask_dir / "summary.json").read_text())
    diffs = _diff(_strip(sa), _strip(sb))
    failed = {k: [s for s, d in x.get("sessions", {}).items() if d.get("status") != "ok"]
              for k, x in (("local", sa), ("dask", sb))}
    print(f"{args.sessions} sessions x {args.seconds:g} s: local processes {t_local:.1f} s, Dask {t_dask:.1f} s; "
          f"failed sessions: local {failed['local']}, dask {failed['dask']}")
    print(json.dumps({k: sa[k] for k in sa if k in ("methods", "claims")}, indent=1)[:6000])
    print("summaries agree" if not diffs else "DIFFER:\n" + "\n".join(diffs[:40]))
    return 0 if not diffs else 1


if __name__ == "__main__":
    sys.exit(main())
