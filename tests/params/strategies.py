"""Hypothesis strategies for any parameter dataclass, derived from its declared constraints
(so a new field is covered without editing this file), and a small TOML writer for the
round trips (tomllib reads TOML but does not write it)."""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from typing import Any

from hypothesis import strategies as st

from kinlog.params.clean import DEFAULT_BANDS
from kinlog.params.constraints import (
    AnyOf,
    Constraint,
    Each,
    Entries,
    Increasing,
    Interval,
    InvalidParameter,
    OneOf,
    _hints,
)

SPAN = 50.0  # an open end of an Interval is drawn within this of the closed one


def _interval(c: Interval) -> st.SearchStrategy[Any]:
    lo = c.lo if c.lo is not None else (c.hi - SPAN if c.hi is not None else -SPAN)
    hi = c.hi if c.hi is not None else lo + SPAN
    if c.kind is int:
        lo_i = math.ceil(lo) + (0 if c.closed in ("both", "left") or lo != math.ceil(lo) else 1)
        hi_i = math.floor(hi) - (0 if c.closed in ("both", "right") or hi != math.floor(hi) else 1)
        return st.integers(lo_i, hi_i)
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, exclude_min=c.closed in ("right", "neither"),
                     exclude_max=c.closed in ("left", "neither"))


def _from_constraints(cs: tuple[Any, ...]) -> st.SearchStrategy[Any] | None:
    for c in cs:
        if isinstance(c, OneOf):
            return st.sampled_from(c.values)
        if isinstance(c, Interval):
            return _interval(c)
        if isinstance(c, AnyOf):
            parts = [_from_constraints((x,)) for x in c.constraints]
            return st.one_of(*[p for p in parts if p is not None])
    return None


def _sequence(hint: Any, cs: tuple[Any, ...]) -> st.SearchStrategy[Any]:
    args = typing.get_args(hint)
    each = next((c for c in cs if isinstance(c, Each)), None)
    elem = _from_constraints(each.constraints) if each else None
    if elem is None:
        elem = st.integers(0, 100) if args[0] is int else st.floats(-SPAN, SPAN, allow_nan=False)
    draw = st.lists(elem, min_size=len(args), max_size=len(args), unique=True)
    inc = next((c for c in cs if isinstance(c, Increasing)), None)
    if inc is not None:
        draw = draw.map(lambda v: _ordered(v, inc.pairs))
    return draw.map(tuple)


def _ordered(values: list[Any], pairs: tuple[tuple[int, int], ...]) -> list[Any]:
    if not pairs:
        return sorted(values)
    out = list(values)
    for a, b in pairs:
        out[a], out[b] = min(out[a], out[b]), max(out[a], out[b])
    return out


def _table(name: str) -> st.SearchStrategy[Any]:
    pair = st.lists(st.floats(-2, 2, allow_nan=False), min_size=2, max_size=2, unique=True).map(sorted)
    if name == "bands":
        return st.dictionaries(st.sampled_from(sorted(DEFAULT_BANDS)), pair.map(tuple), max_size=3)
    box = st.tuples(pair, pair, pair).map(lambda p: (*p[0], *p[1], *p[2]))
    return st.dictionaries(st.sampled_from(["*", "knee_left", "KneeRight", "HEAD"]), box, max_size=3)


def _field(f: dataclasses.Field, hint: Any) -> st.SearchStrategy[Any]:
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return valid(hint)
    cs = f.metadata.get("constraints", ())
    if hint is bool:
        return st.booleans()
    if any(isinstance(c, Entries) for c in cs):
        return _table(f.name)
    if typing.get_origin(hint) is tuple:
        return _sequence(hint, cs)
    known = _from_constraints(cs)
    if known is not None:
        return known
    if hint is int:
        return st.integers(0, 2**31)
    if hint is float:
        return st.floats(0.01, SPAN, allow_nan=False)
    return st.text("abcdefghijklmnopqrstuvwxyz0123456789_", min_size=1, max_size=8)


@st.composite
def _build(draw: Any, cls: type) -> Any:
    hints = _hints(cls)
    kwargs = {f.name: draw(_field(f, hints[f.name])) for f in dataclasses.fields(cls)}
    defaults = cls()
    reset: set[str] = set()
    for _ in range(len(kwargs) + 1):  # a cross-field rule refused the draw: its field falls back to the default
        try:
            return cls(**kwargs)
        except InvalidParameter as err:
            rel = err.key.removeprefix(getattr(cls, "_section", "") + ".").split(".")[0]
            if rel in reset:  # the default did not satisfy the rule either: the other fields' draws did not
                kwargs = {k: v if dataclasses.is_dataclass(v) else getattr(defaults, k) for k, v in kwargs.items()}
            kwargs[rel] = getattr(defaults, rel)
            reset.add(rel)
    return cls(**kwargs)


def valid(cls: type) -> st.SearchStrategy[Any]:
    """Valid instances of the parameter dataclass ``cls`` (nested ones included)."""
    return _build(cls)


def intervals(cls: type, path: str) -> list[tuple[str, Interval]]:
    """(dotted key, Interval) of every field of ``cls`` and its nested dataclasses with a bounded
    Interval constraint: the places an out-of-range value must be refused by name."""
    out: list[tuple[str, Interval]] = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            out += intervals(hint, f"{path}.{f.name}")
            continue
        for c in f.metadata.get("constraints", ()):
            if isinstance(c, Interval) and (c.lo is not None or c.hi is not None):
                out.append((f"{path}.{f.name}", c))
    return out


def outside(c: Interval, above: bool) -> float | int | None:
    """A value just outside ``c`` (above ``hi`` or below ``lo``), None when that end is open."""
    end = c.hi if above else c.lo
    if end is None:
        return None
    shut = c.closed in (("both", "right") if above else ("both", "left"))
    step = 1 if c.kind is int else max(abs(end) * 1e-9, 1e-12)
    value = end + (step if above else -step) if shut else end
    return int(value) if c.kind is int else float(value)


def to_toml(table: dict[str, Any], prefix: str = "") -> str:
    """TOML text of a nested table: scalars, arrays and tables of arrays (``bands``) inline,
    then one ``[section]`` per nested table."""
    def is_section(v: Any) -> bool:
        return isinstance(v, dict) and bool(v) and not all(isinstance(x, (list, tuple)) for x in v.values())

    lines = [f"{k} = {_inline(v)}\n" for k, v in table.items() if not is_section(v)]
    text = (f"[{prefix}]\n" if prefix else "") + "".join(lines)
    for k, v in table.items():
        if is_section(v):
            text += to_toml(v, f"{prefix}.{k}" if prefix else k)
    return text


def _inline(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_inline(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_inline(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {type(v).__name__}")


__all__ = ["Constraint", "intervals", "outside", "to_toml", "valid"]
