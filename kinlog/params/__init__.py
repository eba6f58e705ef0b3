"""One parameter system: constraint objects declared beside each dataclass field, one
validator (:func:`validate`, run on construction), one loader (:func:`from_table`) from TOML or
provenance JSON. The stages' parameter dataclasses are :mod:`kinlog.params.clean`,
:mod:`kinlog.params.align` and :mod:`kinlog.params.fuse`. Light: standard library only."""

from kinlog.params.constraints import (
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
from kinlog.params.loader import PRESET_KEY, coerce, from_table, to_table

__all__ = ["PRESET_KEY", "AnyOf", "Each", "Entries", "Increasing", "Interval", "InvalidParameter", "Length", "OneOf",
           "Params", "Rule", "Satisfies", "Type", "coerce", "from_table", "param", "to_table", "validate"]
