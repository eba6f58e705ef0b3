"""How fast the CLI starts: ``kinlog --help`` and a no-op ``kinlog run`` (every step up to date).

Targets (issue 18): ``kinlog --help`` <= 0.3 s wall, a no-op re-run of
``kinlog run pipelines/default.toml SESSION/`` <= 0.5 s wall. Each command runs ``--repeat``
times in a fresh interpreter after one warm-up run (which also writes the bytecode caches:
``PYTHONDONTWRITEBYTECODE`` is dropped for the children, as an installed package has its
``.pyc`` files); printed are the best wall time, the best CPU time (user + system of the child,
``RUSAGE_CHILDREN``: what a shared machine's load does not inflate), the modules the command
imports and which heavy ones among them (scipy, rerun, sklearn, matplotlib, kinlog's tasks).

    python benchmarks/bench_startup.py              # a 20 s simulated session, cached
    python benchmarks/bench_startup.py --repeat 10
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
REPO = HERE.parent
CACHE = HERE / "results"
HELP_TARGET_S = 0.3
NOOP_TARGET_S = 0.5
HEAVY = ("scipy", "rerun", "sklearn", "matplotlib", "kinlog.tasks", "kinlog.viz", "kinlog.report")

from _common import table  # noqa: E402

# runs the CLI's main() in this interpreter, then reports what it imported (stderr, last line)
PROBE = f"HEAVY = {HEAVY!r}\n" + """
import atexit, json, sys
def _report():
    heavy = sorted({h for h in HEAVY for m in sys.modules if m == h or m.startswith(h + '.')})
    print(json.dumps({"modules": len(sys.modules), "heavy": heavy}), file=sys.stderr)
atexit.register(_report)
sys.argv = ["kinlog", *sys.argv[1:]]
from kinlog.cli.main import main
main()
"""


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["RERUN_ANALYTICS"] = "false"
    return env


def measure(args: list[str], repeat: int) -> dict:
    """Best wall and CPU seconds of ``kinlog ARGS`` over ``repeat`` fresh runs (after a warm-up)."""
    cmd = [sys.executable, "-c", PROBE, *args]
    walls, cpus, info = [], [], {}
    for i in range(repeat + 1):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        out = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=REPO)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if out.returncode != 0:
            raise SystemExit(f"kinlog {' '.join(args)} failed: {out.stderr.strip()[-500:]}")
        info = json.loads(out.stderr.strip().splitlines()[-1])
        if i:  # the first run is the warm-up
            walls.append(wall)
            cpus.append((r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime))
    return {"wall": min(walls), "wall_median": sorted(walls)[len(walls) // 2], "cpu": min(cpus), **info}


def session() -> Path:
    """A cached 20 s simulated session with every step run once (so a re-run is a no-op)."""
    from bench_pipeline import simulate_session

    sdir = CACHE / "startup-20s"
    simulate_session(str(sdir), 11, 20.0)
    if not (sdir / "report.json").exists():
        subprocess.run([sys.executable, "-m", "kinlog.cli", "run", "pipelines/default.toml", str(sdir)],
                       check=True, cwd=REPO, env=_env(), capture_output=True)
    return sdir


def main(repeat: int = 5) -> list[dict]:
    sdir = session()
    cases = [("kinlog --help", ["--help"], HELP_TARGET_S),
             ("kinlog run (no-op)", ["run", "pipelines/default.toml", str(sdir)], NOOP_TARGET_S)]
    load = os.getloadavg()[0]
    rows = []
    for name, args, target in cases:
        m = measure(args, repeat)
        rows.append({"bench": "startup", "case": name, "seconds": m["wall"], "cpu": m["cpu"],
                     "modules": m["modules"], "heavy": m["heavy"], "target": target, "ok": m["wall"] <= target,
                     "wall_median": m["wall_median"]})
    print(f"best of {repeat} runs after a warm-up; load average (1 min) {load:.1f} -> {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs")
    print(table([(r["case"], f"{r['seconds']:.3f} s", f"{r['wall_median']:.3f} s", f"{r['cpu']:.3f} s",
                  str(r["modules"]), ", ".join(r["heavy"]) or "none", f"<= {r['target']:g} s wall",
                  "ok" if r["ok"] else "MISSED") for r in rows],
                ("command", "wall (best)", "wall (median)", "CPU (best)", "modules", "heavy modules", "target",
                 "result")))
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="kinlog start-up times")
    ap.add_argument("--repeat", type=int, default=5)
    main(ap.parse_args().repeat)
