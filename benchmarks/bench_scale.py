"""Where a run stands against the bare MCAP floor, and how the report scales with session length.

Cases (issue 18 targets), all measured in one run of this script:

1. on a 50 s 5-sensor simulated session: the bare floor (the ``mcap`` reader +
   ``mcap_protobuf``'s ``DecoderFactory`` reading every message of ``raw.mcap``, and the
   ``mcap_protobuf`` writer writing the same, pre-decoded messages), then ``run_session`` with
   ``pipelines/default.toml`` (rerun logs and report on), ``pipelines/paper.toml`` (the same)
   and the default with rerun logs and report off. Each is printed as CPU seconds
   (``time.process_time``, what a shared machine's load does not inflate), wall seconds and
   its ratio to the floor's CPU. The runs are in this process after an untimed warm-up run,
   so module imports are not counted (``bench_startup.py`` measures those). Targets: default
   <= 4x, paper <= 3x, default without rerun logs and report <= 2x.
2. the report alone (figures and ``report.rrd`` on) of sessions of ``--minutes`` (default 1, 5
   and 20 minutes), each in a fresh interpreter after the stages ran (once, untimed): CPU and
   wall seconds and the child's peak RSS (``VmHWM``), and the stages' own CPU and peak
   RSS in another child. A straight line through the two longest sessions gives the 1-hour
   projection (targets: the report <= 10 s, the whole run <= 60 s and <= 1.5 GB).

    nice -n 10 python benchmarks/bench_scale.py                 # everything (~10 min CPU)
    nice -n 10 python benchmarks/bench_scale.py --minutes 1 5   # shorter sessions only
    nice -n 10 python benchmarks/bench_scale.py --no-lengths    # case 1 only

The simulated sessions are cached under ``benchmarks/results/`` (git-ignored).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
REPO = HERE.parent
CACHE = HERE / "results"

from _common import table  # noqa: E402 - beside this file (sys.path above)
from bench_pipeline import clear_outputs, simulate_session  # noqa: E402

TARGETS = {"default": 4.0, "paper": 3.0, "default, no rrd, no report": 2.0}
REPORT_HOUR_TARGET_S = 10.0
HOUR_TARGET_S = 60.0
HOUR_TARGET_MB = 1536.0


def _clock() -> tuple[float, float]:
    return time.process_time(), time.perf_counter()


def floor(raw: Path) -> dict[str, float]:
    """CPU and wall seconds of the bare read of every message of ``raw`` plus the bare write of them."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    from mcap_protobuf.writer import Writer

    c0, w0 = _clock()
    with open(raw, "rb") as fh:
        items = [(c.topic, d, m.log_time) for _s, c, m, d in
                 make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=False)]
    c1 = time.process_time()
    folder = Path(tempfile.mkdtemp())
    with open(folder / "bare.mcap", "wb") as fh:
        w = Writer(fh)
        for topic, msg, t in items:
            w.write_message(topic, msg, log_time=t, publish_time=t)
        w.finish()
    c2, w2 = _clock()
    shutil.rmtree(folder)
    return {"cpu": c2 - c0, "wall": w2 - w0, "read_cpu": c1 - c0, "write_cpu": c2 - c1, "messages": len(items)}


def _pipelines() -> dict[str, tuple[object, bool]]:
    """case name -> (pipeline, rerun logs on)."""
    from kinlog.pipeline import load_pipeline

    default = load_pipeline(REPO / "pipelines" / "default.toml")
    bare = dataclasses.replace(default, report=dataclasses.replace(default.report, enabled=False))
    return {"default": (default, True), "paper": (load_pipeline(REPO / "pipelines" / "paper.toml"), True),
            "default, no rrd, no report": (bare, False)}


def bench_ratios(seconds: float, repeat: int) -> list[dict]:
    from kinlog.pipeline import run_session

    session = CACHE / f"scale-{seconds:g}s"
    simulate_session(str(session), 1001, seconds)
    clear_outputs(session)
    cases = _pipelines()
    run_session(cases["default"][0], session, force=True, rrd=True)  # warm-up: imports, caches of code
    fl = min((floor(session / "raw.mcap") for _ in range(max(repeat, 3))), key=lambda f: f["cpu"])
    rows = [_show({"case": f"floor: bare read + write of raw.mcap ({fl['messages']} messages)", "cpu": fl["cpu"],
                   "wall": fl["wall"], "ratio": 1.0, "target": "-", "ok": None,
                   "note": f"read {fl['read_cpu']:.2f} s + write {fl['write_cpu']:.2f} s CPU"})]
    for name, (pl, rrd) in cases.items():
        best: tuple[float, float, dict] | None = None
        for _ in range(repeat):
            clear_outputs(session)
            c0, w0 = _clock()
            run = run_session(pl, session, force=True, rrd=rrd)
            c1, w1 = _clock()
            if best is None or c1 - c0 < best[0]:
                best = (c1 - c0, w1 - w0, {s.stage: round(s.seconds, 2) for s in run.stages})
        assert best is not None
        ratio = best[0] / fl["cpu"]
        rows.append(_show({"case": f"run {name} ({seconds:g} s, 5 sensors)", "cpu": best[0], "wall": best[1],
                           "ratio": ratio, "target": f"<= {TARGETS[name]:g}x", "ok": ratio <= TARGETS[name],
                           "note": f"steps wall s {best[2]}"}))
    return rows


# --- the report against session length ------------------------------------------------------

CHILD = """
import json, resource, sys, time
from pathlib import Path
session, what = Path(sys.argv[1]), sys.argv[2]
c0, w0 = time.process_time(), time.perf_counter()
if what == "report":
    from kinlog.report import write_report
    write_report(session, figures=True, rrd=True, pipeline="default")
else:
    import dataclasses
    from kinlog.pipeline import load_pipeline, run_session
    pl = load_pipeline(sys.argv[3])
    pl = dataclasses.replace(pl, report=dataclasses.replace(pl.report, enabled=False))
    run_session(pl, session, force=True, rrd=True)
# VmHWM, not ru_maxrss: a forked child's ru_maxrss starts at its parent's RSS and survives exec
hwm = [int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:")]
print(json.dumps({"cpu": time.process_time() - c0, "wall": time.perf_counter() - w0,
                  "rss_mb": (hwm[0] if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024}))
"""


def _child(session: Path, what: str) -> dict[str, float]:
    env = dict(os.environ, RERUN_ANALYTICS="false")
    out = subprocess.run([sys.executable, "-c", CHILD, str(session), what, str(REPO / "pipelines" / "default.toml")],
                         capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{what} of {session} failed: {(out.stderr.strip().splitlines() or ['?'])[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_lengths(minutes: list[float]) -> list[dict]:
    rows, points = [], []
    for m in minutes:
        session = CACHE / f"scale-{m:g}min"
        simulate_session(str(session), 7, m * 60.0)
        clear_outputs(session)
        st = _child(session, "stages")
        rep = _child(session, "report")
        points.append((m, st, rep))
        rows.append(_show({"case": f"{m:g}-minute session: stages (rrd on)", "cpu": st["cpu"], "wall": st["wall"],
                           "target": "-", "ok": None, "note": f"peak RSS {st['rss_mb']:.0f} MB"}))
        rows.append(_show({"case": f"{m:g}-minute session: report (figures, rrd)", "cpu": rep["cpu"],
                           "wall": rep["wall"], "target": "-", "ok": None, "note": f"peak RSS {rep['rss_mb']:.0f} MB"}))
    if len(points) >= 2:
        (m1, s1, r1), (m2, s2, r2) = points[-2], points[-1]

        def hour(a: float, b: float) -> float:
            return b + (b - a) / (m2 - m1) * (60.0 - m2)

        rep_h = hour(r1["cpu"], r2["cpu"])
        run_h = hour(s1["cpu"] + r1["cpu"], s2["cpu"] + r2["cpu"])
        rss_h = hour(max(s1["rss_mb"], r1["rss_mb"]), max(s2["rss_mb"], r2["rss_mb"]))
        rows.append({"case": "1 hour, projected (line through the two longest)", "cpu": rep_h, "wall": float("nan"),
                     "target": f"report <= {REPORT_HOUR_TARGET_S:g} s", "ok": rep_h <= REPORT_HOUR_TARGET_S,
                     "note": f"whole run {run_h:.0f} s CPU (target <= {HOUR_TARGET_S:g} s), peak RSS {rss_h:.0f} MB "
                             f"(target <= {HOUR_TARGET_MB:g} MB); a projection, not a measurement"})
    return rows


def _show(row: dict) -> dict:
    """Print one measured row at once (a long run's figures survive an interrupted run)."""
    print(f"{row['case']}: {row['cpu']:.2f} s CPU, {row['wall']:.2f} s wall"
          + (f", {row['ratio']:.2f}x the floor" if "ratio" in row else "") + f"; {row.get('note', '')}", flush=True)
    return row


def main(seconds: float = 50.0, repeat: int = 1, minutes: tuple[float, ...] = (1.0, 5.0, 20.0),
         lengths: bool = True, quick: bool = False) -> list[dict]:
    os.environ.setdefault("RERUN_ANALYTICS", "false")
    if quick:
        minutes = tuple(m for m in minutes if m <= 5.0)
    rows = bench_ratios(seconds, repeat)
    if lengths and minutes:
        rows += bench_lengths(sorted(minutes))
    print(table([(r["case"], f"{r['cpu']:.2f} s", f"{r['wall']:.2f} s",
                  f"{r['ratio']:.2f}x" if "ratio" in r else "-", r["target"],
                  {True: "ok", False: "MISSED", None: "-"}[r["ok"]], r.get("note", "")) for r in rows],
                ("case", "CPU", "wall", "ratio (CPU)", "target", "result", "note")))
    return [dict(r, bench="scale", seconds=r["cpu"]) for r in rows]


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="kinlog: a run against the bare floor, the report against length")
    ap.add_argument("--seconds", type=float, default=50.0, help="length of the ratio session (default 50 s)")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each case (the best CPU is kept)")
    ap.add_argument("--minutes", type=float, nargs="*", default=[1.0, 5.0, 20.0])
    ap.add_argument("--no-lengths", action="store_true", help="only the ratios of the 50 s session")
    a = ap.parse_args()
    main(a.seconds, a.repeat, tuple(a.minutes), not a.no_lengths)
