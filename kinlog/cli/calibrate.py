"""``kinlog calibrate ARCHIVE/ -o rig.json [--reference kinect3] [--max-chi2 36] [--pipeline X.toml]``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table


def _table(summary: dict[str, Any]) -> Table:
    t = Table("sensor", "sessions pooled", "left out", "rot +- deg", "pos +- cm", "centre +- cm",
              title=f"rig calibration (reference {summary['reference']}, {len(summary['sessions'])} sessions)")
    for s, e in summary["sensors"].items():
        if s == summary["reference"]:
            continue

        def f(k: str, scale: float = 1.0, e: dict[str, Any] = e) -> str:
            v = e.get(k)
            return "-" if v is None else f"{v * scale:.2f}"

        t.add_row(s, str(e.get("n_sessions", "-")), ", ".join(e.get("sessions_left_out", [])) or "-",
                  f("posterior_rotation_std_deg"), f("position_std_m", 100), f("centre_std_m", 100))
    return t


def calibrate(
    archive: Path = typer.Argument(..., help="folder of session folders, each with its aligned.mcap"),
    output: Path = typer.Option(..., "-o", "--output", help="rig calibration JSON to write (rig.json)"),
    reference: str | None = typer.Option(None, "--reference", help="reference sensor (default: the sessions')"),
    max_chi2: float | None = typer.Option(None, "--max-chi2",
                                          help="a session's fit disagrees with the pool beyond this chi-square "
                                               "(6 dof; default 36)"),
    pipeline: Path | None = typer.Option(None, "--pipeline", help="pipeline TOML; its \\[align.rigid] table is used"),
) -> None:
    """Pool the sessions of one rig into one calibration with standard errors; name moved sensors."""
    import dataclasses

    from kinlog.cli._params import stage_params
    from kinlog.errors import InputError
    from kinlog.params import InvalidParameter
    from kinlog.pipeline.batch import _natural, find_sessions
    from kinlog.stages.align.pool import PoolParams
    from kinlog.tasks.calibrate import run_calibrate

    align, _name = stage_params(pipeline, "align")
    params = PoolParams(rigid=align.rigid)
    if max_chi2 is not None:
        try:
            params = dataclasses.replace(params, max_disagreement_chi2=max_chi2)
        except InvalidParameter as err:
            raise InvalidParameter("--max-chi2", err.detail) from err
    root = archive
    dirs = find_sessions(root)
    aligned_only = sorted({p.parent for p in root.rglob("aligned.mcap") if p.is_file()} - set(dirs))
    if not dirs and not aligned_only:
        raise InputError(f"{root}: no session folders (raw.mcap or aligned.mcap) under it")

    def name(d: Path) -> str:
        rel = d.relative_to(root).as_posix()
        return rel if rel != "." else d.name

    def name_key(d: Path) -> tuple[Any, ...]:
        return _natural(d.relative_to(root).as_posix())

    ordered = sorted([*dirs, *aligned_only], key=name_key) if aligned_only else dirs
    summary = run_calibrate([(name(d), d) for d in ordered], output, params, reference=reference)
    con = Console()
    for w in summary["skipped"]:
        con.print(f"[yellow]warning[/yellow]: {w}")
    con.print(_table(summary))
    for f in summary["findings"]:
        con.print(f"[bold yellow]{f}[/bold yellow]")
    if not summary["findings"]:
        con.print("every session's own fit agrees with the pool within its errors")
    con.print(f"wrote {output}")


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
