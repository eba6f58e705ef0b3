"""``kinlog simulate -o SESSION/raw.mcap [--sensors 5] [--seconds 60] [--rate 30] [--seed N]
[--height 1.75] [--speed 1.1] [--cadence SPM] [--faults all|none|a,b,...] [--rrd PATH]
[--rig paper|front-back|arc3|far4] [--gait normal|slow|fast|limp|variable] [--body average|short|tall|random]``.

Presets (docs/simulator.md): ``--rig`` replaces ``--sensors``; ``--gait`` and ``--body`` set the
subject, and an explicit ``--height`` / ``--speed`` wins over them.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from kinlog.errors import ParameterError
from kinlog.params import InvalidParameter

# the dataclass field a simulator error names -> the option the user typed
_OPTIONS = {"duration_s": "--seconds", "rate_hz": "--rate", "seed": "--seed", "subject.height_m": "--height",
            "subject.speed_mps": "--speed", "subject.cadence_spm": "--cadence", "faults": "--faults",
            "sensors": "--sensors", "rig": "--rig", "gait": "--gait", "body": "--body"}


def simulate(
    output: Path = typer.Option(..., "-o", "--output", help="SESSION/raw.mcap to create (never overwritten)"),
    sensors: int = typer.Option(5, "--sensors", help="number of Kinects (5 = the paper's Fig. 1 rig)"),
    seconds: float = typer.Option(60.0, "--seconds", help="session length, s"),
    rate: float = typer.Option(30.0, "--rate", help="frame rate of every sensor, Hz"),
    seed: int = typer.Option(0, "--seed", help="random seed (same seed and options = same file content)"),
    height: float | None = typer.Option(None, "--height", help="subject height, m (default 1.75 or --body)"),
    speed: float | None = typer.Option(None, "--speed", help="treadmill speed, m/s (default 1.1 or --gait)"),
    cadence: float | None = typer.Option(None, "--cadence", help="steps per minute (default: from speed and height)"),
    faults: str = typer.Option("all", "--faults",
                               help="all | none | comma list (noise,bias,occlusion,leg_swap,mirror,spikes,"
                                    "body_lost,drops,clock,second_person) | all,-name"),
    rrd: Path | None = typer.Option(None, "--rrd", help="also write a rerun .rrd of truth and sensor views"),
    rig: str | None = typer.Option(None, "--rig",
                                   help="rig preset: paper, front-back, arc3, far4 (replaces --sensors)"),
    gait: str = typer.Option("normal", "--gait", help="gait preset: normal, slow (0.6 m/s), fast (1.8 m/s), limp, "
                             "variable (stride-to-stride variability)"),
    body: str = typer.Option("average", "--body", help="body preset: average (1.75 m), short (1.50), tall (1.95), "
                                                        "random (a subject of its own drawn from --seed)"),
    joint_set: str = typer.Option("kinect_v2", "--joint-set",
                                  help="kinect_v2, or azure_kinect: the same session in Azure Kinect's 32 joints"),
) -> None:
    """Simulate a multi-Kinect treadmill walking session with ground truth and labelled faults."""
    from kinlog.adapters.simulate import (
        FaultConfig,
        RigConfig,
        SimConfig,
    )
    from kinlog.adapters.simulate.config import subject_preset
    from kinlog.tasks.simulate import run_simulate

    if sensors < 1:
        raise ParameterError(f"--sensors: need at least one sensor (got {sensors})")
    if seed < 0:
        raise ParameterError(f"--seed: must be >= 0 (got {seed})")
    try:
        config = SimConfig(
            duration_s=seconds, rate_hz=rate, seed=seed,
            subject=subject_preset(gait, body, seed, height_m=height, speed_mps=speed, cadence_spm=cadence),
            rig=RigConfig.preset(rig) if rig is not None else RigConfig.paper(sensors),
            faults=FaultConfig.from_names(faults),
        )
    except InvalidParameter as err:
        # name the option the user typed rather than the dataclass field (from the error's key)
        opt = _OPTIONS.get(err.key)
        raise (InvalidParameter(opt, err.detail) if opt else err) from err
    summary = run_simulate(config, output, rrd_path=rrd, joint_set=joint_set)
    con = Console()
    con.print(f"[bold]{output}[/bold]: {len(summary['sensors'])} sensors, {seconds:g} s at {rate:g} Hz, "
              f"seed {seed}, reference {summary['reference']}, session {summary['session_id']}")
    t = Table("sensor", "frames", "dropped", "body lost", "2nd person", "gross %", "snap", "drift", "spike",
              "leg swap", "mirrored", title="simulated faults")
    for s, d in summary["per_sensor"].items():
        jf, ff = d["joint_faults"], d["frame_faults"]
        t.add_row(s, str(d["frames"]), str(ff["DROPPED_BEFORE"]), str(ff["BODY_LOST"]), str(ff["SECOND_PERSON"]),
                  f"{100 * d['gross_fraction']:.1f}", str(jf["OCCLUDED_SNAP"]), str(jf["OCCLUDED_DRIFT"]),
                  str(jf["SPIKE"]), str(jf["LEG_SWAP"]), "yes" if jf["MIRRORED"] else "no")
    con.print(t)
    if rrd is not None:
        con.print(f"rerun log: {rrd}")


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)
