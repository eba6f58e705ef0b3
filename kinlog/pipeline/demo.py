"""``kinlog demo``: the default pipeline on the shipped demo recording, into a fresh folder.

The demo recording (``recordings/demo/raw.mcap``) and the pipeline (``pipelines/default.toml``)
are kinlog's package data (:mod:`kinlog.resources`), so the demo runs the same from an
installed wheel and from a source checkout.
"""

from __future__ import annotations

import datetime as _dt
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from kinlog import resources
from kinlog.errors import OutputError


def demo_recording() -> Path:
    """The shipped demo ``raw.mcap``; raises InputError when it is not shipped."""
    return resources.demo_recording()


def default_pipeline_file() -> Path:
    """The shipped ``default.toml``; raises ParameterError when it is not shipped."""
    return resources.shipped_pipeline("default")


def fresh_folder(out: Path | None, *, now: _dt.datetime | None = None) -> Path:
    """The demo's output folder, created empty.

    ``out`` may not exist or be an empty folder; otherwise OutputError (an existing
    non-empty folder is never overwritten). Without ``out``: ``./kinlog-demo-<timestamp>``
    (with ``-2``, ``-3``... if that exists).
    """
    if out is not None:
        out = Path(out)
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            msg = f"{out}: exists and is not an empty folder; the demo writes into a fresh folder only"
            raise OutputError(msg)
        out.mkdir(parents=True, exist_ok=True)
        return out
    stamp = (now or _dt.datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path.cwd() / f"kinlog-demo-{stamp}"
    cand, i = base, 1
    while cand.exists():
        i += 1
        cand = base.with_name(f"{base.name}-{i}")
    cand.mkdir(parents=True)
    return cand


@dataclass
class DemoResult:
    session_dir: Path
    report_json: Path | None
    files: list[Path] = field(default_factory=list)
    blueprint: Path | None = None
    view_command: list[str] = field(default_factory=list)


def run_demo(out: Path | None = None, *, force: bool = False, jobs: int | None = None) -> DemoResult:
    """Copy the demo recording into a fresh folder, run the default pipeline and the report
    (``jobs`` steps at a time, ``run_session``; None: 1, one after the other, as ``kinlog run``).

    Raises:
        InputError: the demo recording or the default pipeline is not shipped.
        OutputError: ``out`` exists and is not empty.
        KinlogError: whatever a stage raises.
    """
    from kinlog.pipeline.config import load_pipeline
    from kinlog.pipeline.runner import run_session
    from kinlog.viz.blueprint import BLUEPRINT_FILE, save_blueprint, view_command

    raw = demo_recording()
    pipeline = load_pipeline(default_pipeline_file())
    folder = fresh_folder(out)
    shutil.copyfile(raw, folder / "raw.mcap")
    if raw.with_suffix(".rrd").is_file():  # the recording's own /raw log, when shipped with it
        shutil.copyfile(raw.with_suffix(".rrd"), folder / "raw.rrd")
    run = run_session(pipeline, folder, force=force, jobs=jobs or 1)
    bp = save_blueprint(folder / BLUEPRINT_FILE)
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    report = Path(run.report_json) if run.report_json else (folder / "report.json")
    return DemoResult(folder, report if report.exists() else None, files, bp, view_command(folder, bp))
