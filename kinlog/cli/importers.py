"""``kinlog import <name>``: one subcommand per importer of :mod:`kinlog.cli.import_formats`
(ntu, azure-json, csv: a session's raw.mcap from a dataset file; trc, c3d: mocap into
reference.mcap), generated from the registry when the CLI is built."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from kinlog.cli import import_formats
from kinlog.cli.import_formats import Importer


def _report(output: Path, summary: dict[str, Any]) -> None:
    con = Console(soft_wrap=True)
    imp = summary["import"]
    for s, v in imp["sensors"].items():
        con.print(f"{s}: {v['frames']} frames, {v['span_s']:.3f} s, up to {v['max_bodies']} bodies ({v['joint_set']})")
    skipped = imp.get("skipped_frames", 0)
    for b in imp.get("bad_frames", {}).values():
        for item in b["skipped"]:
            con.print(f"[yellow]skipped[/yellow] {b['source']}:{item['line']}: frame {item['frame']}: {item['why']}")
        for note in b["notes"]:
            con.print(f"[yellow]note[/yellow] {b['source']}: {note}")
    con.print(f"wrote [bold]{output}[/bold]" + (f" ({skipped} bad frames left out)" if skipped else ""))


def _report_reference(output: Path, s: dict[str, Any]) -> None:
    con = Console(soft_wrap=True)
    con.print(f"{s['source']}: {s['frames']} frames at {s['rate_hz']:g} Hz in {s['units']}, frame {s['frame']}; "
              f"{len(s['joints'])} joints of {s['joint_set']} ({s['marker_map']})")
    if s["joints_without_marker"]:
        con.print(f"[yellow]no marker for[/yellow] {', '.join(s['joints_without_marker'])}")
    if s["unused_markers"]:
        con.print(f"[yellow]markers not in the map, left out:[/yellow] {', '.join(s['unused_markers'])}")
    con.print(f"wrote [bold]{s['output']}[/bold] (/reference/body)")


REPORTS: dict[str, Callable[[Path, dict[str, Any]], None]] = {"raw": _report, "reference": _report_reference}


def command(imp: Importer) -> Callable[..., None]:
    """The typer command of ``imp``: its files argument, ``-o/--output`` and its options (a
    signature built from the importer's description), calling ``imp.run`` and printing the summary."""

    arg = "files" if imp.many else "file"

    def run(**kw: Any) -> None:
        files, output = kw.pop(arg), kw.pop("output")
        REPORTS[imp.kind](output, imp.run(list(files) if imp.many else [files], output, **kw))

    kw_only = inspect.Parameter.KEYWORD_ONLY
    params = [
        inspect.Parameter(arg, kw_only, annotation=list[Path] if imp.many else Path,
                          default=typer.Argument(..., help=imp.files_help)),
        inspect.Parameter("output", kw_only, annotation=Path,
                          default=typer.Option(..., "-o", "--output", help=imp.output_help)),
    ]
    for o in imp.options:
        ann = o.type if o.default is not None or o.type is bool else (o.type | None)
        params.append(inspect.Parameter(o.name, kw_only, annotation=ann,
                                        default=typer.Option(o.default, o.flag, help=o.help)))
    run.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    run.__annotations__ = {p.name: p.annotation for p in params} | {"return": None}
    run.__doc__ = imp.help
    run.__name__ = imp.name.replace("-", "_")
    return run


def import_app() -> typer.Typer:
    """``kinlog import`` with a subcommand per registered importer, in the registry's order."""
    app = typer.Typer(name="import", help="Import a dataset or text source into a raw.mcap.",
                      no_args_is_help=True, add_completion=False)
    for name in import_formats.names():
        app.command(name)(command(import_formats.get(name)))
    return app


def register(app: typer.Typer) -> None:
    app.add_typer(import_app(), name="import")
