"""``kinlog import ntu|azure-json|csv``: a session's raw.mcap from a dataset file; ``import trc|c3d``: mocap
into reference.mcap."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console

import_app = typer.Typer(name="import", help="Import a dataset or text source into a raw.mcap.",
                         no_args_is_help=True, add_completion=False)

_SKIP = typer.Option(False, "--skip-bad-frames",
                     help="leave malformed frames out (counted, reported) instead of failing")
_OUT = typer.Option(..., "-o", "--output", help="the raw.mcap to write (SESSION/raw.mcap)")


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


@import_app.command("ntu")
def ntu(files: list[Path] = typer.Argument(..., help="SsssCcccPpppRrrrAaaa.skeleton files of one performance"),
        output: Path = _OUT, skip_bad_frames: bool = _SKIP) -> None:
    """NTU RGB+D .skeleton files (Kinect v2); the cameras of one performance become one session
    (C001 -> kinect1, ...). Timestamps are synthesised at 30 Hz (the format has none)."""
    from kinlog.tasks.importers import import_ntu

    _report(output, import_ntu(files, output, skip_bad_frames=skip_bad_frames))


@import_app.command("azure-json")
def azure_json(file: Path = typer.Argument(..., help="JSON written by the Azure Kinect offline_processor"),
               output: Path = _OUT,
               sensor: str = typer.Option("kinect1", "--sensor", help="sensor name of this camera"),
               skip_bad_frames: bool = _SKIP) -> None:
    """Azure Kinect Body Tracking offline-processor JSON (32 joints, mm -> m)."""
    from kinlog.tasks.importers import import_azure_json

    _report(output, import_azure_json(file, output, sensor=sensor, skip_bad_frames=skip_bad_frames))


@import_app.command("csv")
def csv(file: Path = typer.Argument(..., help="long CSV: time_ns,sensor,body,joint,x,y,z,state"),
        output: Path = _OUT,
        joint_set: str | None = typer.Option(None, "--joint-set", help="kinect_v2 or azure_kinect (default: "
                                             "the file's '# joint_set=' comment, else inferred from the names)"),
        skip_bad_frames: bool = _SKIP) -> None:
    """kinlog's long CSV format (docs/sources.md)."""
    from kinlog.tasks.importers import import_csv

    _report(output, import_csv(file, output, joint_set=joint_set, skip_bad_frames=skip_bad_frames))


_MAP = typer.Option(None, "--marker-map", help="TOML marker -> joint map (default: kinlog's, for joint-centre, "
                    "Plug-in Gait and OpenPose names; see kinlog/data/marker_map.toml)")
_REF_OUT = typer.Option(..., "-o", "--output", help="SESSION/reference.mcap, or an existing session folder")


def _report_reference(s: dict[str, Any]) -> None:
    con = Console(soft_wrap=True)
    con.print(f"{s['source']}: {s['frames']} frames at {s['rate_hz']:g} Hz in {s['units']}, frame {s['frame']}; "
              f"{len(s['joints'])} joints of {s['joint_set']} ({s['marker_map']})")
    if s["joints_without_marker"]:
        con.print(f"[yellow]no marker for[/yellow] {', '.join(s['joints_without_marker'])}")
    if s["unused_markers"]:
        con.print(f"[yellow]markers not in the map, left out:[/yellow] {', '.join(s['unused_markers'])}")
    con.print(f"wrote [bold]{s['output']}[/bold] (/reference/body)")


@import_app.command("trc")
def trc(file: Path = typer.Argument(..., help="a TRC marker file (OpenSim, Pose2Sim, Vicon/Qualisys export)"),
        output: Path = _REF_OUT, marker_map: Path | None = _MAP) -> None:
    """Motion capture as ground truth: a TRC file into a /reference channel."""
    from kinlog.tasks.importers import import_reference

    _report_reference(import_reference(file, output, fmt="trc", marker_map=marker_map))


@import_app.command("c3d")
def c3d(file: Path = typer.Argument(..., help="a C3D file (Vicon, Qualisys, OptiTrack, ...)"),
        output: Path = _REF_OUT, marker_map: Path | None = _MAP) -> None:
    """Motion capture as ground truth: a C3D file's points into a /reference channel."""
    from kinlog.tasks.importers import import_reference

    _report_reference(import_reference(file, output, fmt="c3d", marker_map=marker_map))


def register(app: typer.Typer) -> None:
    app.add_typer(import_app, name="import")
