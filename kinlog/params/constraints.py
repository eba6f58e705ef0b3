"""Parameter constraints declared beside each field, and the one validator that checks them.

A parameter dataclass derives from :class:`Params` and declares each field with :func:`param`::

    @dataclass(frozen=True)
    class KMeansParams(Params):
        _section = "clean.kmeans"
        k: int = param(4, Interval(int, 1, None))
        k_mode: str = param("fixed", OneOf("fixed", "silhouette"))

Constructing one runs :func:`validate`, which raises :class:`InvalidParameter` carrying the
dotted key (``clean.kmeans.k``) as ``err.key``, so a loader names file and key without parsing
the message. Constraints relating several fields are :class:`Rule` objects in the class's
``_rules``. A field may declare old key names it still accepts (``aliases``, used by the
loader) and old values it still accepts (``value_aliases``, mapped on construction).

This module imports nothing beyond the standard library and ``kinlog.errors``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar

from kinlog.errors import ParameterError

_NO_DEFAULT: Any = dataclasses.MISSING


class InvalidParameter(ParameterError):  # noqa: N818 - a ParameterError; the name says which
    """A parameter value or key is rejected.

    Attributes:
        key: the dotted key (``clean.region.z_max``; ``clean.region.bands.knee`` inside a table).
        detail: the text after the key (``" = -1: must be >= 0"``).
        source: the file it came from, ``""`` when built in code.
    """

    def __init__(self, key: str, detail: str, source: str = "") -> None:
        self.key, self.detail, self.source = key, detail, source
        super().__init__(f"{source}: {key}{detail}" if source else f"{key}{detail}")

    def rekeyed(self, path: str, source: str, section: str = "") -> InvalidParameter:
        """The same error with the key's ``section`` prefix replaced by ``path``."""
        rel = self.key[len(section) + 1:] if section and self.key.startswith(section + ".") else self.key
        if section and self.key == section:
            rel = ""
        key = ".".join(p for p in (path, rel) if p)
        return InvalidParameter(key, self.detail, source or self.source)


class Constraint:
    """One condition on a value; ``problem`` says what is wrong (None: the value is fine)."""

    def problem(self, value: Any) -> str | None:  # pragma: no cover - abstract
        raise NotImplementedError


def _is_int(value: Any) -> bool:
    return isinstance(value, Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class Interval(Constraint):
    """A number of ``kind`` (``int`` or ``float``; a float field accepts an int) in
    ``[lo, hi]``; ``None`` is an open end, ``closed`` one of both, left, right, neither.
    NaN is never inside; ``finite`` refuses infinities too."""

    kind: type
    lo: float | None
    hi: float | None
    closed: str = "both"
    finite: bool = False

    def __post_init__(self) -> None:
        if self.closed not in ("both", "left", "right", "neither"):
            raise ValueError(f"Interval closed={self.closed!r}")

    def problem(self, value: Any) -> str | None:
        ok_type = _is_int(value) if self.kind is int else _is_real(value)
        if ok_type and not math.isnan(value) and not (self.finite and math.isinf(value)):
            left = self.closed in ("both", "left")
            right = self.closed in ("both", "right")
            above = self.lo is None or (value >= self.lo if left else value > self.lo)
            below = self.hi is None or (value <= self.hi if right else value < self.hi)
            if above and below:
                return None
        return "must be " + self.describe()

    def describe(self) -> str:
        what = "an integer" if self.kind is int else ("a finite number" if self.finite else "a number")
        left = self.closed in ("both", "left")
        right = self.closed in ("both", "right")
        if self.lo is not None and self.hi is not None:
            return f"{what} in {'[' if left else '('}{self.lo:g}, {self.hi:g}{']' if right else ')'}"
        if self.lo is not None:
            return f"{what} {'>=' if left else '>'} {self.lo:g}"
        if self.hi is not None:
            return f"{what} {'<=' if right else '<'} {self.hi:g}"
        return what


class OneOf(Constraint):
    """One of fixed values, or of what a zero-arg callable returns when checked (a registry's
    names, looked up at validation time)."""

    def __init__(self, *values: Any) -> None:
        self._source: Callable[[], Iterable[Any]] | tuple[Any, ...]
        self._source = values[0] if len(values) == 1 and callable(values[0]) else tuple(values)

    @property
    def values(self) -> tuple[Any, ...]:
        """The allowed values now."""
        return tuple(self._source()) if callable(self._source) else self._source

    def problem(self, value: Any) -> str | None:
        allowed = self.values
        if any(value == a and type(value) is type(a) for a in allowed):
            return None
        return "must be one of " + ", ".join(repr(a) for a in allowed)


@dataclass(frozen=True)
class Type(Constraint):
    """An instance of one of ``types`` (``bool`` is not an ``int`` here)."""

    types: tuple[type, ...]

    def problem(self, value: Any) -> str | None:
        if isinstance(value, bool) and bool not in self.types:
            return "must be " + " or ".join(t.__name__ for t in self.types)
        if isinstance(value, self.types):
            return None
        return "must be " + " or ".join(t.__name__ for t in self.types)


@dataclass(frozen=True)
class Length(Constraint):
    """A sequence of exactly ``n`` items."""

    n: int

    def problem(self, value: Any) -> str | None:
        if isinstance(value, Sequence) and not isinstance(value, str) and len(value) == self.n:
            return None
        return f"must be a list of {self.n} values"


@dataclass(frozen=True)
class Increasing(Constraint):
    """Items in increasing order, pairwise over ``pairs`` (index pairs; default consecutive);
    ``strict`` refuses equal items."""

    strict: bool = True
    pairs: tuple[tuple[int, int], ...] = ()
    what: str = ""

    def problem(self, value: Any) -> str | None:
        pairs = self.pairs or tuple((i, i + 1) for i in range(len(value) - 1))
        try:
            ok = all(value[a] < value[b] if self.strict else value[a] <= value[b] for a, b in pairs)
        except (TypeError, IndexError):
            ok = False
        return None if ok else (self.what or f"must be {'strictly ' if self.strict else ''}increasing")


@dataclass(frozen=True)
class Each(Constraint):
    """Every item of a sequence meets ``constraints``."""

    constraints: tuple[Constraint, ...]

    def problem(self, value: Any) -> str | None:
        for i, item in enumerate(value):
            for c in self.constraints:
                why = c.problem(item)
                if why is not None:
                    return f"item {i} {why}"
        return None


@dataclass(frozen=True)
class Satisfies(Constraint):
    """``test(value)`` is true; ``what`` says what that means (``"is not a joint ..."``)."""

    test: Callable[[Any], bool]
    what: str

    def problem(self, value: Any) -> str | None:
        return None if self.test(value) else self.what


class AnyOf(Constraint):
    """At least one of ``constraints`` holds (``"auto"`` or a number in (0, 10])."""

    def __init__(self, *constraints: Constraint) -> None:
        self.constraints = constraints

    def problem(self, value: Any) -> str | None:
        whys = [c.problem(value) for c in self.constraints]
        if any(w is None for w in whys):
            return None
        return " or ".join(w.removeprefix("must be ") if i else w for i, w in enumerate(whys) if w)


@dataclass(frozen=True)
class Entries:
    """For a table (dict) field: constraints on every key and on every value; an error names
    the entry (``clean.region.bands.knee``)."""

    keys: tuple[Constraint, ...] = ()
    values: tuple[Constraint, ...] = ()


@dataclass(frozen=True)
class Rule:
    """A constraint relating several fields of one object (``window_s > 2 * window_search_s``);
    an error names the first of ``fields``."""

    fields: tuple[str, ...]
    test: Callable[[Any], bool]
    what: str


def param(default: Any = _NO_DEFAULT, *constraints: Constraint | Entries, factory: Callable[[], Any] | None = None,
          aliases: tuple[str, ...] = (), value_aliases: Mapping[Any, Any] | None = None) -> Any:
    """A dataclass field with its constraints declared beside it.

    Args:
        default: the default value; with ``factory`` (a zero-arg callable making the default, for
            mutable defaults) leave it out: ``param(Entries(...), factory=dict)``.
        constraints: what the value must satisfy (checked in order; the first failure is raised).
        aliases: old key names the loader still accepts for this field.
        value_aliases: old value -> current value, mapped on construction (old files still load).
    """
    if factory is not None and isinstance(default, (Constraint, Entries)):
        constraints, default = (default, *constraints), _NO_DEFAULT  # param(Entries(...), factory=dict)
    meta = {"constraints": tuple(constraints), "aliases": tuple(aliases), "value_aliases": dict(value_aliases or {})}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class Params:
    """Base of the parameter dataclasses: construction maps value aliases and validates.

    Class attributes: ``_section`` (the dotted key of this table in a pipeline file, for the
    messages of objects built in code) and ``_rules`` (cross-field :class:`Rule` s).
    """

    _section: ClassVar[str] = ""
    _rules: ClassVar[tuple[Rule, ...]] = ()

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            alias = f.metadata.get("value_aliases")
            value = getattr(self, f.name)
            if alias and isinstance(value, str) and value in alias:
                object.__setattr__(self, f.name, alias[value])
        validate(self, type(self)._section)

    @classmethod
    def presets(cls) -> dict[str, Callable[[], Any]]:
        """Named starting points (``preset = "paper"`` in a table): name -> zero-arg factory."""
        return {}


@functools.cache
def _hints(cls: Any) -> dict[str, Any]:
    """The resolved annotations of a dataclass (cached per class; {} when they do not resolve)."""
    try:
        return typing.get_type_hints(cls)
    except (NameError, TypeError):
        return {}


def validate(obj: Any, path: str = "") -> None:
    """Check every declared constraint of dataclass ``obj`` and its ``_rules``.

    Nested parameter dataclasses validated themselves when they were built; here only their
    type is checked. Raises InvalidParameter whose ``key`` is ``path.field`` (``path.field.entry``
    for a table's entry).
    """
    def key(name: str) -> str:
        return f"{path}.{name}" if path else name

    hints = _hints(obj.__class__)
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        hint = hints.get(f.name)
        if isinstance(hint, type) and dataclasses.is_dataclass(hint) and not isinstance(value, hint):
            raise InvalidParameter(key(f.name), f" = {value!r}: must be a {hint.__name__}")
        for c in f.metadata.get("constraints", ()):
            if isinstance(c, Entries):
                _check_entries(value, c, key(f.name))
                continue
            why = c.problem(value)
            if why is not None:
                raise InvalidParameter(key(f.name), f" = {value!r}: {why}")
    for rule in type(obj)._rules if isinstance(obj, Params) else ():
        if not rule.test(obj):
            shown = ", ".join(f"{n} = {getattr(obj, n)!r}" for n in rule.fields)
            raise InvalidParameter(key(rule.fields[0]), f": {rule.what} (here {shown})")


def _check_entries(value: Any, entries: Entries, key: str) -> None:
    if not isinstance(value, Mapping):
        raise InvalidParameter(key, f" = {value!r}: must be a table")
    for k, v in value.items():
        for c in entries.keys:
            why = c.problem(k)
            if why is not None:
                raise InvalidParameter(f"{key}.{k}", f" = {v!r}: {why}")
        for c in entries.values:
            why = c.problem(v)
            if why is not None:
                raise InvalidParameter(f"{key}.{k}", f" = {v!r}: {why}")
