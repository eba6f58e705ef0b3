"""``kinlog fuse SESSION/aligned.mcap -o SESSION/fused.mcap [--method M] [--sensor S] [--pipeline X.toml]
[--rrd PATH]``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from kinlog.cli._params import stage_params


def method_name(name: str) -> str:
    """``--method``: a name the fusion registry knows (``kinlog.stages.fuse.registry``), checked
    when the option is given, so loading the CLI imports no stage.

    Raises:
        ParameterError: not registered; the message lists the registered names.
    """
    from kinlog.params.fuse import OLD_METHOD_NAMES
    from kinlog.stages.fuse.registry import get

    name = OLD_METHOD_NAMES.get(name, name)
    get(name)
    return name


def _params(pipeline: Path | None, method: str | None, sensor: str | None) -> tuple[Any, str]:
    return stage_params(pipeline, "fuse", method=method, sensor=sensor)


def fuse(
    aligned: Path = typer.Argument(..., help="SESSION/aligned.mcap"),
    output: Path = typer.Option(..., "-o", "--output", help="SESSION/fused.mcap"),
    method: str | None = typer.Option(None, "--method", parser=method_name, metavar="METHOD",
                                      help="a registered fusion method (default: pairwise-variance; a "
                                           "wrong name lists them)"),
    sensor: str | None = typer.Option(None, "--sensor", help="the sensor for --method single (default: reference)"),
    pipeline: Path | None = typer.Option(None, "--pipeline", help="pipeline TOML; its [fuse] table is used"),
    rrd: Path | None = typer.Option(None, "--rrd", help="also write this fused.rrd"),
) -> None:
    """Fuse the aligned sensors into one skeleton (the paper's Section III.C and kinlog's default)."""
    from kinlog.tasks.fuse import run_fuse

    params, name = _params(pipeline, method, sensor)
    summary = run_fuse(aligned, output, params, rrd_path=rrd, pipeline=name)
    con = Console()
    t = Table("sensor", "joint-frames used", "mean weight", "cross-view rejected", title=f"fuse ({summary['method']})")
    for s in summary["sensors"]:
        t.add_row(s, str(summary["used_joint_frames"][s]), f"{summary['mean_weight'][s]:.3f}",
                  str(summary["cross_view"]["rejected"][s]))
    con.print(t)
    con.print(f"coverage {summary['coverage']:.3f}, floored variances {summary['floored']}, "
              f"ambiguous joint-frames {summary['cross_view']['ambiguous']}")
    con.print(f"wrote {output}" + (f" and {rrd}" if rrd else ""))


def register(app: typer.Typer) -> None:
    app.command("fuse")(fuse)
