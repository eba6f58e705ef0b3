"""``kinlog run default S/ --jobs 1`` against ``--jobs 2``: wall time, CPU, and the quiet-machine projection.

Each run is ``kinlog run default S --force --jobs N`` in a fresh interpreter (imports counted,
as a user runs it; rerun logs and report on) over a cached 5-sensor simulated session (50 s,
seed 1001 as bench_scale's ratios, or ``--minutes M``: bench_scale's M-minute session, seed 7).
The jobs alternate (1, 2, 1, 2, ...) so that a change of the machine's load hits both alike.
Printed per jobs: the median wall time, the CPU time of the runner and of its worker processes
(``RUSAGE_CHILDREN``), their sum against ``--jobs 1``'s (above 1: the work the workers add:
their own imports, pickling the series they hand back), each step's CPU seconds (run.json),
and peak memory (the runner's VmHWM, the largest worker's ru_maxrss).

The machine may be shared, so the wall-time ratio can mislead. Beside it: the projected wall
time of a quiet machine, where CPU is the only cost: the runner's CPU outside the steps (its
start-up and the decisions between steps), plus the steps' CPU seconds scheduled as
``kinlog.pipeline.parallel`` schedules them (its dependencies and priorities) on N cores.

    nice -n 10 python benchmarks/bench_jobs.py                  # 50 s session, 2 rounds
    nice -n 10 python benchmarks/bench_jobs.py --minutes 20 --repeat 1
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
REPO = HERE.parent
CACHE = HERE / "results"

from _common import table  # noqa: E402 - beside this file (sys.path above)
from bench_pipeline import clear_outputs, simulate_session  # noqa: E402

CHILD = """
import json, resource, sys, time
c0, w0 = time.process_time(), time.perf_counter()
out, session, jobs = sys.argv[1], sys.argv[2], sys.argv[3]
sys.argv = ["kinlog", "run", "default", session, "--force", "--jobs", jobs]
from kinlog.cli.main import main
code = 0
try:
    main()
except SystemExit as ex:
    code = ex.code if isinstance(ex.code, int) else int(ex.code is not None)
ch = resource.getrusage(resource.RUSAGE_CHILDREN)
hwm = [int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:")]
with open(out, "w") as fh:
    json.dump({"cpu": time.process_time() - c0, "children_cpu": ch.ru_utime + ch.ru_stime,
               "wall": time.perf_counter() - w0, "code": code, "rss_mb": hwm[0] / 1024 if hwm else float("nan"),
               "child_rss_mb": ch.ru_maxrss / 1024}, fh)
sys.exit(code)
"""


def session_for(seconds: float, minutes: float | None) -> Path:
    """The cached session (simulated on first use)."""
    if minutes:
        session = CACHE / f"scale-{minutes:g}min"
        simulate_session(str(session), 7, minutes * 60.0)
    else:
        session = CACHE / f"scale-{seconds:g}s"
        simulate_session(str(session), 1001, seconds)
    return session


def run_once(session: Path, jobs: int) -> dict:
    """One ``kinlog run`` in a fresh interpreter; its figures and run.json's steps."""
    clear_outputs(session)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "res.json"
        env = dict(os.environ, RERUN_ANALYTICS="false", COLUMNS="200")
        proc = subprocess.run([sys.executable, "-c", CHILD, str(out), str(session), str(jobs)],
                              capture_output=True, text=True, env=env, check=False)
        if proc.returncode != 0 or not out.is_file():
            raise SystemExit(f"kinlog run --jobs {jobs} failed: {proc.stderr.strip()[-2000:]}")
        res = json.loads(out.read_text())
    stages = json.loads((session / "run.json").read_text())["last_run"]["stages"]
    res["steps"] = {s["stage"]: {"wall": s["seconds"], "cpu": s.get("cpu_seconds", 0.0)} for s in stages}
    res["total_cpu"] = res["cpu"] + res["children_cpu"]
    return res


def projected_wall(steps_cpu: dict[str, float], jobs: int) -> float:
    """The wall time of the steps on ``jobs`` otherwise idle cores: each step takes its CPU
    seconds, steps start as ``kinlog.pipeline.parallel`` starts them (dependencies, priority)."""
    from kinlog.pipeline import load_pipeline
    from kinlog.pipeline.parallel import dependencies, heights
    from kinlog.pipeline.steps import build_steps

    steps = build_steps(load_pipeline(REPO / "pipelines" / "default.toml"))
    deps = dependencies(steps)
    h = heights(deps)
    order = sorted(range(len(steps)), key=lambda i: (-h[i], i))
    done: dict[int, float] = {}  # step -> when it ends
    running: dict[int, float] = {}
    now = 0.0
    while len(done) < len(steps):
        for i in order:
            if len(running) >= jobs:
                break
            if i not in done and i not in running and all(d in done for d in deps[i]):
                running[i] = now + steps_cpu.get(steps[i].name, 0.0)
        i = min(running, key=lambda k: running[k])
        now = running.pop(i)
        done[i] = now
    return now


def main(seconds: float = 50.0, minutes: float | None = None, repeat: int = 2, jobs: tuple[int, ...] = (1, 2)) -> None:
    session = session_for(seconds, minutes)
    what = f"{minutes:g}-minute" if minutes else f"{seconds:g} s"
    load0 = os.getloadavg()[0]
    runs: dict[int, list[dict]] = {j: [] for j in jobs}
    for _ in range(repeat):
        for j in jobs:
            r = run_once(session, j)
            runs[j].append(r)
            print(f"jobs {j}: {r['wall']:.2f} s wall, {r['cpu']:.2f} + {r['children_cpu']:.2f} s CPU "
                  f"(runner + workers); steps {json.dumps({k: v['cpu'] for k, v in r['steps'].items()})}",
                  flush=True)
    base = runs[jobs[0]]
    base_wall = statistics.median(r["wall"] for r in base)
    base_cpu = statistics.median(r["total_cpu"] for r in base)
    rows = []
    for j, rs in runs.items():
        wall = statistics.median(r["wall"] for r in rs)
        cpu = statistics.median(r["total_cpu"] for r in rs)
        best = min(rs, key=lambda r: r["total_cpu"])
        steps_cpu = {k: v["cpu"] for k, v in best["steps"].items()}
        outside = best["total_cpu"] - sum(steps_cpu.values())  # start-up, decisions, a worker's fork/pickling
        quiet = outside + projected_wall(steps_cpu, j)
        rows.append((f"--jobs {j}", f"{wall:.2f} s", f"{base_wall / wall:.2f}x", f"{cpu:.2f} s",
                     f"{cpu / base_cpu:.2f}x", f"{sum(steps_cpu.values()):.2f} s", f"{outside:.2f} s",
                     f"{quiet:.2f} s", f"{best['rss_mb']:.0f} / {best['child_rss_mb']:.0f} MB"))
    print(f"kinlog run default on a {what} 5-sensor session (rerun logs and report on, --force), "
          f"{repeat} round(s), {os.cpu_count()} CPUs, load {load0:.1f} -> {os.getloadavg()[0]:.1f}")
    print(table(rows, ("run", "wall (median)", "speed-up", "CPU (runner + workers)", "CPU vs jobs 1",
                       "steps' CPU", "CPU outside steps", "quiet-machine wall", "peak RSS runner / worker")))
    if len(rows) > 1:
        q = [float(r[7].split()[0]) for r in rows]
        print(f"projected speed-up on a quiet machine: {q[0] / q[-1]:.2f}x")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=50.0, help="length of the session (default 50 s)")
    ap.add_argument("--minutes", type=float, default=None, help="use bench_scale's M-minute session instead")
    ap.add_argument("--repeat", type=int, default=2, help="rounds of (jobs 1, jobs 2)")
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args()
    main(a.seconds, a.minutes, a.repeat, tuple(a.jobs))
