"""``kinlog run PIPELINE SESSION/``, ``kinlog batch PIPELINE ARCHIVE/`` and ``kinlog pipelines``.

PIPELINE is a pipeline file or the name of a shipped one (``default``, ``paper``, ``ntu``): a
path wins when that file exists. ``--reference NAME`` overrides the pipeline's
``align.reference`` (default ``auto``: chosen from the data, docs/align.md).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from kinlog.cli.interrupt import LEDGER
from kinlog.errors import KinlogError, ParameterError

_METRIC_LABEL = {
    "median_bone_length_std_m": ("bone std", 100.0, "cm"),
    "knee_angle_std_deg": ("knee std", 1.0, "deg"),
    "step_width_std_m": ("step-width std", 100.0, "cm"),
    "joint_rmse_m": ("joint RMSE", 100.0, "cm"),
    "loo_rmse_m": ("LOO error", 100.0, "cm"),
}


_PIPELINE_HELP = "a shipped pipeline's name (default, paper; see `kinlog pipelines`) or a pipeline file"
_REFERENCE_HELP = "reference sensor, overriding the pipeline's align.reference (auto = chosen from the data)"


def _pipeline(pipeline: str, reference: str | None) -> Any:
    """The pipeline (a ``kinlog.pipeline.config.Pipeline``) named on the command line, with
    ``--reference`` applied."""
    from dataclasses import replace

    from kinlog.pipeline.config import load_pipeline
    from kinlog.resources import pipeline_path

    pl = load_pipeline(pipeline_path(pipeline))
    if reference is None:
        return pl
    if not reference.strip():
        raise ParameterError("--reference: give a sensor name or auto")
    return replace(pl, align=replace(pl.align, reference=reference.strip()))


def run(
    pipeline: str = typer.Argument(..., help=_PIPELINE_HELP),
    session: Path = typer.Argument(..., help="session folder holding raw.mcap"),
    force: bool = typer.Option(False, "--force", help="redo every stage even when up to date"),
    rrd: bool = typer.Option(True, "--rrd/--no-rrd", help="write each stage's rerun log"),
    calibration: Path | None = typer.Option(None, "--calibration", help="rig calibration JSON (kinlog calibrate) "
                                            "for align's transforms; overrides \\[align] calibration"),
    reference: str | None = typer.Option(None, "--reference", help=_REFERENCE_HELP),
    jobs: str = typer.Option("1", "--jobs", "-j", help="steps run at the same time, each in a worker process "
                             "(1, the default = one after the other; auto = 2 where 2+ CPUs are free to use; "
                             "the default pipeline's steps mostly wait for each other, so 2 gains little)"),
) -> None:
    """Run clean -> align -> fuse -> report over one session; up-to-date stages are skipped."""
    from kinlog.pipeline.runner import run_session
    from kinlog.pipeline.steps import build_steps

    n_jobs = _jobs(jobs)
    pl = _with_calibration(_pipeline(pipeline, reference), calibration)
    con = Console()
    steps = [s.name for s in build_steps(pl)]
    LEDGER.plan(steps)
    running: dict[str, str] = {}
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=con, transient=True) as bar:
        task = bar.add_task(f"{session}: starting", total=len(steps))

        def progress(step: str, event: str, detail: str) -> None:
            if event == "start":
                running[step] = detail
            else:
                running.pop(step, None)
                LEDGER.done(step)
                bar.advance(task)
            if running:
                bar.update(task, description=f"{session}: " + ", ".join(f"{s} ({d})" for s, d in running.items()))

        result = run_session(pl, session, force=force, rrd=rrd, progress=progress, jobs=n_jobs)
    t = Table("step", "status", "why", "seconds", title=f"{session} with pipeline {pl.name!r}")
    for s in result.stages:
        style = "green" if s.status == "ran" else "dim"
        t.add_row(s.stage, f"[{style}]{s.status}[/{style}]", s.reason, f"{s.seconds:.2f}")
    con.print(t)
    con.print(f"{len(result.ran)} ran, {len(result.skipped)} skipped, {result.seconds:.2f} s")
    ref = _chosen_reference(result)
    if ref:
        con.print(f"reference sensor: {ref}")
    if result.report_json:
        con.print(f"report: {result.report_json}")


def _jobs(value: str) -> int:
    """``--jobs``: a count of steps at a time (>= 1), or ``auto`` (``kinlog.pipeline.parallel.default_jobs``).
    A string option: typer converts an int through pydantic, a fifth of a no-op run's start-up."""
    text = value.strip().lower()
    if text == "auto":
        from kinlog.pipeline.parallel import default_jobs

        return default_jobs()
    if not text.isdigit() or int(text) < 1:
        raise ParameterError(f"--jobs: give a number of steps at a time (1, 2, ...) or auto, got {value!r}")
    return int(text)


def _chosen_reference(result: Any) -> str:
    """The reference align used ("kinect3", or "kinect3 (auto: ...)"), from the align step's
    summary, or from aligned.mcap when align was up to date."""
    for s in result.stages:
        if s.stage == "align" and s.summary.get("reference"):
            rule = s.summary.get("reference_choice", {}).get("rule", "")
            return f"{s.summary['reference']}" + (f" ({rule})" if rule else "")
    from kinlog.errors import KinlogError as _Err
    from kinlog.io.peek import read_provenance

    aligned = Path(result.session_dir) / "aligned.mcap"
    try:
        prov = read_provenance(aligned) if aligned.exists() else None
    except _Err:
        return ""
    return str(getattr(prov, "resolved", {}).get("reference", "")) if prov else ""


def batch(
    pipeline: str = typer.Argument(..., help=_PIPELINE_HELP),
    archive: Path = typer.Argument(..., help="folder of session folders (each holding raw.mcap)"),
    workers: int = typer.Option(0, "--workers", "-j", help="local processes (0 = one per CPU)"),
    scheduler: str = typer.Option("", "--scheduler", help="Dask scheduler address, e.g. tcp://host:8786 "
                                  "(needs the extra kinlog\\[cluster])"),
    force: bool = typer.Option(False, "--force", help="redo every stage of every session"),
    rrd: bool = typer.Option(True, "--rrd/--no-rrd", help="write each stage's rerun log"),
    calibration: Path | None = typer.Option(None, "--calibration", help="rig calibration JSON for every "
                                            "session's align; overrides \\[align] calibration"),
    reference: str | None = typer.Option(None, "--reference", help=_REFERENCE_HELP),
) -> None:
    """Run a pipeline over every session of an archive and compare the methods across sessions."""
    from kinlog.pipeline.batch import _name as session_name
    from kinlog.pipeline.batch import find_sessions, run_batch

    if workers < 0:
        raise ParameterError(f"--workers must be >= 0, got {workers}")
    pl = _with_calibration(_pipeline(pipeline, reference), calibration)
    con = Console()
    if archive.is_dir():
        LEDGER.plan([session_name(archive, p) for p in find_sessions(archive)])
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=con, transient=True) as bar:
        task = bar.add_task("sessions", total=None)

        def progress(done: int, total: int, res: dict[str, Any]) -> None:
            LEDGER.done(res["name"])
            bar.update(task, completed=done, total=total, description=f"sessions (last: {res['name']})")
            if res["status"] != "ok":
                bar.console.print(f"[red]failed[/red] {res['name']}: {res['error']}")

        summary = run_batch(pl, archive, workers=workers or None, scheduler=scheduler or None,
                            force=force, rrd=rrd, progress=progress)
    _print_summary(con, summary)
    if summary.failed:
        # main() turns a KinlogError into one "error: ..." line and exit status 1
        names = ", ".join(summary.failed[:5]) + (" ..." if len(summary.failed) > 5 else "")
        raise KinlogError(f"{len(summary.failed)} of {len(summary.sessions)} sessions failed ({names}); "
                          f"see {summary.path}")


def _with_calibration(pl: Any, calibration: Path | None) -> Any:
    """The pipeline with ``[align] calibration`` set to ``calibration`` (an absolute path)."""
    if calibration is None:
        return pl
    if not calibration.is_file():
        raise ParameterError(f"--calibration {calibration}: file not found")
    align = dataclasses.replace(pl.align, calibration=str(calibration.absolute()))
    return dataclasses.replace(pl, align=align)


def _print_summary(con: Console, summary: Any) -> None:
    from kinlog.pipeline.batch import METRICS

    ok = len(summary.sessions) - len(summary.failed)
    con.print(f"{ok}/{len(summary.sessions)} sessions ok in {summary.seconds:.1f} s ({summary.executor}); "
              f"summary: {summary.path}")
    metrics = [m for m in METRICS if m in summary.methods]
    if metrics:
        methods = sorted({name for m in metrics for name in summary.methods[m]})
        t = Table("method", *[f"{_METRIC_LABEL[m][0]} ({_METRIC_LABEL[m][2]}) mean / wins" for m in metrics],
                  title="methods across sessions")
        for name in methods:
            cells = []
            for m in metrics:
                e = summary.methods[m].get(name)
                if not e or e["mean"] is None:
                    cells.append("-")
                    continue
                scale = _METRIC_LABEL[m][1]
                cells.append(f"{_fmt(e['mean'] * scale)} / {e.get('wins', 0)} of {e['n']}")
            t.add_row(name, *cells)
        con.print(t)
    if summary.claims:
        c = Table("claim", "metric", "holds in", title="the paper's claims, every session")
        for cl in summary.claims:
            style = "green" if cl["all_sessions"] else "yellow"
            c.add_row(cl["claim"], _METRIC_LABEL[cl["metric"]][0], f"[{style}]{cl['holds_in']} of {cl['of']}[/{style}]")
        con.print(c)
    for r in summary.sessions:
        if r["status"] != "ok":
            con.print(f"[red]failed[/red] {r['name']}: {r['error']}")


def _fmt(v: float) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.3g}"


def pipelines() -> None:
    """List the pipelines shipped with kinlog (names for `kinlog run NAME SESSION/`)."""
    from kinlog.resources import shipped_pipelines

    found = shipped_pipelines()
    if not found:
        raise KinlogError("this kinlog ships no pipelines (its package data is missing); reinstall kinlog")
    t = Table("name", "description", "file", title="shipped pipelines")
    for sp in found:
        t.add_row(sp.name, sp.description, str(sp.path))
    Console().print(t)


def register(app: typer.Typer) -> None:
    app.command("run")(run)
    app.command("batch")(batch)
    app.command("pipelines")(pipelines)
