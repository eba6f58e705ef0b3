"""The session layout: the stages side by side on one time cursor, the report's series below.

Top row: one 3D view per stage (``/raw`` and ``/clean`` in the sensors' camera frames,
``/aligned`` and ``/fused`` in the levelled reference frame; the fused view draws the fused
skeleton over the aligned inputs); bottom row: the report's knee flexion, step width and
fusion weights (``/report/...``); the time panel on ``session_time``. Opening a session's
``.rrd`` files together gives one recording (one recording id per session); ``kinlog view``
sends this blueprint last and makes it active, and the stage files carry their own layouts
only as defaults, so nothing overrides it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from kinlog.io.atomic import atomic_path
from kinlog.viz.rr import APP_ID, TIMELINE, disable_analytics_env

STAGES = ("raw", "clean", "aligned", "fused")

# aligned.rrd's entities that are not skeletons (entity filters take no wildcard mid-path)
_ALIGNED_NOT_3D = ["- /aligned/residuals/**", "- /aligned/clock/**", "- /aligned/leg_swaps/**", "- /aligned/summary"]
# what each stage's 3D view shows (entities outside the origin are drawn in the origin's frame)
VIEW_CONTENTS = {
    "raw": ["/raw/**", "- /raw/gross_joints/**"],
    "clean": ["/clean/**", "- /clean/fig5a/**", "- /clean/rejected_per_frame/**"],
    "aligned": ["/aligned/**", *_ALIGNED_NOT_3D],
    "fused": ["/fused/body/**", "/fused/sensors/**", "/fused/cross_view/**", "/aligned/**", "- /aligned/sensors/**",
              *_ALIGNED_NOT_3D],
}
# where the 3D views look from: camera frames (x left, y up, z forward; the subject 2-3 m
# ahead), and the levelled reference frame (floor at y = 0, the subject ~2.5 m ahead of the
# reference camera, the other cameras around it)
CAMERA_EYE = rrb.EyeControls3D(position=(0.0, 0.6, -1.6), look_target=(0.0, -0.1, 2.6), eye_up=(0.0, 1.0, 0.0))
LEVEL_EYE = rrb.EyeControls3D(position=(-1.8, 2.0, -0.2), look_target=(0.0, 0.8, 2.6), eye_up=(0.0, 1.0, 0.0))
EYES = {"raw": CAMERA_EYE, "clean": CAMERA_EYE, "aligned": LEVEL_EYE, "fused": LEVEL_EYE}
# the gait plots show +-3 s around the time cursor (a whole session of strides is a solid band)
AROUND_CURSOR = rrb.TimeAxis(view_range=rr.TimeRange(start=rr.TimeRangeBoundary.cursor_relative(seconds=-3.0),
                                                     end=rr.TimeRangeBoundary.cursor_relative(seconds=3.0)))
# the report's series the session layout plots: the project's fusion and, when simulated, the truth
SERIES_CONTENTS = ["$origin/kinlog/**", "$origin/truth/**"]
VIEW_NAMES = {
    "raw": "raw (camera frames)",
    "clean": "clean (red = rejected)",
    "aligned": "aligned (levelled reference frame)",
    "fused": "fused (magenta) over the inputs",
}


INPUT_RADIUS_IN_FUSED_VIEW = 0.007  # m: the inputs' joints small, so the fused skeleton is on top


def fused_view_overrides(sensors: Sequence[str]) -> dict[str, rr.Points3D]:
    """The fused view draws the aligned inputs with small joints (their bones unchanged)."""
    return {f"/aligned/{s}": rr.Points3D.from_fields(radii=[INPUT_RADIUS_IN_FUSED_VIEW]) for s in sensors}


def blueprint(sensors: Sequence[str] = ()) -> rrb.Blueprint:
    """The kinlog session blueprint; ``sensors`` (the session's) lets the fused view draw the
    aligned inputs smaller than the fused skeleton."""
    overrides: dict[str, dict[str, rr.Points3D]] = {s: {} for s in STAGES}
    overrides["fused"] = fused_view_overrides(sensors)
    views_3d = [rrb.Spatial3DView(origin=f"/{s}", name=VIEW_NAMES[s], contents=VIEW_CONTENTS[s], eye_controls=EYES[s],
                                  # rerun types the keys EntityPath | str (a Mapping's key is invariant)
                                  overrides=overrides[s] or None)  # type: ignore[arg-type]
                for s in STAGES]
    series = [
        rrb.TimeSeriesView(origin="/report/knee_flexion", name="knee flexion (deg, 0 = straight): kinlog, truth",
                           contents=SERIES_CONTENTS, axis_x=AROUND_CURSOR),
        rrb.TimeSeriesView(origin="/report/step_width", name="step width (m): kinlog, truth", contents=SERIES_CONTENTS,
                           axis_x=AROUND_CURSOR),
        rrb.TimeSeriesView(origin="/report/weights", name="fusion weights"),
    ]
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*views_3d), rrb.Horizontal(*series), row_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
    )


def save_blueprint(path: str | Path, sensors: Sequence[str] = ()) -> Path:
    """Write the blueprint as an ``.rbl`` file (application id ``kinlog``); returns the path."""
    disable_analytics_env()
    path = Path(path)
    with atomic_path(path) as tmp:
        # rerun insists on the .rbl suffix for what it writes
        rbl = tmp.with_name(tmp.name + ".rbl")
        blueprint(sensors).save(APP_ID, rbl)
        rbl.replace(tmp)
    return path


BLUEPRINT_FILE = "kinlog.rbl"
# the order in which a session's .rrd files are given to the viewer
RRD_ORDER = ("raw.rrd", "clean.rrd", "aligned.rrd", "fused.rrd", "report.rrd")


def session_rrds(session_dir: str | Path) -> list[Path]:
    """A session's ``.rrd`` files, stage order first, then any others by name."""
    d = Path(session_dir)
    found = sorted(p for p in d.glob("*.rrd") if not p.name.startswith("."))
    rank = {n: i for i, n in enumerate(RRD_ORDER)}
    return sorted(found, key=lambda p: (rank.get(p.name, len(RRD_ORDER)), p.name))


def rerun_executable() -> str:
    """The ``rerun`` viewer that ships with rerun-sdk: beside this Python, else on PATH."""
    import shutil
    import sys

    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return str(beside)
    return shutil.which("rerun") or "rerun"


def view_command(session_dir: str | Path, blueprint_path: str | Path | None = None) -> list[str]:
    """argv that opens the session's ``.rrd`` files with the blueprint in the rerun viewer."""
    files = [str(p) for p in session_rrds(session_dir)]
    bp = [str(blueprint_path)] if blueprint_path else []
    return ["rerun", *files, *bp]


def has_display(env: dict[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a native viewer window can open: macOS/Windows, or DISPLAY / WAYLAND_DISPLAY set."""
    import os
    import sys

    env = dict(os.environ) if env is None else env
    platform = sys.platform if platform is None else platform
    if platform == "darwin" or platform.startswith("win"):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))
