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
3. ``kinlog run default S/`` (the CLI as a user runs it: rerun logs and report on, imports
   counted) on 5-sensor sessions of ``--run-minutes`` (default 1, 5, 20 and 60 minutes), each
   in a fresh interpreter watched by this one (killed above ``--guard-mb``, default 6000 MB):
   CPU (the runner's and its ``--jobs`` workers', ``RUSAGE_CHILDREN``), wall and peak memory (the
   child's own ``VmHWM``, or the sampled PSS of it and its workers together when higher: the
   CLI's default is ``--jobs 2``), then how peak memory grows per
   session-minute between the lengths (flat when the stages work in time chunks) and the
   1-hour row against its targets (<= 60 s wall, <= 1.5 GB). The header prints each stage's
   ``chunk_s`` where the pipeline has one ("whole session" where it has none), so the same
   script measures the code before and after the stages were chunked.

    nice -n 10 python benchmarks/bench_scale.py                        # everything (the hour too)
    nice -n 10 python benchmarks/bench_scale.py --only ratios          # case 1 only
    nice -n 10 python benchmarks/bench_scale.py --only lengths --minutes 1 5
    nice -n 10 python benchmarks/bench_scale.py --only run --run-minutes 1 5    # not the hour
    nice -n 10 python benchmarks/bench_scale.py --only run --run-minutes 60     # the hour alone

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
from bench_pipeline import _watch, clear_outputs, simulate_session  # noqa: E402

TARGETS = {"default": 4.0, "paper": 3.0, "default, no rrd, no report": 2.0}
REPORT_HOUR_TARGET_S = 10.0
HOUR_TARGET_S = 60.0
HOUR_TARGET_MB = 1536.0
FLAT_MB_PER_MIN = 5.0  # peak RSS growing less than this per session-minute counts as flat
SECTIONS = ("ratios", "lengths", "run")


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
import json, os, resource, sys, time
from pathlib import Path
session, what = Path(sys.argv[1]), sys.argv[2]

def cpu():  # this process and its waited-for children (the chunked report's forked workers)
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system

c0, w0 = cpu(), time.perf_counter()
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
print(json.dumps({"cpu": cpu() - c0, "wall": time.perf_counter() - w0,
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


# --- `kinlog run default` against session length ---------------------------------------------

RUN_CHILD = """
import json, os, sys, time
c0, w0 = time.process_time(), time.perf_counter()
out, session = sys.argv[1], sys.argv[2]
sys.argv = ["kinlog", "run", "default", session, "--force"]
from kinlog.cli.main import main
code = 0
try:
    main()
except SystemExit as ex:
    code = ex.code if isinstance(ex.code, int) else int(ex.code is not None)
hwm = [int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:")]
import resource
ch = resource.getrusage(resource.RUSAGE_CHILDREN)  # the workers of --jobs 2 (kinlog.pipeline.parallel)
with open(out, "w") as fh:
    json.dump({"cpu": time.process_time() - c0 + ch.ru_utime + ch.ru_stime, "wall": time.perf_counter() - w0,
               "code": code, "rss_mb": hwm[0] / 1024 if hwm else float("nan")}, fh)
sys.exit(code)
"""


def chunk_settings() -> str:
    """Each stage's ``chunk_s`` in the shipped default pipeline, or "whole session" where the
    stage has none (the code before the stages were chunked)."""
    from kinlog.pipeline import load_pipeline

    pl = load_pipeline(REPO / "pipelines" / "default.toml")
    parts = []
    for stage in ("clean", "align", "fuse", "report"):
        value = getattr(getattr(pl, stage, None), "chunk_s", None)
        parts.append(f"{stage} {value:g} s" if isinstance(value, (int, float)) else f"{stage} whole session")
    return "chunk_s: " + ", ".join(parts)


def run_once(minutes: float, guard_mb: float) -> dict:
    """``kinlog run default`` on the cached ``minutes``-long session in a watched child."""
    session = CACHE / f"scale-{minutes:g}min"
    t_sim = simulate_session(str(session), 7, minutes * 60.0)
    clear_outputs(session)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.json"
        env = dict(os.environ, RERUN_ANALYTICS="false")
        t0 = time.perf_counter()
        code, _stdout, stderr, sampled, killed = _watch(
            [sys.executable, "-c", RUN_CHILD, str(out), str(session)], env, guard_mb)
        wall = time.perf_counter() - t0
        res = json.loads(out.read_text()) if out.is_file() else {}
    # the runner's own peak, or the sampled peak of it and its workers together (--jobs 2) when higher
    row = {"minutes": minutes, "cpu": res.get("cpu", float("nan")), "wall": res.get("wall", wall),
           "rss_mb": max(res.get("rss_mb", 0.0), sampled), "simulated_s": t_sim}
    if killed or code != 0:
        why = (f"killed at {sampled:.0f} MB RSS (guard {guard_mb:g} MB)" if killed else
               f"exit {code}: " + (stderr.strip().splitlines() or ["?"])[-1][:200])
        row.update(failed=f"{why} after {wall:.0f} s", rss_mb=max(sampled, row["rss_mb"] or 0.0))
    return row


def bench_run(minutes: list[float], guard_mb: float) -> list[dict]:
    print(f"kinlog run default, 5 sensors, rerun logs and report on; {chunk_settings()}", flush=True)
    points, rows = [], []
    for m in minutes:
        r = run_once(m, guard_mb)
        note = f"peak RSS {r['rss_mb']:.0f} MB" + (f"; FAILED: {r['failed']}" if "failed" in r else "")
        if r["simulated_s"]:
            note += f"; simulated in {r['simulated_s']:.0f} s (cached from now on)"
        ok = None
        target = "-"
        if m == 60.0:
            target = f"<= {HOUR_TARGET_S:g} s wall, <= {HOUR_TARGET_MB:g} MB"
            ok = "failed" not in r and r["wall"] <= HOUR_TARGET_S and r["rss_mb"] <= HOUR_TARGET_MB
        rows.append(_show({"case": f"kinlog run default, {m:g}-minute session", "cpu": r["cpu"], "wall": r["wall"],
                           "target": target, "ok": ok, "note": note}))
        if "failed" not in r:
            points.append(r)
    for a, b in zip(points, points[1:], strict=False):
        slope = (b["rss_mb"] - a["rss_mb"]) / (b["minutes"] - a["minutes"])
        flat = slope < FLAT_MB_PER_MIN
        rows.append({"case": f"peak RSS growth, {a['minutes']:g} -> {b['minutes']:g} min", "cpu": float("nan"),
                     "wall": float("nan"), "target": f"< {FLAT_MB_PER_MIN:g} MB/min (flat)",
                     "ok": flat if a["minutes"] >= 5.0 else None,
                     "note": f"{slope:.1f} MB per session-minute ({a['rss_mb']:.0f} -> {b['rss_mb']:.0f} MB); "
                             f"CPU {b['cpu'] / b['minutes']:.1f} s per session-minute at {b['minutes']:g} min"})
    return rows


def _show(row: dict) -> dict:
    """Print one measured row at once (a long run's figures survive an interrupted run)."""
    print(f"{row['case']}: {row['cpu']:.2f} s CPU, {row['wall']:.2f} s wall"
          + (f", {row['ratio']:.2f}x the floor" if "ratio" in row else "") + f"; {row.get('note', '')}", flush=True)
    return row


def main(seconds: float = 50.0, repeat: int = 1, minutes: tuple[float, ...] = (1.0, 5.0, 20.0),
         lengths: bool = True, quick: bool = False, only: tuple[str, ...] = SECTIONS,
         run_minutes: tuple[float, ...] = (1.0, 5.0, 20.0, 60.0), guard_mb: float = 6000.0) -> list[dict]:
    os.environ.setdefault("RERUN_ANALYTICS", "false")
    if quick:
        minutes = tuple(m for m in minutes if m <= 5.0)
        run_minutes = tuple(m for m in run_minutes if m <= 5.0)
    rows: list[dict] = []
    if "ratios" in only:
        rows += bench_ratios(seconds, repeat)
    if "lengths" in only and lengths and minutes:
        rows += bench_lengths(sorted(minutes))
    if "run" in only and lengths and run_minutes:
        rows += bench_run(sorted(run_minutes), guard_mb)
    print(table([(r["case"], _fmt(r["cpu"]), _fmt(r["wall"]),
                  f"{r['ratio']:.2f}x" if "ratio" in r else "-", r["target"],
                  {True: "ok", False: "MISSED", None: "-"}[r["ok"]], r.get("note", "")) for r in rows],
                ("case", "CPU", "wall", "ratio (CPU)", "target", "result", "note")))
    return [dict(r, bench="scale", seconds=r["cpu"]) for r in rows]


def _fmt(x: float) -> str:
    return "-" if x != x else f"{x:.2f} s"  # NaN: a derived row


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="kinlog: a run against the bare floor, the report against length")
    ap.add_argument("--seconds", type=float, default=50.0, help="length of the ratio session (default 50 s)")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each case (the best CPU is kept)")
    ap.add_argument("--minutes", type=float, nargs="*", default=[1.0, 5.0, 20.0],
                    help="session lengths of the stages/report section")
    ap.add_argument("--run-minutes", type=float, nargs="*", default=[1.0, 5.0, 20.0, 60.0],
                    help="session lengths of the `kinlog run default` section (60 = the 1-hour target)")
    ap.add_argument("--only", action="append", choices=SECTIONS,
                    help="run only this section (repeatable; default all)")
    ap.add_argument("--guard-mb", type=float, default=6000.0, help="kill a `kinlog run` child above this RSS")
    ap.add_argument("--no-lengths", action="store_true", help="only the ratios of the 50 s session")
    a = ap.parse_args()
    main(a.seconds, a.repeat, tuple(a.minutes), not a.no_lengths, only=tuple(a.only or SECTIONS),
         run_minutes=tuple(a.run_minutes), guard_mb=a.guard_mb)
