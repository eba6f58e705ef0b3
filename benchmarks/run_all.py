"""Run every benchmark (``benchmarks/bench_*.py``, each exposing ``main()``) and print one table.

    python benchmarks/run_all.py              # everything
    python benchmarks/run_all.py io pipeline  # only bench_io.py and bench_pipeline.py
    python benchmarks/run_all.py --quick      # pass quick=True to the mains that accept it

A ``main()`` may return a list of rows ``{"bench", "case", "seconds", "ratio", "target", "ok"}``
(any key may be missing); a main that returns nothing still gets a row saying it ran.
The exit status is 1 when a benchmark crashed or a target was missed.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import math
import os
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
os.environ.setdefault("RERUN_ANALYTICS", "false")

from _common import table  # noqa: E402


def discover(only: list[str]) -> list[Path]:
    found = sorted(HERE.glob("bench_*.py"))
    if only:
        want = {o.removeprefix("bench_").removesuffix(".py") for o in only}
        found = [p for p in found if p.stem.removeprefix("bench_") in want]
    return found


def run_one(path: Path, quick: bool) -> tuple[list[dict], str | None, float]:
    t0 = time.perf_counter()
    saved_argv = sys.argv
    sys.argv = [str(path)]  # a main that parses the command line must not see run_all's arguments
    try:
        # imported under its own name (benchmarks/ is on sys.path), so worker processes can
        # unpickle the functions it hands them
        mod = importlib.import_module(path.stem)
        main = mod.main
        kwargs = {"quick": True} if quick and "quick" in inspect.signature(main).parameters else {}
        rows = main(**kwargs)
    except Exception:  # a crashing benchmark is reported in the table; the others still run
        return [], traceback.format_exc(limit=4), time.perf_counter() - t0
    except SystemExit as ex:  # a benchmark written as a script may exit
        if ex.code not in (0, None):
            return [], f"exited with {ex.code}", time.perf_counter() - t0
        rows = None
    finally:
        sys.argv = saved_argv
    return (rows if isinstance(rows, list) else []), None, time.perf_counter() - t0


def _fmt_s(v: object) -> str:
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        return "-"
    return f"{v * 1e3:.1f} ms" if v < 1 else f"{v:.2f} s"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("only", nargs="*", help="benchmark names (io, pipeline, clean, ...)")
    ap.add_argument("--quick", action="store_true", help="smaller cases where a benchmark supports it")
    args = ap.parse_args()
    rows: list[tuple[str, ...]] = []
    bad = False
    for path in discover(args.only):
        print(f"\n=== {path.name}", flush=True)
        results, error, dt = run_one(path, args.quick)
        name = path.stem.removeprefix("bench_")
        if error:
            bad = True
            print(error)
            rows.append((name, "CRASHED", "-", "-", "-", error.strip().splitlines()[-1][:60]))
            continue
        if not results:
            rows.append((name, "(see output)", _fmt_s(dt), "-", "-", "ran"))
        for r in results:
            ok = r.get("ok")
            bad |= ok is False
            ratio = r.get("ratio")
            rows.append((
                str(r.get("bench", name)), str(r.get("case", "")), _fmt_s(r.get("seconds")),
                f"{ratio:.2f}x" if isinstance(ratio, (int, float)) and math.isfinite(ratio) else "-",
                str(r.get("target", "-")), {True: "ok", False: "MISSED", None: "-"}[ok] + (
                    f" {r['note']}" if r.get("note") else ""),
            ))
    print("\n=== all benchmarks")
    print(table(rows, ("bench", "case", "time", "ratio", "target", "result")))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
