"""Run a pipeline over one session folder, incrementally, by walking its steps.

The steps are data (``kinlog.pipeline.steps.build_steps``): ``raw.mcap -> clean.mcap ->
aligned.mcap -> fused.mcap``, the paper's baselines (``fused.awf.mcap``, ``fused.ro-af.mcap``,
``fused.ro-awf.mcap``) and ``report.md/report.json``; each stage also writes an ``.rrd`` named
after its output (``clean.rrd``, ``aligned.rrd``, ``fused.rrd``, ``report.rrd``; the baselines
and the first pass of a two-pass clean write none). A step is skipped when its existing
output's provenance records the same stage, parameters and SHA-256 of every input as now (and
its ``.rrd`` exists when rerun logs are wanted); ``force`` redoes every step. The report has no
MCAP provenance of its own, so the runner keeps the hashes it was made from in
``SESSION/run.json`` (written atomically after every run, with what ran and how long it took),
and a report is stale whenever a step before it ran.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from kinlog.errors import InputError, KinlogError, ParameterError
from kinlog.io.atomic import atomic_write_text, remove_stale_temporaries
from kinlog.io.cache import active as series_cache
from kinlog.io.peek import file_key, read_provenance
from kinlog.io.provenance import session_id_of, sha256_file
from kinlog.layout import ALIGNED, RAW, REPORT_JSON
from kinlog.pipeline.config import Pipeline, build_params, canonical_json, params_class, params_json
from kinlog.pipeline.lock import session_lock
from kinlog.pipeline.steps import Step, baseline_steps, build_steps

log = logging.getLogger(__name__)

RUN_RECORD = "run.json"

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
        cpu_seconds: CPU time of the process that ran the step, over the step (0 when skipped;
            with ``jobs`` > 1 the worker's).
    """

    stage: str
    status: str
    reason: str
    seconds: float
    output: str
    summary: dict[str, Any] = field(default_factory=dict)
    cpu_seconds: float = 0.0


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


# Each wrapper imports its task where it is called: a run whose steps are all up to date imports
# no task, stage or viewer module, and the table pickles (batch workers receive it).


def clean_task(*args: Any, **kwargs: Any) -> Any:
    """``kinlog.tasks.clean.run_clean``."""
    from kinlog.tasks.clean import run_clean

    return run_clean(*args, **kwargs)


def align_task(*args: Any, **kwargs: Any) -> Any:
    """``kinlog.tasks.align.run_align``."""
    from kinlog.tasks.align import run_align

    return run_align(*args, **kwargs)


def realign_task(*args: Any, **kwargs: Any) -> Any:
    """``kinlog.tasks.realign.run_realign`` (the AWF baseline's align with the session's calibrations)."""
    from kinlog.tasks.realign import run_realign

    return run_realign(*args, **kwargs)


def fuse_task(*args: Any, **kwargs: Any) -> Any:
    """``kinlog.tasks.fuse.run_fuse``."""
    from kinlog.tasks.fuse import run_fuse

    return run_fuse(*args, **kwargs)


def preflight_task(*args: Any, **kwargs: Any) -> Any:
    """``kinlog.pipeline.preflight.preflight`` (the pipeline checked against the raw recording)."""
    from kinlog.pipeline.preflight import preflight

    return preflight(*args, **kwargs)


def import_task_modules(task: str, logs: bool) -> None:
    """Import what the real ``task`` imports on first use (and its rerun-log modules when
    ``logs``). With jobs > 1 the runner does it before it forks a step (kinlog.pipeline.parallel),
    once, instead of every worker importing them again; the modules are named here, not built
    from strings, so the layer checks see them."""
    # each import is for its side effect: the module loaded in this process
    if task == "clean":
        import kinlog.tasks.clean  # noqa: F401
    if task in ("align", "realign"):
        import kinlog.tasks.align  # noqa: F401
        import kinlog.tasks.realign  # noqa: F401
    if task == "fuse":
        import kinlog.tasks.fuse  # noqa: F401
    if task == "report":
        import kinlog.report  # noqa: F401
        import kinlog.report.build  # noqa: F401
        import kinlog.report.figures  # noqa: F401
        import kinlog.report.markdown  # noqa: F401
    if not logs:
        return
    import kinlog.viz.session  # noqa: F401
    if task == "clean":
        import kinlog.viz.clean  # noqa: F401
    if task in ("align", "realign"):
        import kinlog.viz.align  # noqa: F401
    if task == "fuse":
        import kinlog.viz.fuse  # noqa: F401
        import kinlog.viz.level  # noqa: F401
    if task == "report":
        import kinlog.viz.report  # noqa: F401


def default_tasks() -> dict[str, Callable[..., Any]]:
    """The real task functions by task name (``Step.task``), each imported on first use."""
    return {"clean": clean_task, "align": align_task, "realign": realign_task, "fuse": fuse_task,
            "report": run_report, "preflight": preflight_task}


def _task_table(tasks: Mapping[str, Callable[..., Any]] | None) -> dict[str, Callable[..., Any]]:
    """The given task table (tests' fakes) or the real one."""
    return dict(tasks) if tasks is not None else default_tasks()


def _quiet(step: str, event: str, detail: str) -> None:
    """A ``Progress`` that reports nothing."""


def run_report(session_dir: Path, options: Any, *, rrd: bool = True, pipeline: str = "") -> dict[str, Any]:
    """``report.md``/``report.json``/figures (and ``report.rrd``) of a session: ``kinlog.report.write_report``."""
    from kinlog.report import write_report

    return write_report(Path(session_dir), figures=bool(getattr(options, "figures", True)), rrd=rrd,
                        pipeline=pipeline, chunk_s=float(getattr(options, "chunk_s", 120.0)))


# --- running -------------------------------------------------------------------------------


def run_session(
    pipeline: Pipeline,
    session_dir: str | Path,
    *,
    force: bool = False,
    rrd: bool = True,
    progress: Progress | None = None,
    tasks: Mapping[str, Callable[..., Any]] | None = None,
    jobs: int = 1,
) -> SessionRun:
    """``run_steps`` under the session's lock (one writer per session, ``kinlog.pipeline.lock``),
    after the pipeline is checked against the data (``kinlog.pipeline.preflight``; not when every
    step is up to date: a no-op re-run reads no data) and the temporaries of killed runs are
    removed; nothing is written when a check fails. ``jobs``: as in ``run_steps``.

    Raises OutputError when another run holds the session; as ``run_steps`` otherwise.
    """
    sdir = Path(session_dir)
    if jobs < 1:
        raise ParameterError(f"jobs must be >= 1, got {jobs}")
    _check_session_folder(sdir)
    table = _task_table(tasks)
    check = table.get("preflight")  # a test's table of fake tasks has none
    if check is not None and not _up_to_date(pipeline, sdir, table, force=force, rrd=rrd):
        check(pipeline, sdir / RAW)
    with session_lock(sdir):
        remove_stale_temporaries(sdir)
        return run_steps(pipeline, sdir, force=force, rrd=rrd, progress=progress, tasks=table, jobs=jobs)


def _up_to_date(pipeline: Pipeline, sdir: Path, table: Mapping[str, Callable[..., Any]], *, force: bool,
                rrd: bool) -> bool:
    """Whether every step of the run would be skipped (then the data need not be checked; the
    files' hashes computed here are not computed again by the walk)."""
    if force:
        return False
    walk = _Walk(sdir, table, pipeline.name, rrd, False, _quiet, _read_run_record(sdir))
    return all(walk.freshness(step, walk.rrd_path(step))[0] for step in build_steps(pipeline))


def run_baselines(session_dir: str | Path, *, force: bool = False,
                  tasks: Mapping[str, Callable[..., Any]] | None = None) -> list[StageRun]:
    """The paper's baseline steps over a session made before (``kinlog report``), under its lock:
    the default clean and fuse classes' paper settings and the align parameters its aligned.mcap
    records. A step whose inputs are not there is left out (the report names the missing file);
    up-to-date ones are skipped. Returns what ran or was skipped.

    Raises InputError when ``session_dir`` is not a folder; any KinlogError of a stage.
    """
    sdir = Path(session_dir)
    if not sdir.is_dir():
        raise InputError(f"{sdir}: not a session folder")
    steps = baseline_steps(params_class("clean")(), _recorded_align_params(sdir / ALIGNED), params_class("fuse")())
    with session_lock(sdir):
        walk = _Walk(sdir, _task_table(tasks), "", False, force, _quiet, {})
        with series_cache():
            return [walk.run(s) for s in steps if all((sdir / n).exists() for n in s.inputs)]


def _recorded_align_params(aligned: Path) -> Any:
    """The align parameters ``aligned`` records (the defaults when it is missing, records none or
    records ones this version cannot rebuild)."""
    cls = params_class("align")
    try:
        prov = read_provenance(aligned) if aligned.exists() else None
    except KinlogError:
        prov = None
    if prov is None or not prov.params:
        return cls()
    try:
        return build_params(cls, prov.params, "align", str(aligned))
    except KinlogError as err:  # parameters of another kinlog version
        log.warning("%s: align parameters not rebuilt (%s); the AWF baseline uses the defaults", aligned, err)
        return cls()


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
    steps: list[Step] | None = None,
    jobs: int = 1,
) -> SessionRun:
    """Walk the pipeline's steps (``build_steps``) over ``session_dir``, skipping up-to-date ones.

    Args:
        pipeline: the validated pipeline (``load_pipeline``).
        session_dir: a folder holding ``raw.mcap``; outputs are written beside it.
        force: redo every step even when up to date.
        rrd: write each stage's ``.rrd`` (a stage whose ``.rrd`` is missing is not up to date).
        progress: called as ``progress(step, event, detail)``.
        tasks: task name -> task function, replacing the real ones (tests).
        steps: the steps to walk instead of ``build_steps(pipeline)``.
        jobs: steps run at the same time, each in a forked worker process
            (``kinlog.pipeline.parallel``; the same files as with 1); 1 walks them in order in
            this process.

    Raises:
        InputError: the folder or its ``raw.mcap`` is missing; any KinlogError of a stage.
        ParameterError: ``jobs`` below 1.
    """
    t_start = time.perf_counter()
    sdir = Path(session_dir)
    _check_session_folder(sdir)
    _check_calibration(pipeline)
    if jobs < 1:
        raise ParameterError(f"jobs must be >= 1, got {jobs}")
    walk = _Walk(sdir, _task_table(tasks), pipeline.name, rrd, force, progress or _quiet, _read_run_record(sdir))
    todo = steps if steps is not None else build_steps(pipeline)
    with series_cache():  # each file decoded at most once, a step's series handed to the next (kinlog.io.cache)
        if jobs == 1:
            runs = [walk.run(step) for step in todo]
        else:
            from kinlog.pipeline.parallel import run_parallel

            runs = run_parallel(walk, todo, jobs)
    report = sdir / REPORT_JSON
    run = SessionRun(
        session_dir=str(sdir), session_id=_session_id(sdir), pipeline=pipeline.name, stages=runs,
        seconds=time.perf_counter() - t_start,
        report_json=str(report) if pipeline.report.enabled and report.exists() else None,
    )
    walk.record.update({"pipeline": pipeline.name, "pipeline_file": pipeline.source, "last_run": run.to_json()})
    atomic_write_text(sdir / RUN_RECORD, json.dumps(walk.record, indent=2, sort_keys=True, default=str) + "\n")
    return run


@dataclass
class _Walk:
    """One run's walk over the steps: what it hashed, whether a step ran, the run record."""

    sdir: Path
    table: Mapping[str, Callable[..., Any]]
    pipeline: str
    rrd: bool
    force: bool
    notify: Progress
    record: dict[str, Any]
    hashes: _Hashes = field(default_factory=lambda: _Hashes())
    ran: bool = False  # some step ran: a step without provenance (the report) is then stale
    reasons: dict[str, str] = field(default_factory=dict)  # why each started step runs

    def run(self, step: Step) -> StageRun:
        """Skip or run one step. Interrupted (Ctrl-C, SIGTERM: a BaseException that is not an
        Exception) after the step's files were renamed into place but before it was reported
        finished, the step is still reported finished (``progress(step, "ran", ...)``) before the
        interruption goes on: what the exit line calls finished is what is on disk."""
        before = self.versions(step)
        try:
            skipped = self.begin(step)
            if skipped is not None:
                return skipped
            t0, c0 = time.perf_counter(), time.process_time()
            summary = self.invoke(step)
            return self.finish(step, summary, time.perf_counter() - t0, time.process_time() - c0)
        except Exception:
            raise
        except BaseException:
            self.written_anyway(step, before)
            raise

    def versions(self, step: Step) -> dict[Path, tuple[str, int, int, int] | None]:
        """The identities of the step's files now (its output and its .rrd), to tell afterwards
        which ones it renamed into place (``written_anyway``)."""
        return _versions([p for p in (self.sdir / step.output, self.rrd_path(step)) if p is not None])

    def written_anyway(self, step: Step, before: Mapping[Path, tuple[str, int, int, int] | None]) -> bool:
        """Report the step finished when every one of its files is new since ``before`` (it was
        interrupted after renaming them into place); returns whether it was."""
        after = _versions(list(before))
        if all(after[p] is not None and after[p] != before[p] for p in before):
            self.notify(step.name, "ran", "written before the interruption")
            return True
        return False

    def begin(self, step: Step) -> StageRun | None:
        """The skipped StageRun of an up-to-date step (reported ``skipped``), or None after
        reporting that it starts."""
        fresh, why = (False, "forced") if self.force else self.freshness(step, self.rrd_path(step))
        if fresh:
            self.notify(step.name, "skipped", why)
            log.info("%s: %s skipped (%s)", self.sdir, step.name, why)
            return StageRun(step.name, "skipped", why, 0.0, str(self.sdir / step.output))
        self.reasons[step.name] = why
        self.notify(step.name, "start", why)
        return None

    def finish(self, step: Step, summary: Any, seconds: float, cpu: float) -> StageRun:
        """The StageRun of a step whose task returned ``summary`` after ``seconds`` of wall time
        and ``cpu`` seconds of CPU time."""
        out = self.sdir / step.output
        if not step.has_provenance:  # the report: run.json keeps the inputs it was made from
            self.record[step.name] = {"inputs": self.inputs(step), "options": params_json(step.params), "rrd": self.rrd}
        self.hashes.forget(out)
        self.ran = True
        self.notify(step.name, "ran", f"{seconds:.2f} s")
        return StageRun(step.name, "ran", self.reasons.pop(step.name, ""), seconds, str(out), _plain(summary),
                        round(cpu, 3))

    def preload(self, step: Step) -> None:
        """Import the modules the step's real task imports on first use (``import_task_modules``;
        nothing for a task the caller gave)."""
        if self.table.get(step.task) is default_tasks().get(step.task):
            import_task_modules(step.task, self.rrd_path(step) is not None or (not step.has_provenance and self.rrd))

    def rrd_path(self, step: Step) -> Path | None:
        """The step's .rrd when rerun logs are wanted: named after the output (clean.rrd,
        aligned.rrd, fused.rrd; DESIGN.md)."""
        return (self.sdir / step.output).with_suffix(".rrd") if self.rrd and step.rrd and step.has_provenance else None

    def freshness(self, step: Step, rrd_path: Path | None) -> tuple[bool, str]:
        if step.has_provenance:
            return _step_is_fresh(step, self.sdir, rrd_path, self.hashes)
        return _report_is_fresh(self.sdir, self.record.get(step.name), self.inputs(step), params_json(step.params),
                                self.rrd, self.ran)

    def invoke(self, step: Step) -> Any:
        """Call the step's task (the report: with the folder and its options); its summary."""
        if not step.has_provenance:
            return self.table[step.task](self.sdir, step.params, rrd=self.rrd, pipeline=self.pipeline)
        paths = {key: self.sdir / name for key, name in step.paths}
        return self.table[step.task](self.sdir / step.inputs[0], self.sdir / step.output, step.params,
                                     rrd_path=self.rrd_path(step), pipeline=self.pipeline, **paths)

    def inputs(self, step: Step) -> dict[str, str]:
        """name -> SHA-256 of the step's inputs that exist."""
        return {n: self.hashes.get(self.sdir / n) for n in step.inputs if (self.sdir / n).exists()}


def _versions(paths: list[Path]) -> dict[Path, tuple[str, int, int, int] | None]:
    """path -> its identity (``kinlog.io.peek.file_key``; None when it does not exist)."""
    return {p: file_key(p) if p.exists() else None for p in paths}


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


def _step_is_fresh(step: Step, sdir: Path, rrd_path: Path | None, hashes: _Hashes) -> tuple[bool, str]:
    """(up to date?, why) for one step, from its existing output's provenance: the same stage,
    parameters and SHA-256 of every recorded input as now."""
    out = sdir / step.output
    if not out.exists():
        return False, f"no {out.name} yet"
    absent = [n for n in step.inputs if not (sdir / n).exists()]
    if absent:
        return False, f"no {absent[0]}"  # the task will raise the clear error
    try:
        prov = read_provenance(out)
    except KinlogError as err:
        return False, f"existing {out.name} is unreadable ({err})"
    if prov is None or prov.stage != step.stage:
        return False, f"existing {out.name} has no {step.stage} provenance"
    if canonical_json(prov.params) != params_json(step.params):
        return False, "parameters changed"
    recorded = {i.get("name", ""): i for i in prov.inputs}
    unrecorded = [n for n in step.inputs if n not in recorded]
    if unrecorded:
        return False, f"{out.name} does not record {unrecorded[0]} as its input"
    for name, entry in recorded.items():
        path = sdir / name if name in step.inputs else _locate(entry, out.parent)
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


def _report_is_fresh(sdir: Path, prev: Any, inputs: Mapping[str, str], options: str,
                     rrd: bool, upstream_ran: bool) -> tuple[bool, str]:
    """(up to date?, why) for the report, from ``prev``: the run record's entry of its last run."""
    if upstream_ran:
        return False, "a stage ran"
    if not (sdir / REPORT_JSON).exists():
        return False, f"no {REPORT_JSON} yet"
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
        prov = read_provenance(sdir / RAW)
    except KinlogError:
        return ""
    return session_id_of(prov, sdir / RAW)


def _plain(summary: Any) -> dict[str, Any]:
    """A task summary as plain JSON values (numpy scalars and arrays become numbers and lists)."""
    if not isinstance(summary, Mapping):
        return {}
    from kinlog.io.provenance import _jsonable

    return json.loads(json.dumps(dict(summary), default=_jsonable))
