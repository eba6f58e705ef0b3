"""Pipeline files: a TOML naming every parameter of every stage, validated before any work.

Layout of a pipeline file::

    [pipeline]            # name (required), description
    [clean]               # CleanParams fields; nested dataclasses are nested tables
    [align]               # AlignParams fields
    [fuse]                # FuseParams fields
    [report]              # ReportOptions fields

A missing stage table means that stage's defaults. Unknown tables and keys, values of the
wrong type and values a parameter dataclass rejects are a ``ParameterError`` naming the key
as ``section.key`` (``clean.region.z_max``) and the file, raised before anything runs.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kinlog.errors import ParameterError
from kinlog.io.provenance import _jsonable
from kinlog.params.align import AlignParams
from kinlog.params.clean import CleanParams
from kinlog.params.constraints import Interval, Params, param
from kinlog.params.fuse import FuseParams
from kinlog.params.loader import from_table, toml_type_name

STAGES = ("clean", "align", "fuse")

# Each stage's parameter dataclass (light modules: reading a pipeline imports no stage).
STAGE_CLASSES: dict[str, type] = {"clean": CleanParams, "align": AlignParams, "fuse": FuseParams}


@dataclass(frozen=True)
class ReportOptions(Params):
    """What the report step does.

    Attributes:
        enabled: run the report after fuse (``report.md``, ``report.json``, ``report.rrd``).
        figures: draw the PNG figures of ``report.md`` (the slowest part of a report).
        chunk_s: a session longer than this (seconds of log time) is read and measured a chunk
            at a time, memory independent of its length (``kinlog.report.chunked``; which
            values combine exactly: docs/report.md); 0 = always whole.
    """

    _section = "report"

    enabled: bool = True
    figures: bool = True
    chunk_s: float = param(120.0, Interval(float, 0, None, finite=True))


@dataclass(frozen=True)
class Pipeline:
    """A whole pipeline: every stage's parameters.

    Attributes:
        name: short name recorded in every output's provenance (``paper``, ``default``).
        description: one line for humans.
        clean, align, fuse: the stages' frozen parameter dataclasses.
        report: ReportOptions.
        source: the file it was loaded from (``""`` when built in code).
    """

    name: str
    clean: Any
    align: Any
    fuse: Any
    report: ReportOptions = field(default_factory=ReportOptions)
    description: str = ""
    source: str = ""

    def stage_params(self, stage: str) -> Any:
        """The parameter dataclass of ``stage`` (clean, align, fuse)."""
        return getattr(self, stage)


def params_class(stage: str) -> type:
    """The parameter dataclass of a stage (clean, align, fuse); ParameterError for another name."""
    try:
        return STAGE_CLASSES[stage]
    except KeyError:
        raise ParameterError(f"no stage {stage!r} (stages: {', '.join(STAGES)})") from None


def params_json(params: Any) -> str:
    """Canonical JSON of a parameter dataclass, as provenance stores it (for comparisons)."""
    is_instance = dataclasses.is_dataclass(params) and not isinstance(params, type)
    value = dataclasses.asdict(params) if is_instance else params
    return canonical_json(value)


def canonical_json(value: Any) -> str:
    """Sorted, type-normalised JSON (tuples become lists, like a round trip through provenance)."""
    return json.dumps(json.loads(json.dumps(value, sort_keys=True, default=_jsonable)), sort_keys=True)


def default_pipeline(name: str = "defaults", *, classes: Mapping[str, type] | None = None) -> Pipeline:
    """Every stage with its dataclass defaults."""
    cls = _classes(classes)
    return Pipeline(name=name, clean=cls["clean"](), align=cls["align"](), fuse=cls["fuse"]())


def load_pipeline(path: str | Path, *, classes: Mapping[str, type] | None = None) -> Pipeline:
    """Read and validate a pipeline TOML file.

    Args:
        path: the ``.toml`` file.
        classes: stage name -> parameter dataclass, overriding ``STAGE_CLASSES`` (tests).

    Raises:
        ParameterError: missing file, bad TOML syntax (with its line), an unknown section or
        key, a wrong type or a rejected value; the message names the file and ``section.key``.
    """
    p = Path(path)
    if not p.is_file():
        raise ParameterError(f"{p}: pipeline file not found")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ParameterError(f"{p}: not a valid TOML file ({err})") from err
    return pipeline_from_dict(doc, source=str(p), classes=classes)


def pipeline_from_dict(doc: Mapping[str, Any], *, source: str = "<dict>",
                       classes: Mapping[str, type] | None = None) -> Pipeline:
    """Build a Pipeline from a parsed TOML document; same validation as ``load_pipeline``."""
    known = {"pipeline", "report", *STAGES}
    for key, value in doc.items():
        if key not in known:
            msg = f"{source}: unknown section [{key}] (known: {', '.join(sorted(known))})"
            raise ParameterError(msg)
        if not isinstance(value, dict):
            msg = f"{source}: {key} must be a table [{key}], got {toml_type_name(value)}"
            raise ParameterError(msg)
    head = dict(doc.get("pipeline", {}))
    for key in head:
        if key not in ("name", "description"):
            raise ParameterError(f"{source}: unknown key pipeline.{key} (known: description, name)")
    # a file without [pipeline] is named after itself (a stage command's small override file)
    name = head.get("name", Path(source).stem if "name" not in head and source != "<dict>" else None)
    if not isinstance(name, str) or not name.strip():
        raise ParameterError(f"{source}: pipeline.name must be a non-empty string")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ParameterError(f"{source}: pipeline.description must be a string, got {toml_type_name(description)}")

    cls = _classes(classes)
    built = {stage: from_table(cls[stage], doc.get(stage, {}), stage, source=source) for stage in STAGES}
    report = from_table(ReportOptions, doc.get("report", {}), "report", source=source)
    # [align] calibration = "rig.json" is relative to the pipeline file's folder
    cal = getattr(built["align"], "calibration", "")
    if isinstance(cal, str) and cal and source != "<dict>" and not Path(cal).is_absolute():
        built["align"] = dataclasses.replace(built["align"], calibration=str((Path(source).parent / cal).absolute()))
    return Pipeline(name=name.strip(), description=description, report=report, source=source, **built)


def build_params(cls: type, table: Mapping[str, Any], section: str, source: str = "<dict>") -> Any:
    """One TOML table (or a provenance's parameters) -> ``cls``, by the one loader
    (:func:`kinlog.params.loader.from_table`). Raises ParameterError naming ``source`` and
    ``section.key``."""
    return from_table(cls, table, section, source=source)


def _classes(classes: Mapping[str, type] | None) -> dict[str, type]:
    return {stage: classes[stage] if classes and stage in classes else STAGE_CLASSES[stage] for stage in STAGES}

