"""Run a pipeline over every session of an archive, in parallel, and compare the methods.

A session is any folder under the archive that holds ``raw.mcap``. Sessions run in local
processes (``concurrent.futures.ProcessPoolExecutor``) by default, or on a Dask distributed
cluster when a scheduler address is given (the optional extra ``kinlog[cluster]``). Each
session stays a single-machine job; one failing session is recorded and the others go on.

The archive-level ``summary.json`` (written atomically) holds, per session, the key metrics
of its ``report.json``; and per metric and method, the per-session values, their mean and
median, how many sessions the method won, and checks of the paper's claims across all
sessions ("our method achieved good results for all subjects", made checkable).
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing
import os
import re
import statistics
import time
import traceback
import uuid
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kinlog.errors import InputError, KinlogError, ParameterError
from kinlog.io.atomic import atomic_write_text
from kinlog.pipeline.config import Pipeline
from kinlog.pipeline.runner import RAW, run_session

log = logging.getLogger(__name__)

SUMMARY_FILE = "summary.json"
SUMMARY_VERSION = 1
DASK_CONNECT_TIMEOUT = "20s"  # how long to keep trying a scheduler address before giving up
# metric key in summary.json -> how it is read from a method's entry of report.json;
# every one of them is "lower is better"
METRICS = ("median_bone_length_std_m", "knee_angle_std_deg", "step_width_std_m", "joint_rmse_m", "loo_rmse_m")
INFO_METRICS = ("coverage",)  # reported, not ranked
# the paper's claims (Section IV.B) as (method, baseline): RO+AWF beats the average (RO+AF),
# outlier removal helps the fusion (RO+AWF beats AWF); kinlog's default beats both
CLAIMS = (("RO+AWF", "RO+AF"), ("RO+AWF", "AWF"), ("kinlog", "RO+AF"), ("kinlog", "RO+AWF"))

# what sizes the thread pools of numpy's and scipy's OpenBLAS (or MKL, Accelerate) and of any
# OpenMP runtime an extension brings; each library reads it when it loads
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
              "NUMEXPR_NUM_THREADS")

BatchProgress = Callable[[int, int, dict[str, Any]], None]
"""``progress(done, total, session_result)`` after each session finishes (ok or failed)."""


@dataclass
class BatchSummary:
    """The result of ``run_batch``.

    Attributes:
        archive: the archive folder.
        pipeline: the pipeline's name.
        sessions: one dict per session, sorted by name: ``name``, ``status`` (``ok``/``failed``),
            ``error``, ``session_id``, ``ran``, ``skipped``, ``seconds``, ``metrics``; ``cpu_seconds``
            (CPU time of the worker process over the session) and ``worker`` (its process id).
        methods: metric -> method -> {mean, median, n, values: {session: value}, wins}.
        claims: the paper's claims checked over all sessions.
        path: where ``summary.json`` was written.
        seconds: wall time of the whole batch.
    """

    archive: str
    pipeline: str
    sessions: list[dict[str, Any]]
    methods: dict[str, dict[str, dict[str, Any]]]
    claims: list[dict[str, Any]]
    path: str
    seconds: float
    executor: str = "local"
    failed: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed


def find_sessions(archive_dir: str | Path) -> list[Path]:
    """Every folder under ``archive_dir`` (itself included) holding a ``raw.mcap``, sorted."""
    root = Path(archive_dir)
    if not root.is_dir():
        raise InputError(f"{root}: archive folder not found")
    found = {p.parent for p in root.rglob(RAW) if p.is_file() and not p.name.startswith(".")}
    return sorted(found, key=lambda p: _natural(p.relative_to(root).as_posix()))


def run_batch(
    pipeline: Pipeline,
    archive_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    rrd: bool = True,
    progress: BatchProgress | None = None,
    tasks: Mapping[str, Callable[..., Any]] | None = None,
) -> BatchSummary:
    """Run ``pipeline`` over every session of ``archive_dir`` and write ``summary.json``.

    Args:
        pipeline: the validated pipeline.
        archive_dir: folder of session folders.
        workers: local processes (default: CPU count; 1 runs in this process). Ignored with
            ``scheduler``.
        scheduler: a Dask scheduler address (``tcp://host:8786``); needs ``kinlog[cluster]``.
        force, rrd: as in ``run_session``.
        progress: called after each session.
        tasks: the task table passed to ``run_session`` (tests; must be picklable).

    Raises:
        InputError: the archive is missing or holds no session. ParameterError: bad workers,
        or Dask asked for but not installed. KinlogError: the scheduler cannot be reached.
        A failing session never raises: it is recorded in the summary.
    """
    t0 = time.perf_counter()
    root = Path(archive_dir)
    sessions = find_sessions(root)
    if not sessions:
        raise InputError(f"{root}: no session folders (a session folder holds {RAW})")
    if workers is not None and workers < 1:
        raise ParameterError(f"workers must be >= 1, got {workers}")
    n_workers = workers or os.cpu_count() or 1
    jobs = [(p, _name(root, p)) for p in sessions]
    results: list[dict[str, Any]] = []

    def done(res: dict[str, Any]) -> None:
        results.append(res)
        if res["status"] != "ok":
            log.warning("session %s failed: %s", res["name"], res["error"])
        if progress is not None:
            progress(len(results), len(jobs), res)

    if scheduler:
        executor = f"dask:{scheduler}"
        _run_dask(scheduler, pipeline, largest_first(jobs), force, rrd, tasks, done)
    elif n_workers == 1:
        executor = "inline"
        for path, name in jobs:
            done(run_one(pipeline, str(path), name, force, rrd, tasks))
    else:
        executor = f"processes:{n_workers}"
        _run_local(n_workers, pipeline, largest_first(jobs), force, rrd, tasks, done)

    results.sort(key=lambda r: _natural(r["name"]))
    for r in results:  # paths in messages relative to the archive: summary.json moves with it
        if r["error"]:
            for prefix in {str(root.resolve()) + os.sep, str(root) + os.sep}:
                r["error"] = r["error"].replace(prefix, "")
    methods = compare_methods(results)
    claims = check_claims(methods)
    failed = [r["name"] for r in results if r["status"] != "ok"]
    seconds = time.perf_counter() - t0
    summary = BatchSummary(
        archive=str(root), pipeline=pipeline.name, sessions=results, methods=methods, claims=claims,
        path=str(root / SUMMARY_FILE), seconds=seconds, executor=executor, failed=failed,
    )
    write_summary(summary)
    return summary


def write_summary(summary: BatchSummary) -> Path:
    """``summary.json`` beside the sessions, written atomically. Timings sit under ``timing``
    so that the rest of the file is the same however and wherever the batch ran."""
    doc = {
        "version": SUMMARY_VERSION,
        "pipeline": summary.pipeline,
        "n_sessions": len(summary.sessions),
        "n_failed": len(summary.failed),
        "failed": summary.failed,
        "sessions": {r["name"]: {k: r[k] for k in ("status", "error", "session_id", "metrics")}
                     for r in summary.sessions},
        "methods": summary.methods,
        "claims": summary.claims,
        "timing": {
            "executor": summary.executor,
            "seconds": round(summary.seconds, 3),
            "sessions": {r["name"]: {"seconds": r["seconds"], "cpu_seconds": r.get("cpu_seconds"), "ran": r["ran"],
                                     "skipped": r["skipped"]} for r in summary.sessions},
        },
    }
    path = Path(summary.path)
    atomic_write_text(path, json.dumps(_finite(doc), indent=2, sort_keys=True) + "\n")
    return path


# --- one session (runs in a worker) ------------------------------------------------------


def run_one(pipeline: Pipeline, session_dir: str, name: str, force: bool, rrd: bool,
            tasks: Mapping[str, Callable[..., Any]] | None) -> dict[str, Any]:
    """Run one session and return a plain, picklable result dict; never raises for the session.

    A failure of any kind inside the session (a KinlogError for bad data, or a bug) is caught
    here on purpose: the batch contract is that one session cannot stop the others. The
    error is returned, logged by the caller and written into ``summary.json``.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    res: dict[str, Any] = {"name": name, "path": session_dir, "status": "ok", "error": None,
                           "session_id": "", "ran": [], "skipped": [], "seconds": 0.0, "metrics": {}}
    try:
        run = run_session(pipeline, session_dir, force=force, rrd=rrd, tasks=tasks)
        res.update(session_id=run.session_id, ran=run.ran, skipped=run.skipped)
        if run.report_json:
            res["metrics"] = session_metrics(Path(run.report_json))
    except KinlogError as err:
        res.update(status="failed", error=f"{type(err).__name__}: {err}")
    except Exception as err:  # a bug in a stage must not stop the archive; keep where it was
        tb = traceback.extract_tb(err.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        res.update(status="failed", error=f"{type(err).__name__}: {err}{where}")
    res["seconds"] = round(time.perf_counter() - t0, 3)
    # CPU time of this process (all its threads) and which process ran it: benchmarks tell a
    # busy machine from work the parallel run adds
    res["cpu_seconds"] = round(time.process_time() - c0, 3)
    res["worker"] = os.getpid()
    return res


def session_metrics(report_json: Path) -> dict[str, Any]:
    """The key metrics of one session's ``report.json``.

    Returns ``{"methods": {method: {metric: value}}, "truth": {...}}`` with the metrics of
    ``METRICS`` and ``INFO_METRICS``; ``median_bone_length_std_m`` is the median over the
    bones that have a value. Missing values are None.
    """
    try:
        rep = json.loads(report_json.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise InputError(f"{report_json}: unreadable report ({err})") from err
    out: dict[str, Any] = {"methods": {}}
    for method, entry in (rep.get("methods") or {}).items():
        if not isinstance(entry, Mapping):
            continue
        bones = entry.get("bone_length_std_m")
        vals = [v for v in (bones.values() if isinstance(bones, Mapping) else []) if _is_num(v)]
        m = {
            "median_bone_length_std_m": statistics.median(vals) if vals else None,
            "knee_angle_std_deg": _scalar(entry.get("knee_angle_std_deg")),
            "step_width_std_m": _scalar(entry.get("step_width_std_m")),
            "joint_rmse_m": _scalar(entry.get("joint_rmse_m")),
            "loo_rmse_m": _scalar(entry.get("loo_rmse_m")),
            "coverage": _scalar(entry.get("coverage")),
        }
        out["methods"][method] = m
    truth = rep.get("truth")
    if isinstance(truth, Mapping):
        outl = truth.get("outliers") or {}
        out["truth"] = {"outlier_precision": _scalar(outl.get("precision")),
                        "outlier_recall": _scalar(outl.get("recall"))}
    return out


# --- comparison across sessions ----------------------------------------------------------


def compare_methods(results: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """metric -> method -> {values: {session: v}, n, mean, median, wins}.

    A method wins a session on a metric when its value is the lowest of the methods that have
    one there (ties share the win). Sessions that failed or lack the metric are left out.
    """
    ok = [r for r in results if r["status"] == "ok"]
    methods = sorted({m for r in ok for m in r["metrics"].get("methods", {})})
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for metric in (*METRICS, *INFO_METRICS):
        per: dict[str, dict[str, Any]] = {}
        for method in methods:
            values = {}
            for r in ok:
                v = r["metrics"].get("methods", {}).get(method, {}).get(metric)
                if _is_num(v):
                    values[r["name"]] = float(v)
            vs = list(values.values())
            per[method] = {
                "values": values, "n": len(vs),
                "mean": statistics.fmean(vs) if vs else None,
                "median": statistics.median(vs) if vs else None,
            }
        if metric in METRICS:
            for method in methods:
                per[method]["wins"] = 0
            for r in ok:
                have = {m: per[m]["values"][r["name"]] for m in methods if r["name"] in per[m]["values"]}
                if len(have) < 2:
                    continue
                best = min(have.values())
                for m, v in have.items():
                    if v <= best:
                        per[m]["wins"] += 1
        if any(p["n"] for p in per.values()):
            out[metric] = per
    return out


def check_claims(methods: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """For each claim (method beats baseline) and metric: in how many sessions it holds."""
    claims = []
    for metric in METRICS:
        per = methods.get(metric, {})
        for method, base in CLAIMS:
            a = per.get(method, {}).get("values", {})
            b = per.get(base, {}).get("values", {})
            both = sorted(set(a) & set(b), key=_natural)
            if not both:
                continue
            holds = [s for s in both if a[s] < b[s]]
            claims.append({
                "claim": f"{method} < {base}", "metric": metric, "method": method, "baseline": base,
                "holds_in": len(holds), "of": len(both), "all_sessions": len(holds) == len(both),
                "fails_in": [s for s in both if s not in holds],
            })
    return claims


# --- executors -----------------------------------------------------------------------------


def largest_first(jobs: list[tuple[Path, str]]) -> list[tuple[Path, str]]:
    """Jobs (session folder, name) in the order to hand them to parallel workers: the largest
    ``raw.mcap`` first (ties in the given order). A session's time grows with its recording,
    so the longest sessions start first and the shortest fill the gaps at the end, instead of a
    long one starting last while the other workers idle (longest processing time first)."""

    def size(job: tuple[Path, str]) -> int:
        try:
            return (job[0] / RAW).stat().st_size
        except OSError:  # vanished or unreadable: the worker reports it; order does not matter
            return 0

    return sorted(jobs, key=size, reverse=True)


def threads_per_worker(n_workers: int, cpus: int | None = None) -> int:
    """BLAS/OpenMP threads each of ``n_workers`` processes may use: the CPUs shared out, >= 1."""
    return max(1, (cpus or os.cpu_count() or 1) // max(n_workers, 1))


def limit_threads(n: int) -> bool:
    """Cap this process's BLAS and OpenMP thread pools at ``n`` threads (a worker initializer).

    Each worker otherwise starts one thread per CPU in every such pool, so two workers on two
    cores run four and more compute threads that preempt each other. The environment variables
    size the pools of libraries loaded later (scipy's OpenBLAS, an OpenMP runtime);
    ``threadpoolctl`` resizes the pools already loaded (numpy's OpenBLAS, loaded while the
    worker unpickled its job). A limit the user set in the environment is left alone.

    Returns:
        False when the user's environment already sets one of ``THREAD_ENV`` (nothing changed).
    """
    if any(var in os.environ for var in THREAD_ENV):
        return False
    for var in THREAD_ENV:
        os.environ[var] = str(n)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # installed with scikit-learn; without it only later loads are capped
        return True
    threadpool_limits(limits=n)
    return True


def _run_local(n_workers: int, pipeline: Pipeline, jobs: list[tuple[Path, str]], force: bool, rrd: bool,
               tasks: Mapping[str, Callable[..., Any]] | None, done: Callable[[dict[str, Any]], None]) -> None:
    # spawn, not fork: the parent may hold threads (rerun, BLAS) that a fork would copy mid-lock
    ctx = multiprocessing.get_context("spawn")
    n = min(n_workers, len(jobs))
    with ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init,
                             initargs=(threads_per_worker(n),)) as pool:
        futs = {pool.submit(run_one, pipeline, str(p), name, force, rrd, tasks): name for p, name in jobs}
        try:
            for fut in as_completed(futs):
                done(_result(fut, futs[fut]))
        except BaseException:  # Ctrl-C / SIGTERM of the batch: stop the workers, do not wait for them
            _stop_workers(pool, [p for p, _ in jobs])
            raise


def _worker_init(threads: int) -> None:
    """Each worker's thread pools get its share of the cores (``limit_threads``); workers leave
    Ctrl-C to the parent, which stops them (``_stop_workers``)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    limit_threads(threads)


def _stop_workers(pool: ProcessPoolExecutor, folders: list[Path]) -> None:
    """Cancel what has not started, terminate the running workers, and remove the temporaries
    they leave in the session folders (their final files are only ever renamed into place)."""
    from kinlog.io.atomic import remove_stale_temporaries

    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.join(10)
    for folder in folders:
        remove_stale_temporaries(folder)


def _run_dask(address: str, pipeline: Pipeline, jobs: list[tuple[Path, str]], force: bool, rrd: bool,
              tasks: Mapping[str, Callable[..., Any]] | None, done: Callable[[dict[str, Any]], None]) -> None:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError as err:
        msg = "--scheduler needs Dask: pip install 'kinlog[cluster]' (dask[distributed])"
        raise ParameterError(msg) from err
    try:
        client = Client(address, timeout=DASK_CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as err:
        raise KinlogError(f"cannot reach the Dask scheduler at {address} ({err})") from err
    tag = uuid.uuid4().hex[:8]
    try:
        futs = {}
        for i, (p, name) in enumerate(jobs):
            fut = client.submit(run_one, pipeline, str(p), name, force, rrd, tasks,
                                key=f"kinlog-session-{tag}-{i}", pure=False, retries=0)
            futs[fut.key] = (fut, name)
        for fut in dask_completed([f for f, _ in futs.values()], loop=client.loop):
            done(_result(fut, futs[fut.key][1]))
    finally:
        client.close()


def _result(fut: Any, name: str) -> dict[str, Any]:
    """A future's result; a worker that died or could not run the job becomes a failed session."""
    try:
        return fut.result()
    except Exception as err:  # the worker itself failed (killed, unpicklable, lost): record it
        return {"name": name, "path": "", "status": "failed", "error": f"worker failed: {type(err).__name__}: {err}",
                "session_id": "", "ran": [], "skipped": [], "seconds": 0.0, "metrics": {}}


# --- small helpers -------------------------------------------------------------------------


def _name(root: Path, session: Path) -> str:
    rel = session.relative_to(root).as_posix()
    return rel if rel != "." else session.name


def _natural(s: str) -> tuple[Any, ...]:
    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", s))


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _scalar(v: Any) -> float | None:
    """A number from a report value; a per-leg table {"left": .., "right": ..} gives the left
    leg (the paper's choice, Section IV.B), else the mean of what it holds."""
    if _is_num(v):
        return float(v)
    if isinstance(v, Mapping):
        if _is_num(v.get("left")):
            return float(v["left"])
        vals = [float(x) for x in v.values() if _is_num(x)]
        return statistics.fmean(vals) if vals else None
    return None


def _finite(obj: Any) -> Any:
    """NaN/inf -> None so summary.json is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Mapping):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
