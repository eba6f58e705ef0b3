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
import importlib
import json
import re
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kinlog.errors import KinlogError, ParameterError
from kinlog.io.provenance import _jsonable

STAGES = ("clean", "align", "fuse")
HOOK_KEYS = frozenset({"preset"})

# Where each stage's parameter dataclass lives (module, class name). Resolved lazily so
# importing kinlog.pipeline never imports the stages.
PARAM_CLASSES: dict[str, tuple[str, str]] = {
    "clean": ("kinlog.stages.clean.params", "CleanParams"),
    "align": ("kinlog.stages.align.params", "AlignParams"),
    "fuse": ("kinlog.stages.fuse.params", "FuseParams"),
}


@dataclass(frozen=True)
class ReportOptions:
    """What the report step does.

    Attributes:
        enabled: run the report after fuse (``report.md``, ``report.json``, ``report.rrd``).
        figures: draw the PNG figures of ``report.md`` (the slowest part of a report).
    """

    enabled: bool = True
    figures: bool = True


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
    """The parameter dataclass of a stage; raises ParameterError if it cannot be imported."""
    mod_name, cls_name = PARAM_CLASSES[stage]
    try:
        mod = importlib.import_module(mod_name)
        return getattr(mod, cls_name)
    except (ImportError, AttributeError) as err:
        msg = f"stage {stage!r}: parameter class {mod_name}.{cls_name} is not available ({err})"
        raise ParameterError(msg) from err


def params_json(params: Any) -> str:
    """Canonical JSON of a parameter dataclass, as provenance stores it (for comparisons)."""
    value = dataclasses.asdict(params) if dataclasses.is_dataclass(params) and not isinstance(params, type) else params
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
        classes: stage name -> parameter dataclass, overriding ``PARAM_CLASSES`` (tests).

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
            msg = f"{source}: {key} must be a table [{key}], got {_tname(value)}"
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
        raise ParameterError(f"{source}: pipeline.description must be a string, got {_tname(description)}")

    cls = _classes(classes)
    built = {stage: build_params(cls[stage], doc.get(stage, {}), stage, source) for stage in STAGES}
    report = build_params(ReportOptions, doc.get("report", {}), "report", source, use_module_hook=False)
    # [align] calibration = "rig.json" is relative to the pipeline file's folder
    cal = getattr(built["align"], "calibration", "")
    if isinstance(cal, str) and cal and source != "<dict>" and not Path(cal).is_absolute():
        built["align"] = dataclasses.replace(built["align"], calibration=str((Path(source).parent / cal).absolute()))
    return Pipeline(name=name.strip(), description=description, report=report, source=source, **built)


def build_params(cls: type, table: Mapping[str, Any], section: str, source: str = "<dict>", *,
                 use_module_hook: bool = True) -> Any:
    """Map one TOML table onto a parameter dataclass, validating every key first.

    Keys, types and nesting are checked generically over the dataclass fields; the instance
    is then built by the stage's own ``params_from_dict`` when its params module has one, so
    the stage's semantics win. Errors raised by the dataclass (``__post_init__``) are
    re-raised as ParameterError naming the file and, when it can be told, ``section.key``.
    """
    hook = _module_hook(cls) if use_module_hook else None
    # keys a stage's own hook understands beyond its fields (clean: ``preset``)
    checked = {k: v for k, v in table.items() if not (hook is not None and k in HOOK_KEYS)}
    kwargs = _convert(cls, checked, section, source)
    try:
        if hook is not None:
            return hook(dict(table))
        return cls(**kwargs)
    except KinlogError as err:
        where = _blame(str(err), table, section)
        raise ParameterError(f"{source}: {where}: {err}") from err
    except (TypeError, ValueError) as err:
        where = _blame(str(err), table, section)
        raise ParameterError(f"{source}: {where}: {err}") from err


# --- internals -------------------------------------------------------------------------


def _classes(classes: Mapping[str, type] | None) -> dict[str, type]:
    out = {}
    for stage in STAGES:
        out[stage] = classes[stage] if classes and stage in classes else params_class(stage)
    return out


def _module_hook(cls: type) -> Callable[[dict[str, Any]], Any] | None:
    mod = importlib.import_module(cls.__module__)
    hook = getattr(mod, "params_from_dict", None)
    if not callable(hook):
        return None
    # a module may hold several dataclasses; the hook is the stage's, for its main class only
    main = {c for _, c in PARAM_CLASSES.values()}
    return hook if cls.__name__ in main else None


def _convert(cls: type, table: Mapping[str, Any], path: str, source: str) -> dict[str, Any]:
    if not isinstance(table, Mapping):
        raise ParameterError(f"{source}: {path} must be a table, got {_tname(table)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError):  # unresolvable annotations: fall back on the defaults' types
        hints = {}
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key not in fields:
            known = ", ".join(sorted(fields)) or "none"
            raise ParameterError(f"{source}: unknown key {path}.{key} (known in [{path}]: {known})")
        f = fields[key]
        hint = hints.get(key, _default_type(f))
        out[key] = _coerce(value, hint, f"{path}.{key}", source)
    return out


def _default_type(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return type(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return type(f.default_factory())
    return Any


def _coerce(value: Any, hint: Any, key: str, source: str) -> Any:
    """Check ``value`` against a type annotation and convert TOML types (list -> tuple)."""
    def bad(want: str) -> ParameterError:
        return ParameterError(f"{source}: {key} must be {want}, got {_tname(value)} {value!r}")

    if hint is Any or hint is object:
        return value
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise bad(f"a table [{key}]")
        kwargs = _convert(hint, value, key, source)
        try:
            return hint(**kwargs)
        except (KinlogError, TypeError, ValueError) as err:
            raise ParameterError(f"{source}: {_blame(str(err), value, key)}: {err}") from err
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key, source)
            except ParameterError:
                continue  # try the next member of the union
        raise bad(" or ".join(_hname(a) for a in args if a is not type(None)))
    if origin is typing.Literal:
        if value in args and not (isinstance(value, bool) and not any(isinstance(a, bool) for a in args)):
            return value
        raise bad("one of " + ", ".join(repr(a) for a in args))
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise bad("true or false")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise bad("an integer")
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise bad("a number")
    if hint is str:
        if isinstance(value, str):
            return value
        raise bad("a string")
    if origin in (tuple, list) or hint in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise bad("an array")
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise bad(f"an array of {len(args)} values")
            items = [_coerce(v, a, f"{key}[{i}]", source) for i, (v, a) in enumerate(zip(value, args, strict=True))]
        else:
            elem = args[0] if args else Any
            items = [_coerce(v, elem, f"{key}[{i}]", source) for i, v in enumerate(value)]
        return tuple(items) if (origin is tuple or hint is tuple) else items
    if origin in (dict, Mapping) or hint is dict:
        if not isinstance(value, Mapping):
            raise bad("a table")
        vt = args[1] if len(args) == 2 else Any
        return {str(k): _coerce(v, vt, f"{key}.{k}", source) for k, v in value.items()}
    if isinstance(hint, type) and issubclass(hint, (int, float, str)) and isinstance(value, (int, float, str)):
        # enums and str/int subclasses: let the constructor judge the value
        try:
            return hint(value)
        except (TypeError, ValueError) as err:
            raise bad(f"a valid {hint.__name__}") from err
    return value


def _blame(message: str, table: Mapping[str, Any], section: str) -> str:
    """``section.key`` for the one supplied key the error message names, else ``[section]``."""
    hits = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            inner = _blame(message, value, f"{section}.{key}")
            if not inner.startswith("["):
                hits.append(inner)
                continue
        if re.search(rf"(?<![\w]){re.escape(key)}(?![\w])", message):
            hits.append(f"{section}.{key}")
    return hits[0] if len(hits) == 1 else f"[{section}]"


def _tname(value: Any) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
            dict: "table"}.get(type(value), type(value).__name__)


def _hname(hint: Any) -> str:
    return getattr(hint, "__name__", str(hint))
