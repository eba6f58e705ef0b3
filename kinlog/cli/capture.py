"""``kinlog capture`` (live capture, or a fake replaying device) and ``kinlog recover``."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console


def capture(output: Path = typer.Option(..., "-o", "--output", help="the .mcap to write (must not exist)"),
            device: str = typer.Option(..., "--device", help="azure | kinect2 | fake"),
            sensor: str = typer.Option("kinect1", "--sensor", help="sensor name of this PC's camera"),
            seconds: float | None = typer.Option(None, "--seconds", help="stop after this long (default: until "
                                                 "Ctrl-C / SIGTERM or the device stops)"),
            replay: Path | None = typer.Option(None, "--replay", help="fake: raw .mcap whose frames to replay"),
            replay_sensor: str | None = typer.Option(None, "--replay-sensor", help="fake: which sensor of --replay"),
            rate: float = typer.Option(30.0, "--rate", help="fake: frames per second"),
            loop: bool = typer.Option(False, "--loop", help="fake: replay again from the start at the end"),
            fake_log: Path | None = typer.Option(None, "--fake-log",
                                                 help="fake: sidecar log of every frame handed out"),
            device_index: int = typer.Option(0, "--device-index", help="azure: which device"),
            flush_interval: float = typer.Option(1.0, "--flush-interval", help="seconds between flushes "
                                                 "(a kill loses at most this much)")) -> None:
    """Capture one sensor's body frames into a raw .mcap, flushing chunks as it goes."""
    from kinlog.adapters.capture import make_device
    from kinlog.tasks.importers import run_capture

    opts: dict[str, object] = {}
    if device == "fake":
        opts = {"replay": replay, "replay_sensor": replay_sensor, "rate_hz": rate, "loop": loop, "log_path": fake_log}
    elif device == "azure":
        opts = {"device_index": device_index}
    dev = make_device(device, sensor, **opts)
    s = run_capture(dev, output, seconds=seconds, flush_interval_s=flush_interval)["capture"]
    Console(soft_wrap=True).print(f"{s['sensor']}: {s['frames']} frames, {s['span_s']:.3f} s ({s['stopped']}); "
                                  f"wrote [bold]{output}[/bold]")


def recover(broken: Path = typer.Argument(..., help="a truncated .mcap (a killed capture)"),
            output: Path = typer.Option(..., "-o", "--output", help="the repaired .mcap")) -> None:
    """Repair a truncated MCAP: keep every complete chunk/message, write a valid file."""
    from kinlog.tasks.importers import run_recover

    s = run_recover(broken, output)
    con = Console(soft_wrap=True)
    for topic, n in sorted(s["per_topic"].items()):
        con.print(f"{topic}: {n} messages")
    state = "the file was complete" if s["complete"] else f"stopped at: {s['stopped_because']}"
    if s["damaged_chunks"]:
        state += f"; skipped {len(s['damaged_chunks'])} damaged chunk(s)"
    con.print(f"recovered {s['messages']} messages ({state}); wrote [bold]{output}[/bold]")


def register(app: typer.Typer) -> None:
    app.command("capture")(capture)
    app.command("recover")(recover)
