"""The one loader: a TOML table (or provenance JSON) -> a parameter dataclass, and back.

:func:`from_table` walks the dataclass's fields: unknown keys, values of the wrong type
(checked against the annotations; TOML arrays become tuples, integers become floats where a
float is declared) and values a constraint rejects raise :class:`InvalidParameter` whose
``key`` is the dotted key as written (``clean.region.bands.knee``). Nested dataclasses are
nested tables. A table may start from a preset (``preset = "paper"``) of its class
(:meth:`Params.presets`), its other keys overriding the preset's values; a field's declared
``aliases`` are accepted as its key. :func:`to_table` is the inverse (``dataclasses.asdict``).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any

from kinlog.params.constraints import InvalidParameter, Params, _hints

PRESET_KEY = "preset"


def from_table(cls: type, table: Any, path: str, *, source: str = "", base: Any = None) -> Any:
    """Build ``cls`` from ``table`` (a mapping of field name -> value).

    Args:
        cls: a dataclass (a :class:`Params` subclass, or any dataclass: then only types are checked).
        table: the parsed TOML table.
        path: its dotted key (``clean``, ``clean.kmeans``) for the messages.
        source: the file it came from, for the messages.
        base: start from this instance instead of the class's defaults (keys override it).

    Raises:
        InvalidParameter: unknown key, wrong type, unknown preset or a rejected value.
    """
    if not isinstance(table, Mapping):
        raise InvalidParameter(path, f" must be a table [{path}], got {toml_type_name(table)}", source)
    table = dict(table)
    presets = cls.presets() if isinstance(cls, type) and issubclass(cls, Params) else {}
    if presets and PRESET_KEY in table:
        name = table.pop(PRESET_KEY)
        if not isinstance(name, str) or name not in presets:
            raise InvalidParameter(f"{path}.{PRESET_KEY}", f" = {name!r}: must be one of {', '.join(presets)}", source)
        base = presets[name]()
    hints = _hints(cls)
    changes: dict[str, Any] = {}
    for fname, (key, value) in _by_field(cls, table, path, source).items():
        hint = hints.get(fname, Any)
        where = f"{path}.{key}" if path else key
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            inner = getattr(base, fname) if base is not None else None
            changes[fname] = from_table(hint, value, where, source=source, base=inner)
        else:
            changes[fname] = coerce(value, hint, where, source)
    section = getattr(cls, "_section", "")
    try:
        return dataclasses.replace(base, **changes) if base is not None else cls(**changes)
    except InvalidParameter as err:
        raise err.rekeyed(path, source, section) from err
    except (TypeError, ValueError) as err:  # a plain dataclass's own checks
        raise InvalidParameter(f"[{path}]", f": {err}", source) from err


def to_table(params: Any) -> dict[str, Any]:
    """The table of a parameter dataclass (what provenance stores; :func:`from_table` reads it)."""
    return dataclasses.asdict(params)


def _by_field(cls: type, table: Mapping[str, Any], path: str, source: str) -> dict[str, tuple[str, Any]]:
    """field name -> (key as written, value); a declared alias maps to its field."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    alias = {a: f.name for f in fields.values() for a in f.metadata.get("aliases", ())}
    out: dict[str, tuple[str, Any]] = {}
    for key, value in table.items():
        name = key if key in fields else alias.get(key)
        where = f"{path}.{key}" if path else key
        if name is None:
            known = ", ".join(sorted(fields)) or "none"
            raise InvalidParameter(where, f": unknown key (known in [{path}]: {known})", source)
        if name in out:
            raise InvalidParameter(where, f": given twice (as {out[name][0]!r} and {key!r})", source)
        out[name] = (key, value)
    return out


def coerce(value: Any, hint: Any, key: str, source: str = "") -> Any:
    """Check ``value`` against a type annotation and convert TOML types (array -> tuple,
    integer -> float where a float is declared). Raises InvalidParameter naming ``key``."""
    def bad(want: str) -> InvalidParameter:
        return InvalidParameter(key, f" must be {want}, got {toml_type_name(value)} {value!r}", source)

    if hint is Any or hint is object:
        return value
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return from_table(hint, value, key, source=source)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union or origin is types.UnionType:
        return _coerce_union(value, args, key, source, bad)
    if origin is typing.Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
        raise bad("one of " + ", ".join(repr(a) for a in args))
    scalar = _SCALARS.get(hint)
    if scalar is not None:
        test, want, convert = scalar
        if test(value):
            return convert(value)
        raise bad(want)
    if origin in (tuple, list) or hint in (tuple, list):
        return _coerce_sequence(value, hint, key, source, bad)
    if origin in (dict, Mapping) or hint is dict:
        if not isinstance(value, Mapping):
            raise bad("a table")
        vt = args[1] if len(args) == 2 else Any
        return {str(k): coerce(v, vt, f"{key}.{k}", source) for k, v in value.items()}
    return value


_SCALARS: dict[Any, tuple[Any, str, Any]] = {
    bool: (lambda v: isinstance(v, bool), "true or false", lambda v: v),
    int: (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer", lambda v: v),
    float: (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number", float),
    str: (lambda v: isinstance(v, str), "a string", lambda v: v),
}


def _coerce_union(value: Any, args: tuple[Any, ...], key: str, source: str, bad: Any) -> Any:
    if value is None and type(None) in args:
        return None
    for a in args:
        if a is type(None):
            continue
        try:
            return coerce(value, a, key, source)
        except InvalidParameter:
            continue  # try the next member of the union
    raise bad(" or ".join(getattr(a, "__name__", str(a)) for a in args if a is not type(None)))


def _coerce_sequence(value: Any, hint: Any, key: str, source: str, bad: Any) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if not isinstance(value, (list, tuple)):
        raise bad("an array")
    if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
        if len(value) != len(args):
            raise bad(f"an array of {len(args)} values")
        items = [coerce(v, a, f"{key}[{i}]", source) for i, (v, a) in enumerate(zip(value, args, strict=True))]
    else:
        elem = args[0] if args else Any
        items = [coerce(v, elem, f"{key}[{i}]", source) for i, v in enumerate(value)]
    return tuple(items) if (origin is tuple or hint is tuple) else items


def toml_type_name(value: Any) -> str:
    """The TOML word for a value's type (``integer``, ``array``, ``table``)."""
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
            dict: "table"}.get(type(value), type(value).__name__)
