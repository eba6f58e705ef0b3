"""``kinlog align SESSION/clean.mcap -o SESSION/aligned.mcap [--reference NAME|auto]
[--calibration FILE] [--save-calibration FILE] [--pipeline X.toml] [--rrd PATH]``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from kinlog.cli._params import stage_params


def _table(summary: dict[str, Any]) -> Table:
    t = Table("sensor", "method", "mirrored", "offset ms", "+-", "drift ppm", "dropped", "leg swaps clean/align",
              "rms mm", "rot +- deg", "pos +- cm", title=f"align (reference {summary['reference']})")

    def f(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    for s, d in summary["sensors"].items():
        method = d["method"] + (" [red](suspect fit)[/red]" if d.get("suspect_fit") else "")
        t.add_row(s, method, "yes" if d["mirrored"] else "no", f(d["clock_offset_ms"], ".2f"),
                  f(d["clock_offset_std_ms"], ".2f"), f(d["clock_drift_ppm"], ".1f"), str(d["dropped_frames"]),
                  f"{d['leg_swaps_clean']}/{d['leg_swaps_align']}", f(d["rms_residual_mm"], ".1f"),
                  f(d.get("rotation_std_deg"), ".2f"), f(d.get("position_std_cm"), ".1f"))
    return t


def align(
    clean: Path = typer.Argument(..., help="SESSION/clean.mcap"),
    output: Path = typer.Option(..., "-o", "--output", help="SESSION/aligned.mcap"),
    reference: str | None = typer.Option(None, "--reference",
                                         help="reference sensor, or auto (default: chosen from the data)"),
    calibration: Path | None = typer.Option(None, "--calibration", help="rig calibration JSON to use"),
    save_calibration: Path | None = typer.Option(None, "--save-calibration", help="write this session's calibration"),
    pipeline: Path | None = typer.Option(None, "--pipeline", help="pipeline TOML; its \\[align] table is used"),
    rrd: Path | None = typer.Option(None, "--rrd", help="also write this aligned.rrd"),
) -> None:
    """Bring every sensor onto the reference's clock and into its coordinate frame."""
    from kinlog.tasks.align import run_align

    params, name = stage_params(pipeline, "align", reference=reference)
    summary = run_align(clean, output, params, rrd_path=rrd, pipeline=name, calibration_path=calibration,
                        save_calibration=save_calibration)
    con = Console()
    con.print(_table(summary))
    c = summary["corrections"]
    con.print(f"mirrored: {', '.join(c['mirrored_sensors']) or 'none'}; leg swaps relabelled by align: "
              f"{c['leg_swaps_align']} (clean: {c['leg_swaps_clean']})")
    extra = [str(p) for p in (rrd, save_calibration) if p is not None]
    con.print(f"wrote {output}" + (f" and {', '.join(extra)}" if extra else ""))


def register(app: typer.Typer) -> None:
    app.command("align")(align)
