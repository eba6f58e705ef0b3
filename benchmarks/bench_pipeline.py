"""The whole pipeline: each stage against bare MCAP I/O, the paper's workload, a 1-hour session.

Cases (issue 9 targets):
1. per stage on one 5-sensor x 1500-frame session: the stage's time (rerun logs off, then on)
   and its ratio to the bare MCAP read of its input (``mcap`` reader + ``DecoderFactory``,
   every channel the stage reads) plus the bare write of its output (the same messages with the
   ``mcap_protobuf`` writer). Target: each stage <= 3x.
2. the paper's whole workload: 20 simulated sessions x 1500 frames x 5 sensors x 25 joints
   (3.75 million coordinates), ``run_batch`` with the default pipeline, rerun logs and report
   on, 2 local worker processes. Target <= 20 s (simulation not counted; shown apart).
3. a 1-hour 5-sensor session (540,000 messages) through the whole pipeline in a subprocess
   that reports its wall time and peak RSS (``resource.getrusage``). Target <= 60 s and
   <= 1.5 GB. ``--tracemalloc`` adds a second child run reporting the peak Python heap.

    python benchmarks/bench_pipeline.py                 # everything (several minutes)
    python benchmarks/bench_pipeline.py --quick         # 4 sessions, a 5-minute session
    python benchmarks/bench_pipeline.py --profile       # + cProfile of one session, top entries
    python benchmarks/bench_pipeline.py --only stages   # stages | workload | hour

The simulated sessions are cached under ``benchmarks/results/`` (git-ignored).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
REPO = HERE.parent
CACHE = HERE / "results"

from _common import table, verdict  # noqa: E402

PAPER_FRAMES = 1500  # the paper: 1,500 frames of each subject's sequence
RATE_HZ = 30.0
STAGE_TARGET = 3.0
WORKLOAD_TARGET_S = 20.0
HOUR_TARGET_S = 60.0
HOUR_TARGET_MB = 1536.0


# --- sessions ------------------------------------------------------------------------------


def simulate_session(folder: str, seed: int, duration_s: float) -> float:
    """Write ``folder/raw.mcap`` (with truth) from the simulator; returns the seconds it took.

    ``run_simulate`` simulates and writes a long session a time chunk at a time, so the
    1-hour session's simulation holds a few hundred MB, not the whole session."""
    from kinlog.adapters.simulate.config import SimConfig
    from kinlog.tasks.simulate import run_simulate

    folder_p = Path(folder)
    raw = folder_p / "raw.mcap"
    if raw.exists():
        return 0.0
    folder_p.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    run_simulate(SimConfig(duration_s=duration_s, rate_hz=RATE_HZ, seed=seed), raw)
    return time.perf_counter() - t0


def archive(n: int, name: str) -> tuple[Path, float]:
    """A cached archive of ``n`` paper-sized sessions; (folder, seconds spent simulating)."""
    root = CACHE / name
    jobs = [(str(root / f"subject{i + 1:02d}"), 1000 + i, PAPER_FRAMES / RATE_HZ) for i in range(n)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        spent = sum(pool.map(simulate_session, *zip(*jobs, strict=True)))
    return root, spent


def clear_outputs(session: Path) -> None:
    for p in session.iterdir():
        if p.name != "raw.mcap":
            shutil.rmtree(p) if p.is_dir() else p.unlink()


# --- bare MCAP baselines -------------------------------------------------------------------


def bare_read(path: Path, prefix: tuple[str, ...]) -> tuple[float, int]:
    """Decode every message on topics starting with ``prefix`` with the plain mcap reader."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    t0 = time.perf_counter()
    n = 0
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = [c.topic for c in summary.channels.values() if c.topic.startswith(prefix)] if summary else None
        for _item in reader.iter_decoded_messages(topics=topics, log_time_order=True):
            n += 1
    return time.perf_counter() - t0, n


def bare_write(path: Path) -> float:
    """Re-write every message of ``path`` with the plain mcap_protobuf writer (messages pre-decoded)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    from mcap_protobuf.writer import Writer

    with open(path, "rb") as fh:
        items = [(c.topic, d, m.log_time) for _s, c, m, d in
                 make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    out = Path(tempfile.mkdtemp()) / "bare.mcap"
    t0 = time.perf_counter()
    with open(out, "wb") as fh:
        w = Writer(fh)
        for topic, msg, t in items:
            w.write_message(topic, msg, log_time=t, publish_time=t)
        w.finish()
    dt = time.perf_counter() - t0
    shutil.rmtree(out.parent)
    return dt


# --- case 1: stages ------------------------------------------------------------------------


def bench_stages(pipeline, session: Path) -> list[dict]:
    from kinlog.pipeline.runner import default_tasks, run_baselines, run_report

    STAGE_FILES = {"clean": ("raw.mcap", "clean.mcap"), "align": ("clean.mcap", "aligned.mcap"),  # noqa: N806
                   "fuse": ("aligned.mcap", "fused.mcap")}  # one pass each (the runner's steps: kinlog.pipeline.steps)

    tasks = default_tasks()
    clear_outputs(session)
    rows = []
    reads = {"clean": ("/kinect/",), "align": ("/clean/",), "fuse": ("/aligned/",)}
    for stage, (inp, out) in STAGE_FILES.items():
        ip, op = session / inp, session / out
        params = pipeline.stage_params(stage)
        best = float("inf")
        for _ in range(2):
            t0 = time.perf_counter()
            tasks[stage](ip, op, params, rrd_path=None, pipeline=pipeline.name)
            best = min(best, time.perf_counter() - t0)
        t0 = time.perf_counter()
        tasks[stage](ip, op, params, rrd_path=op.with_suffix(".rrd"), pipeline=pipeline.name)
        with_rrd = time.perf_counter() - t0
        r_s, _ = bare_read(ip, reads[stage])
        w_s = bare_write(op)
        ratio = best / (r_s + w_s)
        rows.append({"bench": "pipeline", "case": f"stage {stage}", "seconds": best, "ratio": ratio,
                     "target": f"<= {STAGE_TARGET:g}x bare", "ok": ratio <= STAGE_TARGET,
                     "note": f"with rrd {with_rrd:.2f} s; bare read {r_s * 1e3:.0f} ms + write {w_s * 1e3:.0f} ms"})
    t0 = time.perf_counter()
    run_baselines(session)  # the paper's baselines (fused.awf/ro-af/ro-awf.mcap): the report reads them
    run_report(session, pipeline.report, rrd=True, pipeline=pipeline.name)
    rows.append({"bench": "pipeline", "case": "report (baselines, figures, rrd)", "seconds": time.perf_counter() - t0,
                 "target": "-", "ok": None})
    return rows


# --- case 2: the paper's workload ----------------------------------------------------------


def bench_workload(pipeline, n_sessions: int) -> list[dict]:
    from kinlog.pipeline.batch import run_batch

    root, sim_s = archive(n_sessions, f"paper-{n_sessions}")
    for s in root.iterdir():
        if s.is_dir():
            clear_outputs(s)
    (root / "summary.json").unlink(missing_ok=True)
    t0 = time.perf_counter()
    summary = run_batch(pipeline, root, workers=2, rrd=True, force=True)
    dt = time.perf_counter() - t0
    coords = n_sessions * PAPER_FRAMES * 5 * 25
    target = WORKLOAD_TARGET_S * n_sessions / 20
    per = sorted(r["seconds"] for r in summary.sessions)
    note = (f"{coords / 1e6:.2f} M coordinates, {len(summary.failed)} failed, per session "
            f"median {per[len(per) // 2]:.2f} s; simulation {sim_s:.1f} s (not counted); {verdict(dt, target, ' s')}")
    return [{"bench": "pipeline", "case": f"paper workload {n_sessions} sessions, 2 workers", "seconds": dt,
             "target": f"<= {target:g} s", "ok": dt <= target and not summary.failed, "note": note}]


# --- case 3: one long session, memory --------------------------------------------------------


def _child(session: str, pipeline_path: str, trace: bool) -> None:
    """Runs in a fresh interpreter: the whole pipeline over one session, prints a JSON line."""
    import resource
    import tracemalloc

    from kinlog.pipeline import load_pipeline, run_session

    def rss_mb() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux

    pl = load_pipeline(pipeline_path)
    peaks: dict[str, float] = {}

    def progress(step: str, event: str, detail: str) -> None:
        if event == "ran":  # the peak so far, after each step: which step raised it
            peaks[step] = round(rss_mb())

    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    run = run_session(pl, session, force=True, rrd=True, progress=progress)
    dt = time.perf_counter() - t0
    peak_traced = tracemalloc.get_traced_memory()[1] if trace else None
    print(json.dumps({"seconds": dt, "max_rss_mb": rss_mb(), "peak_traced_mb":
                      peak_traced / 2**20 if peak_traced else None, "rss_after_mb": peaks,
                      "stages": {s.stage: round(s.seconds, 2) for s in run.stages}}))


def _tree_mb(pid: int) -> float:
    """Memory of process ``pid`` and its descendants (``kinlog run --jobs 2``'s workers): the
    sum of their PSS (a forked worker's pages shared with its parent counted once, in shares),
    or of their RSS where /proc has no smaps_rollup."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            rollup = Path(f"/proc/{p}/smaps_rollup")
            text = rollup.read_text() if rollup.exists() else Path(f"/proc/{p}/status").read_text()
            key = "Pss:" if rollup.exists() else "VmRSS:"
            total += next((int(ln.split()[1]) for ln in text.splitlines() if ln.startswith(key)), 0) / 1024
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except OSError:  # it ended meanwhile
            continue
    return total


def _watch(cmd: list[str], env: dict[str, str], guard_mb: float) -> tuple[int, str, str, float, bool]:
    """Run ``cmd``, sampling the memory of it and its worker processes (``_tree_mb``); kill it
    above ``guard_mb`` (protects a shared machine). Returns (returncode, stdout, stderr,
    sampled peak MB, killed)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    peak, killed = 0.0, False
    out_chunks: list[str] = []
    err_chunks: list[str] = []
    import threading

    readers = [threading.Thread(target=lambda f=f, acc=acc: acc.append(f.read()), daemon=True)
               for f, acc in ((proc.stdout, out_chunks), (proc.stderr, err_chunks))]
    for r in readers:
        r.start()
    while proc.poll() is None:
        peak = max(peak, _tree_mb(proc.pid))
        if peak > guard_mb:
            proc.kill()
            killed = True
            break
        time.sleep(0.5)
    proc.wait()
    for r in readers:
        r.join()
    return proc.returncode, "".join(out_chunks), "".join(err_chunks), peak, killed


def bench_hour(pipeline_path: Path, minutes: float, trace: bool, guard_mb: float = 6000.0) -> list[dict]:
    session = CACHE / f"long-{minutes:g}min"
    t_sim = simulate_session(str(session), 7, minutes * 60.0)
    clear_outputs(session)
    n_msgs = int(minutes * 60 * RATE_HZ) * 5
    rows = []
    for traced in ([False, True] if trace else [False]):
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(session), str(pipeline_path)]
        if traced:
            cmd.append("--trace")
        env = dict(os.environ, RERUN_ANALYTICS="false")
        t0 = time.perf_counter()
        code, stdout, stderr, sampled, killed = _watch(cmd, env, guard_mb)
        if code != 0:
            why = (f"killed at {sampled:.0f} MB RSS (guard {guard_mb:g} MB) after {time.perf_counter() - t0:.0f} s"
                   if killed else f"child failed after {time.perf_counter() - t0:.0f} s (sampled peak RSS "
                   f"{sampled:.0f} MB): " + (stderr.strip().splitlines() or ["?"])[-1][:200])
            rows.append({"bench": "pipeline", "case": f"{minutes:g}-minute session", "ok": False,
                         "seconds": time.perf_counter() - t0, "note": why})
            continue
        res = json.loads(stdout.strip().splitlines()[-1])
        scale = 60.0 / minutes
        t_target = HOUR_TARGET_S / scale
        if traced:
            rows.append({"bench": "pipeline", "case": f"{minutes:g}-minute session, tracemalloc",
                         "seconds": res["seconds"], "target": "-", "ok": None,
                         "note": f"peak Python heap {res['peak_traced_mb']:.0f} MB (tracemalloc slows the run)"})
            continue
        ok = res["seconds"] <= t_target and res["max_rss_mb"] <= HOUR_TARGET_MB
        rows.append({"bench": "pipeline", "case": f"{minutes:g}-minute session ({n_msgs} messages)",
                     "seconds": res["seconds"], "target": f"<= {t_target:g} s, <= {HOUR_TARGET_MB:g} MB",
                     "ok": ok, "note": f"peak RSS {res['max_rss_mb']:.0f} MB "
                                      f"(peak after each step {res['rss_after_mb']}); "
                                      f"stages s {res['stages']}; "
                                      f"time {verdict(res['seconds'], t_target, ' s')}; memory "
                                      f"{verdict(res['max_rss_mb'], HOUR_TARGET_MB, ' MB')}; "
                                      f"simulation {t_sim:.0f} s (cached after the first run)"})
    return rows


def profile_session(pipeline, session: Path, top: int = 25) -> str:
    from kinlog.pipeline import run_session

    prof = cProfile.Profile()
    prof.enable()
    run_session(pipeline, session, force=True, rrd=True)
    prof.disable()
    buf = io.StringIO()
    st = pstats.Stats(prof, stream=buf)
    st.sort_stats("tottime").print_stats(top)
    st.sort_stats("cumulative").print_stats(top)
    return buf.getvalue()


def main(quick: bool = False, only: tuple[str, ...] = (), profile: bool = False, trace: bool = False,
         minutes: float | None = None, guard_mb: float = 6000.0) -> list[dict]:
    from kinlog.pipeline import load_pipeline

    os.environ.setdefault("RERUN_ANALYTICS", "false")
    pipeline_path = REPO / "pipelines" / "default.toml"
    pl = load_pipeline(pipeline_path)
    n_sessions = 4 if quick else 20
    minutes = minutes or (5.0 if quick else 60.0)
    rows: list[dict] = []
    if not only or "stages" in only:
        root, _ = archive(1, "one")
        rows += bench_stages(pl, root / "subject01")
        if profile:
            print(profile_session(pl, root / "subject01"))
    if not only or "workload" in only:
        rows += bench_workload(pl, n_sessions)
    if not only or "hour" in only:
        rows += bench_hour(pipeline_path, minutes, trace, guard_mb)
    print(table([(r["case"], f"{r.get('seconds', float('nan')):.2f} s",
                  f"{r['ratio']:.2f}x" if "ratio" in r else "-", r.get("target", "-"),
                  {True: "ok", False: "MISSED", None: "-"}[r.get("ok")], r.get("note", "")) for r in rows],
                ("case", "time", "ratio", "target", "result", "note")))
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="kinlog pipeline benchmarks")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", action="append", choices=("stages", "workload", "hour"), default=[])
    ap.add_argument("--profile", action="store_true", help="cProfile one session (top entries)")
    ap.add_argument("--tracemalloc", action="store_true", help="also measure the long session's peak Python heap")
    ap.add_argument("--minutes", type=float, default=None, help="length of the long session (default 60)")
    ap.add_argument("--guard-mb", type=float, default=6000.0, help="kill the long-session child above this RSS")
    ap.add_argument("--child", nargs=2, metavar=("SESSION", "PIPELINE"), help=argparse.SUPPRESS)
    ap.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child[0], a.child[1], a.trace)
    else:
        main(quick=a.quick, only=tuple(a.only), profile=a.profile, trace=a.tracemalloc, minutes=a.minutes,
             guard_mb=a.guard_mb)
