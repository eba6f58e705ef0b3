"""``kinlog merge A.mcap B.mcap ... -o SESSION/raw.mcap``: per-PC recordings into one session."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console


def merge(files: list[Path] = typer.Argument(..., help="raw .mcap files, one (or more) sensors each"),
          output: Path = typer.Option(..., "-o", "--output", help="the merged SESSION/raw.mcap"),
          rename: list[str] = typer.Option([], "--rename", help="old=new (every file) or FILE:old=new (one file): "
                                           "rename a sensor, e.g. when two PCs both wrote kinect1")) -> None:
    """Merge per-PC raw recordings; every sensor keeps its own timestamps; sources are recorded."""
    from kinlog.tasks.importers import run_merge

    summary = run_merge(files, output, rename=rename)["merge"]
    con = Console(soft_wrap=True)
    for s, src in summary["sources"].items():
        v = summary["sensors"][s]
        con.print(f"{s}: {v['frames']} frames from {src}")
    for old, new in summary["renamed"].items():
        con.print(f"renamed {old} -> {new}")
    con.print(f"wrote [bold]{output}[/bold]")


def register(app: typer.Typer) -> None:
    app.command("merge")(merge)
