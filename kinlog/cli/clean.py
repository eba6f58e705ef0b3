"""``kinlog clean SESSION/raw.mcap -o SESSION/clean.mcap [--pipeline X.toml] [--rrd PATH]
[--cross-view SESSION/aligned.pass1.mcap]``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from kinlog.cli._params import stage_params
from kinlog.errors import ParameterError
from kinlog.params.clean import CleanParams


def _params(pipeline: Path | None, preset: str | None) -> tuple[Any, str]:
    presets = CleanParams.presets()
    if preset is not None and preset not in presets:
        raise ParameterError(f"--preset: unknown preset {preset!r} (choose {', '.join(presets)})")
    return stage_params(pipeline, "clean", base=presets[preset]() if preset else None)


_COUNTED = ("region", "structure", "small_cluster", "sigma3", "tracking_state", "velocity", "bone_length", "phase",
            "cross_view")


def _tables(summary: dict[str, Any]) -> tuple[Table, Table]:
    """(per-sensor totals by reason, per-joint rejected % by sensor with '\\' = unusable)."""
    sensors = summary["sensors"]
    t = Table("sensor", "frames", "reported", "rejected", "%", *_COUNTED, "leg swaps",
              title="clean: rejections by reason")
    for s, d in sensors.items():
        joints = d["joints"].values()
        rep = sum(j["reported"] for j in joints)
        rej = sum(j["rejected"] for j in joints)
        by = [str(sum(j.get(r, 0) for j in joints)) for r in _COUNTED]
        t.add_row(s, str(d["frames"]), str(rep), str(rej), f"{100 * rej / rep:.1f}" if rep else "-", *by,
                  str(d["leg_swap_frames"]))
    names = list(next(iter(sensors.values()))["joints"]) if sensors else []
    m = Table("joint", *sensors, title="rejected % per joint ('\\' = unusable: > 1/3 rejected, as in Table I)")
    for j in names:
        cells = []
        for d in sensors.values():
            jd = d["joints"][j]
            if j in d["unusable"]:
                cells.append("\\")
            else:
                cells.append(f"{100 * jd['rejected'] / jd['reported']:.1f}" if jd["reported"] else "-")
        m.add_row(j, *cells)
    return t, m


def clean(
    raw: Path = typer.Argument(..., help="SESSION/raw.mcap"),
    output: Path = typer.Option(..., "-o", "--output", help="SESSION/clean.mcap"),
    pipeline: Path | None = typer.Option(None, "--pipeline", help="pipeline TOML; its \\[clean] table is used"),
    preset: str | None = typer.Option(None, "--preset", help=" | ".join(CleanParams.presets())),
    rrd: Path | None = typer.Option(None, "--rrd", help="also write this clean.rrd"),
    joint: str = typer.Option("knee_left", "--joint", help="joint shown as the paper's Fig. 5a in the .rrd "
                              "(knee_left, KneeLeft or KNEE_LEFT: any joint set's name)"),
    cross_view: Path | None = typer.Option(
        None, "--cross-view",
        help="a first-pass aligned.mcap of the same session: also run the cross-view pass with its calibrations"),
) -> None:
    """Remove outliers per sensor and joint (the paper's Algorithm 1, plus kinlog's checks)."""
    from kinlog.tasks.clean import run_clean

    params, name = _params(pipeline, preset)
    summary = run_clean(raw, output, params, rrd_path=rrd, pipeline=name, viz_joint=joint, cross_view_path=cross_view)
    con = Console()
    totals, per_joint = _tables(summary)
    con.print(totals)
    con.print(per_joint)
    for s, d in summary["sensors"].items():
        con.print(f"[bold]{s}[/bold]: {d['subject'].get('why', '')}")
        for w in d.get("warnings", []):
            con.print(f"[yellow]warning[/yellow] {s}: {w}")
    con.print(f"wrote {output}" + (f" and {rrd}" if rrd else ""))


def register(app: typer.Typer) -> None:
    app.command("clean")(clean)
