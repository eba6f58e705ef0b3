"""Run a pipeline over one session folder, incrementally.

``SESSION/raw.mcap -> clean.mcap -> aligned.mcap -> fused.mcap -> report.md/report.json``, each
stage also writing an ``.rrd`` named after its output (``clean.rrd``, ``aligned.rrd``,
``fused.rrd``, ``report.rrd``). A stage is skipped when its existing output's
provenance records the same parameters and the same SHA-256 of every input as now (and its
``.rrd`` exists when rerun logs are wanted); ``force`` redoes every stage. The report has no
MCAP provenance of its own, so the runner keeps the hashes it was made from in
``SESSION/run.json`` (written atomically after every run, with what ran and how long it took).

With ``[clean.cross_view] enabled`` the clean step is two passes: ``raw.mcap -> clean.pass1.mcap
-> aligned.pass1.mcap`` (per-sensor cleaning and a first align), then ``clean --cross-view``
-> ``clean.mcap`` (its provenance lists ``aligned.pass1.mcap`` as an input); align then runs on
the final ``clean.mcap`` as usual.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from kinlog.errors import InputError, KinlogError, ParameterError
from kinlog.io import Recording, session_id_of, sha256_file
from kinlog.io.atomic import atomic_write_text, remove_stale_temporaries
from kinlog.pipeline.config import Pipeline, canonical_json, params_json
from kinlog.pipeline.lock import session_lock
from kinlog.pipeline.preflight import preflight

log = logging.getLogger(__name__)

RAW = "raw.mcap"
RUN_RECORD = "run.json"
REPORT_JSON = "report.json"
# stage -> (input file, output file); the order is the order of the pipeline
STAGE_FILES: dict[str, tuple[str, str]] = {
    "clean": (RAW, "clean.mcap"),
    "align": ("clean.mcap", "aligned.mcap"),
    "fuse": ("aligned.mcap", "fused.mcap"),
}
STEPS = (*STAGE_FILES, "report")
# with [clean.cross_view] enabled the clean step is clean -> align -> clean --cross-view; the
# first pass keeps its files under these names
CLEAN_PASS1 = "clean.pass1.mcap"
ALIGNED_PASS1 = "aligned.pass1.mcap"
# files the report reads; a change to any of them makes the report stale
REPORT_INPUTS = (RAW, "clean.mcap", "aligned.mcap", "fused.mcap", "reference.mcap")  # reference: issue 15

Progress = Callable[[str, str, str], None]
"""``progress(step, event, detail)``: event is ``start``, ``ran`` or ``skipped``."""


@dataclass
class StageRun:
    """What happened to one step of one session.

    Attributes:
        stage: clean, align, fuse or report.
        status: ``ran`` or ``skipped``.
        reason: why it ran or was skipped (``parameters changed``, ``inputs and parameters unchanged``).
        seconds: wall time of the step (0 when skipped).
        output: the step's main output file.
        summary: the task's summary dict (empty when skipped).
    """

    stage: str
    status: str
    reason: str
    seconds: float
    output: str
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass
class SessionRun:
    """The result of ``run_session``."""

    session_dir: str
    session_id: str
    pipeline: str
    stages: list[StageRun]
    seconds: float
    report_json: str | None = None

    def step(self, name: str) -> StageRun | None:
        return next((s for s in self.stages if s.stage == name), None)

    @property
    def ran(self) -> list[str]:
        return [s.stage for s in self.stages if s.status == "ran"]

    @property
    def skipped(self) -> list[str]:
        return [s.stage for s in self.stages if s.status == "skipped"]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


# --- the task table ------------------------------------------------------------------------


@dataclass(frozen=True)
class LazyTask:
    """A task function named by module and attribute, imported at its first call: a run whose
    stages are all up to date imports no task, stage or viewer module (and the table pickles)."""

    module: str
    name: str

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return getattr(importlib.import_module(self.module), self.name)(*args, **kwargs)


def default_tasks() -> dict[str, Callable[..., Any]]:
    """The real task functions, imported on first use (``kinlog.tasks.<stage>.run_<stage>``)."""
    out: dict[str, Callable[..., Any]] = {stage: LazyTask(f"kinlog.tasks.{stage}", f"run_{stage}")
                                          for stage in STAGE_FILES}
    out["report"] = run_report
    out["preflight"] = preflight
    return out


def run_report(session_dir: Path, options: Any, *, rrd: bool = True, pipeline: str = "") -> dict[str, Any]:
    """``report.md``/``report.json``/figures (and ``report.rrd``) of a session: ``kinlog.report.write_report``."""
    from kinlog.report import write_report

    return write_report(Path(session_dir), figures=bool(getattr(options, "figures", True)), rrd=rrd,
                        pipeline=pipeline)


# --- running -------------------------------------------------------------------------------


def run_session(
    pipeline: Pipeline,
    session_dir: str | Path,
    *,
    force: bool = False,
    rrd: bool = True,
    progress: Progress | None = None,
    tasks: Mapping[str, Callable[..., Any]] | None = None,
) -> SessionRun:
    """``run_steps`` under the session's lock (one writer per session, ``kinlog.pipeline.lock``),
    after the pipeline is checked against the data (``kinlog.pipeline.preflight``) and the
    temporaries of killed runs are removed; nothing is written when a check fails.

    Raises OutputError when another run holds the session; as ``run_steps`` otherwise.
    """
    sdir = Path(session_dir)
    _check_session_folder(sdir)
    table = dict(tasks) if tasks is not None else default_tasks()
    if "preflight" in table:  # a test's table of fake tasks has none
        table["preflight"](pipeline, sdir / RAW)
    with session_lock(sdir):
        remove_stale_temporaries(sdir)
        return run_steps(pipeline, sdir, force=force, rrd=rrd, progress=progress, tasks=table)


def _check_session_folder(sdir: Path) -> None:
    if not sdir.is_dir():
        raise InputError(f"{sdir}: session folder not found (give the folder that holds {RAW})")
    if not (sdir / RAW).is_file():
        raise InputError(f"{sdir}: no {RAW} in the session folder "
                         "(make one with kinlog simulate, kinlog import or kinlog merge)")


def run_steps(
    pipeline: Pipeline,
    session_dir: str | Path,
    *,
    force: bool = False,
    rrd: bool = True,
    progress: Progress | None = None,
    tasks: Mapping[str, Callable[..., Any]] | None = None,
) -> SessionRun:
    """Run clean -> align -> fuse -> report over ``session_dir``, skipping up-to-date steps.

    Args:
        pipeline: the validated pipeline (``load_pipeline``).
        session_dir: a folder holding ``raw.mcap``; outputs are written beside it.
        force: redo every step even when up to date.
        rrd: write each stage's ``.rrd`` (a stage whose ``.rrd`` is missing is not up to date).
        progress: called as ``progress(step, event, detail)``.
        tasks: step name -> task function, replacing the real ones (tests).

    Raises:
        InputError: the folder or its ``raw.mcap`` is missing; any KinlogError of a stage.
    """
    t_start = time.perf_counter()
    sdir = Path(session_dir)
    _check_session_folder(sdir)
    _check_calibration(pipeline)
    table = dict(tasks) if tasks is not None else default_tasks()
    hashes = _Hashes()
    notify = progress or (lambda step, event, detail: None)
    steps: list[StageRun] = []
    upstream_ran = False

    for stage, (inp_name, out_name) in STAGE_FILES.items():
        inp, out = sdir / inp_name, sdir / out_name
        # the .rrd is named after the output (clean.rrd, aligned.rrd, fused.rrd; DESIGN.md)
        rrd_path = out.with_suffix(".rrd") if rrd else None
        params = pipeline.stage_params(stage)
        if stage == "clean" and _cross_view_enabled(params):
            run_step = _run_two_pass_clean(pipeline, sdir, table, hashes, force, rrd_path, notify)
            upstream_ran |= run_step.status == "ran"
            steps.append(run_step)
            continue
        if force:
            fresh, why = False, "forced"
        else:
            fresh, why = _stage_is_fresh(stage, inp, out, params, rrd_path, hashes)
        if fresh:
            steps.append(StageRun(stage, "skipped", why, 0.0, str(out)))
            notify(stage, "skipped", why)
            log.info("%s: %s skipped (%s)", sdir, stage, why)
            continue
        notify(stage, "start", why)
        t0 = time.perf_counter()
        summary = table[stage](inp, out, params, rrd_path=rrd_path, pipeline=pipeline.name)
        dt = time.perf_counter() - t0
        hashes.forget(out)
        upstream_ran = True
        steps.append(StageRun(stage, "ran", why, dt, str(out), _plain(summary)))
        notify(stage, "ran", f"{dt:.2f} s")

    record = _read_run_record(sdir)
    report_json: str | None = None
    if pipeline.report.enabled:
        inputs = {n: hashes.get(sdir / n) for n in REPORT_INPUTS if (sdir / n).exists()}
        options = canonical_json(asdict(pipeline.report))
        if force:
            fresh, why = False, "forced"
        else:
            fresh, why = _report_is_fresh(sdir, record, inputs, options, rrd, upstream_ran)
        if fresh:
            steps.append(StageRun("report", "skipped", why, 0.0, str(sdir / REPORT_JSON)))
            notify("report", "skipped", why)
        else:
            notify("report", "start", why)
            t0 = time.perf_counter()
            summary = table["report"](sdir, pipeline.report, rrd=rrd, pipeline=pipeline.name)
            dt = time.perf_counter() - t0
            steps.append(StageRun("report", "ran", why, dt, str(sdir / REPORT_JSON), _plain(summary)))
            notify("report", "ran", f"{dt:.2f} s")
            record["report"] = {"inputs": inputs, "options": options, "rrd": rrd}
        if (sdir / REPORT_JSON).exists():
            report_json = str(sdir / REPORT_JSON)

    run = SessionRun(
        session_dir=str(sdir), session_id=_session_id(sdir), pipeline=pipeline.name,
        stages=steps, seconds=time.perf_counter() - t_start, report_json=report_json,
    )
    record.update({"pipeline": pipeline.name, "pipeline_file": pipeline.source, "last_run": run.to_json()})
    atomic_write_text(sdir / RUN_RECORD, json.dumps(record, indent=2, sort_keys=True, default=str) + "\n")
    return run


def _check_calibration(pipeline: Pipeline) -> None:
    """A rig calibration named by ``[align] calibration`` (or ``--calibration``) must be readable
    and map into the align reference, before any stage runs (FormatError/InputError/ParameterError
    naming the file)."""
    path = getattr(pipeline.align, "calibration", "")
    if not path:
        return
    from kinlog.stages.align.calibfile import load_calibration_file

    cals = load_calibration_file(path)
    ref = getattr(pipeline.align, "reference", None)
    other = {c.reference for c in cals.values()}
    if ref not in (None, "auto") and other != {ref}:  # auto: the file's reference is used
        raise ParameterError(f"{path}: the calibration maps into {', '.join(sorted(other))}, but [align] reference "
                             f"is {ref!r}")


def _cross_view_enabled(params: Any) -> bool:
    """Whether the clean parameters ask for the cross-view pass (``[clean.cross_view] enabled``)."""
    cv = getattr(params, "cross_view", None)
    return bool(getattr(cv, "enabled", False))


def _no_foxglove(params: Any) -> Any:
    """The first-pass align writes no Foxglove channels (an intermediate file nobody views)."""
    if (dataclasses.is_dataclass(params) and not isinstance(params, type)
            and any(f.name == "foxglove" for f in dataclasses.fields(params))):
        return dataclasses.replace(params, foxglove=False)
    return params


def _run_two_pass_clean(pipeline: Pipeline, sdir: Path, table: Mapping[str, Callable[..., Any]], hashes: _Hashes,
                        force: bool, rrd_path: Path | None, notify: Progress) -> StageRun:
    """The clean step with the cross-view pass: clean -> align (first pass, ``CLEAN_PASS1`` and
    ``ALIGNED_PASS1``, no .rrd) -> clean --cross-view (``clean.mcap``, recording the first-pass
    aligned file as an input). Each sub-step is skipped when up to date; one StageRun."""
    raw, clean1, aligned1 = sdir / RAW, sdir / CLEAN_PASS1, sdir / ALIGNED_PASS1
    out = sdir / STAGE_FILES["clean"][1]
    params = pipeline.stage_params("clean")
    subs = [
        ("clean", raw, clean1, params, None, {}),
        ("align", clean1, aligned1, _no_foxglove(pipeline.stage_params("align")), None, {}),
        ("clean", raw, out, params, rrd_path, {"cross_view_path": aligned1}),
    ]
    ran: list[str] = []
    seconds = 0.0
    summary: Any = {}
    first_why = ""
    for stage, inp, outp, prm, rrd_p, kw in subs:
        fresh, why = (False, "forced") if force else _stage_is_fresh(stage, inp, outp, prm, rrd_p, hashes)
        if fresh:
            log.info("%s: %s -> %s skipped (%s)", sdir, stage, outp.name, why)
            continue
        if not ran:
            first_why = f"{outp.name}: {why}"
            notify("clean", "start", first_why)
        t0 = time.perf_counter()
        summary = table[stage](inp, outp, prm, rrd_path=rrd_p, pipeline=pipeline.name, **kw)
        seconds += time.perf_counter() - t0
        hashes.forget(outp)
        ran.append(outp.name)
    if not ran:
        why = "inputs and parameters unchanged"
        notify("clean", "skipped", why)
        return StageRun("clean", "skipped", why, 0.0, str(out))
    notify("clean", "ran", f"{seconds:.2f} s")
    if ran[-1] != out.name:  # the first pass re-made identical files: clean.mcap was up to date
        summary = {}
    return StageRun("clean", "ran", f"{first_why} (ran {', '.join(ran)})", seconds, str(out), _plain(summary))


# --- freshness -----------------------------------------------------------------------------


class _Hashes:
    """SHA-256 of files, each computed once per run (a 1-hour raw.mcap takes a while)."""

    def __init__(self) -> None:
        self._cache: dict[Path, str] = {}

    def get(self, path: Path) -> str:
        key = path.resolve()
        if key not in self._cache:
            self._cache[key] = sha256_file(key)
        return self._cache[key]

    def forget(self, path: Path) -> None:
        self._cache.pop(path.resolve(), None)


def _stage_is_fresh(stage: str, inp: Path, out: Path, params: Any, rrd_path: Path | None,
                    hashes: _Hashes) -> tuple[bool, str]:
    """(up to date?, why) for one stage, from its existing output's provenance."""
    if not out.exists():
        return False, f"no {out.name} yet"
    if not inp.exists():
        return False, f"no {inp.name}"  # the task will raise the clear error
    try:
        prov = Recording(out).provenance
    except KinlogError as err:
        return False, f"existing {out.name} is unreadable ({err})"
    if prov is None or prov.stage != stage:
        return False, f"existing {out.name} has no {stage} provenance"
    if canonical_json(prov.params) != params_json(params):
        return False, "parameters changed"
    recorded = {i.get("name", ""): i for i in prov.inputs}
    if inp.name not in recorded:
        return False, f"{out.name} does not record {inp.name} as its input"
    for name, entry in recorded.items():
        path = inp if name == inp.name else _locate(entry, out.parent)
        if path is None:
            return False, f"input {name} is gone"
        if hashes.get(path) != entry.get("sha256"):
            return False, f"{name} changed"
    if rrd_path is not None and not rrd_path.exists():
        return False, f"no {rrd_path.name}"
    return True, "inputs and parameters unchanged"


def _locate(entry: Mapping[str, str], session_dir: Path) -> Path | None:
    """Where a recorded input is now: its recorded path (relative to the output's folder, or
    as given by older files), else beside the output (moved archive)."""
    rec = entry.get("path")
    for cand in (session_dir / rec if rec else None, rec, session_dir / entry.get("name", "")):
        if cand and Path(cand).is_file():
            return Path(cand)
    return None


def _report_is_fresh(sdir: Path, record: Mapping[str, Any], inputs: Mapping[str, str], options: str,
                     rrd: bool, upstream_ran: bool) -> tuple[bool, str]:
    if upstream_ran:
        return False, "a stage ran"
    if not (sdir / REPORT_JSON).exists():
        return False, f"no {REPORT_JSON} yet"
    prev = record.get("report")
    if not isinstance(prev, Mapping):
        return False, f"no record of what {REPORT_JSON} was made from"
    if prev.get("options") != options:
        return False, "report options changed"
    if prev.get("inputs") != dict(inputs):
        changed = sorted(k for k in set(inputs) | set(prev.get("inputs", {}))
                         if inputs.get(k) != prev.get("inputs", {}).get(k))
        return False, f"{', '.join(changed)} changed"
    if rrd and not prev.get("rrd", False):
        return False, "no report.rrd yet"
    return True, "inputs and options unchanged"


def _read_run_record(sdir: Path) -> dict[str, Any]:
    path = sdir / RUN_RECORD
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        log.warning("%s: unreadable, starting a new run record", path)
        return {}
    return data if isinstance(data, dict) else {}


def _session_id(sdir: Path) -> str:
    try:
        prov = Recording(sdir / RAW).provenance
    except KinlogError:
        return ""
    return session_id_of(prov, sdir / RAW)


def _plain(summary: Any) -> dict[str, Any]:
    """A task summary as plain JSON values (numpy scalars and arrays become numbers and lists)."""
    if not isinstance(summary, Mapping):
        return {}
    from kinlog.io.provenance import _jsonable

    return json.loads(json.dumps(dict(summary), default=_jsonable))
