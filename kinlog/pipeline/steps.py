"""A pipeline as data: the list of steps the runner walks (``build_steps``).

Each ``Step`` names a task of the runner's task table, its input files, its output file and its
parameters; file names are relative to the session folder. The default pipeline's list::

    clean        raw.mcap -> clean.mcap            (or the three steps of the two-pass clean)
    align        clean.mcap -> aligned.mcap
    fuse         aligned.mcap -> fused.mcap
    clean.initial  raw.mcap -> clean.initial.mcap  (passthrough clean: the subject only)  \\
    align.initial  clean.initial.mcap + aligned.mcap -> aligned.initial.mcap              |  the paper's
    fuse.awf     aligned.initial.mcap -> fused.awf.mcap    (AWF)                          |  baselines,
    fuse.ro-af   aligned.mcap -> fused.ro-af.mcap          (RO+AF)                        |  made when the
    fuse.ro-awf  aligned.mcap -> fused.ro-awf.mcap         (RO+AWF)                       /  report is on
    report       every file above (+ reference.mcap) -> report.json, report.md

With ``[clean.cross_view] enabled`` the clean is ``clean.pass1`` (raw.mcap -> clean.pass1.mcap),
``align.pass1`` (-> aligned.pass1.mcap) and ``clean`` (raw.mcap + aligned.pass1.mcap ->
clean.mcap, the cross-view pass). The file names are in ``kinlog.layout``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from kinlog.layout import (
    ALIGNED,
    ALIGNED_INITIAL,
    ALIGNED_PASS1,
    BASELINES,
    CLEAN,
    CLEAN_INITIAL,
    CLEAN_PASS1,
    FUSED,
    RAW,
    REPORT_INPUTS,
    REPORT_JSON,
)


@dataclass(frozen=True)
class Step:
    """One step of a pipeline run.

    Attributes:
        name: unique in the list (``clean``, ``align.pass1``, ``fuse.ro-af``, ``report``).
        task: the key of the task function in the runner's table (``clean``, ``align``,
            ``realign``, ``fuse``, ``report``).
        inputs: input file names; the first is the task's positional input. A step is up to
            date when its output's provenance records every one of them with its current hash.
        output: the output file name (an MCAP file, or ``report.json``).
        params: the task's parameter dataclass (``ReportOptions`` for the report).
        rrd: write the ``.rrd`` named after the output when rerun logs are wanted.
        paths: (keyword, file name) pairs passed to the task as session paths
            (``cross_view_path``, ``calibrations_path``).
    """

    name: str
    task: str
    inputs: tuple[str, ...]
    output: str
    params: Any
    rrd: bool = True
    paths: tuple[tuple[str, str], ...] = ()

    @property
    def stage(self) -> str:
        """The stage its output's provenance names (``realign`` writes an ``align`` file)."""
        return "align" if self.task == "realign" else self.task

    @property
    def has_provenance(self) -> bool:
        """Whether the output is an MCAP file with provenance (else the run record keeps its inputs)."""
        return self.output.endswith(".mcap")


def build_steps(pipeline: Any) -> list[Step]:
    """The steps of ``pipeline`` in the order they run (see the module docstring).

    The baselines and the report are steps only when ``[report] enabled``; the baselines also
    need the pipeline's parameter classes to define the paper's settings (a clean class with
    ``passthrough()``; a test's stand-in classes without it get the report alone).
    """
    steps = [*_clean_steps(pipeline),
             Step("align", "align", (CLEAN,), ALIGNED, pipeline.align),
             Step("fuse", "fuse", (ALIGNED,), FUSED, pipeline.fuse)]
    if not pipeline.report.enabled:
        return steps
    steps += baseline_steps(pipeline.clean, pipeline.align, pipeline.fuse)
    return [*steps, Step("report", "report", REPORT_INPUTS, REPORT_JSON, pipeline.report)]


def _clean_steps(pipeline: Any) -> list[Step]:
    params = pipeline.clean
    if not bool(getattr(getattr(params, "cross_view", None), "enabled", False)):
        return [Step("clean", "clean", (RAW,), CLEAN, params)]
    return [Step("clean.pass1", "clean", (RAW,), CLEAN_PASS1, params, rrd=False),
            Step("align.pass1", "align", (CLEAN_PASS1,), ALIGNED_PASS1, no_foxglove(pipeline.align), rrd=False),
            Step("clean", "clean", (RAW, ALIGNED_PASS1), CLEAN, params, paths=(("cross_view_path", ALIGNED_PASS1),))]


def baseline_steps(clean: Any, align: Any, fuse: Any) -> list[Step]:
    """The paper's baselines as steps (no ``.rrd``; report.rrd shows them), from the pipeline's
    clean, align and fuse parameters: the passthrough clean of the clean parameters' class, the
    session's own align parameters, the fuse parameters' class with the paper's methods (no
    Foxglove channels in either: the report reads neither scene). Empty
    when the classes do not define those settings."""
    passthrough = getattr(type(clean), "passthrough", None)
    if not callable(passthrough):
        return []
    steps = [Step("clean.initial", "clean", (RAW,), CLEAN_INITIAL, passthrough(), rrd=False),
             Step("align.initial", "realign", (CLEAN_INITIAL, ALIGNED), ALIGNED_INITIAL, no_foxglove(align),
                  rrd=False, paths=(("calibrations_path", ALIGNED),))]
    for fused, method, aligned in BASELINES.values():
        name = "fuse." + fused.split(".")[1]
        params = no_foxglove(paper_fuse_params(type(fuse), method))
        steps.append(Step(name, "fuse", (aligned,), fused, params, rrd=False))
    return steps


def paper_fuse_params(cls: type, method: str) -> Any:
    """The paper's parameters of a fuse ``method`` (``FuseParams.paper()`` for awf-paper)."""
    if method == "awf-paper" and callable(getattr(cls, "paper", None)):
        return cls.paper()  # type: ignore[attr-defined]
    return cls(method=method)


def no_foxglove(params: Any) -> Any:
    """The parameters without Foxglove channels (an intermediate file nobody views)."""
    if dataclasses.is_dataclass(params) and any(f.name == "foxglove" for f in dataclasses.fields(params)):
        return dataclasses.replace(params, foxglove=False)  # type: ignore[type-var]
    return params
