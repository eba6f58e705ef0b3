"""Each constraint kind of kinlog.params, the one validator and the dotted key it reports."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from kinlog.errors import ParameterError
from kinlog.params import (
    AnyOf,
    Each,
    Entries,
    Increasing,
    Interval,
    InvalidParameter,
    Length,
    OneOf,
    Params,
    Rule,
    Satisfies,
    Type,
    param,
    validate,
)


@pytest.mark.parametrize(("closed", "at_lo", "at_hi"), [
    ("both", True, True), ("left", True, False), ("right", False, True), ("neither", False, False),
])
def test_interval_bounds_follow_closed(closed: str, at_lo: bool, at_hi: bool) -> None:
    c = Interval(float, 0, 1, closed=closed)
    assert (c.problem(0) is None) is at_lo
    assert (c.problem(1.0) is None) is at_hi
    assert c.problem(0.5) is None
    assert c.problem(-1e-12) is not None and c.problem(1 + 1e-12) is not None


def test_interval_kind_nan_bool_and_infinity() -> None:
    ints = Interval(int, 1, None)
    assert ints.problem(1) is None and ints.problem(10**9) is None
    assert ints.problem(1.0) == "must be an integer >= 1"  # a float is not an integer parameter
    assert ints.problem(True) is not None  # nor is a boolean
    floats = Interval(float, 0, None, closed="neither")
    assert floats.problem(2) is None  # an integer is a number
    assert floats.problem(math.nan) is not None
    assert floats.problem(math.inf) is None  # open upper end
    assert Interval(float, 0, None, finite=True).problem(math.inf) == "must be a finite number >= 0"
    assert floats.problem("1") is not None
    assert Interval(float, -1, 1).problem(-1) is None and Interval(float, None, 3, closed="left").problem(3) is not None


def test_one_of_fixed_and_from_a_callable_asked_at_check_time() -> None:
    fixed = OneOf("a", "b")
    assert fixed.problem("a") is None
    assert fixed.problem("c") == "must be one of 'a', 'b'"
    assert OneOf(1, 2).problem(True) is not None  # True == 1, but it is not one of the integers
    names = ["x"]
    live = OneOf(lambda: names)
    assert live.problem("y") is not None
    names.append("y")  # a registry that learnt a name after the constraint was declared
    assert live.problem("y") is None and live.values == ("x", "y")


def test_type_length_increasing_each_satisfies_anyof() -> None:
    assert Type((str,)).problem("s") is None and Type((str,)).problem(3) == "must be str"
    assert Type((int,)).problem(True) is not None
    assert Length(2).problem((1, 2)) is None and Length(2).problem((1, 2, 3)) is not None
    assert Length(2).problem("ab") is not None  # a string is not a list of values
    assert Increasing().problem((1, 2, 3)) is None and Increasing().problem((1, 1)) is not None
    assert Increasing(strict=False).problem((1, 1)) is None
    boxes = Increasing(pairs=((0, 1), (2, 3)), what="min < max")
    assert boxes.problem((0, 1, 5, 6)) is None and boxes.problem((0, 1, 6, 5)) == "min < max"
    assert boxes.problem((0, 1)) == "min < max"  # too short: not an error of another kind
    assert Each((Interval(int, 2, 20),)).problem((2, 21)) == "item 1 must be an integer in [2, 20]"
    assert Satisfies(lambda v: v % 2 == 0, "must be even").problem(3) == "must be even"
    auto = AnyOf(OneOf("auto"), Interval(float, 0, 10, closed="right"))
    assert auto.problem("auto") is None and auto.problem(10) is None
    assert auto.problem(0) == "must be one of 'auto' or a number in (0, 10]"


@dataclass(frozen=True)
class Box(Params):
    _section = "demo.box"
    _rules = (Rule(("lo", "hi"), lambda p: p.lo < p.hi, "must be below hi"),)

    lo: float = param(0.0, Interval(float, 0, None))
    hi: float = 1.0
    mode: str = param("fast", OneOf("fast", "exact"), value_aliases={"quick": "fast"})
    bands: dict[str, tuple[float, float]] = param(
        Entries(keys=(OneOf("knee", "foot"),), values=(Length(2), Increasing())), factory=dict)


def test_construction_validates_and_names_the_dotted_key() -> None:
    with pytest.raises(InvalidParameter) as exc:
        Box(lo=-1.0)
    assert exc.value.key == "demo.box.lo" and str(exc.value) == "demo.box.lo = -1.0: must be a number >= 0"
    assert isinstance(exc.value, ParameterError)  # what the CLI catches
    with pytest.raises(InvalidParameter) as exc:
        Box(lo=2.0)  # the cross-field rule names its first field
    assert exc.value.key == "demo.box.lo" and "must be below hi" in str(exc.value) and "hi = 1.0" in str(exc.value)
    with pytest.raises(InvalidParameter) as exc:
        Box(bands={"knee": (0.0, 1.0), "hand": (0.0, 1.0)})
    assert exc.value.key == "demo.box.bands.hand"  # a table's entry is named
    with pytest.raises(InvalidParameter) as exc:
        Box(bands={"foot": (1.0, 0.0)})
    assert exc.value.key == "demo.box.bands.foot"


def test_value_alias_maps_an_old_value_on_construction() -> None:
    assert Box(mode="quick").mode == "fast"
    assert Box(mode="quick") == Box()
    with pytest.raises(InvalidParameter, match="demo.box.mode"):
        Box(mode="slow")


def test_validate_with_an_explicit_path_and_nested_type() -> None:
    @dataclass(frozen=True)
    class Outer(Params):
        box: Box = param(factory=Box)
        n: int = param(1, Interval(int, 1, 3))

    with pytest.raises(InvalidParameter) as exc:
        Outer(n=4)
    assert exc.value.key == "n"  # a class without a section: the bare field name
    ok = Outer()
    object.__setattr__(ok, "box", 3)  # a nested table that is not its dataclass
    with pytest.raises(InvalidParameter) as exc:
        validate(ok, "x.outer")
    assert exc.value.key == "x.outer.box" and "must be a Box" in str(exc.value)


def test_rekeyed_moves_an_error_to_where_it_was_read() -> None:
    err = InvalidParameter("demo.box.lo", " = -1: must be >= 0")
    moved = err.rekeyed("clean.inner", "f.toml", "demo.box")
    assert moved.key == "clean.inner.lo" and str(moved) == "f.toml: clean.inner.lo = -1: must be >= 0"
    assert err.rekeyed("a", "", "").key == "a.demo.box.lo"
