"""Floors and ceilings of numeric command-line options: one mechanism for every program.

A program keeps a table ``{dest: Bound}`` beside its option definitions (quadsto-vehicle:
vehicle.cli.BOUNDS; quadsto-sitl offboard: quadsto_sitl.offboard.config.BOUNDS) and calls
``check`` once on the parsed values, before anything starts: a value outside its bounds is
a ConfigError of one line naming the option, the bounds and why they are there (the caller
prints it and exits 2). A None value (an option not given, no default) is not checked.
No I/O here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from .errors import ConfigError

__all__ = ["Bound", "check", "check_value"]


@dataclass(frozen=True)
class Bound:
    """lo <= value <= hi (``lo_open``: lo < value); ``unit`` and ``why`` go into the error."""

    lo: float
    hi: float
    unit: str = ""
    why: str = ""
    lo_open: bool = False
    integer: bool = False

    def problem(self, value) -> str | None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return "must be a number"
        if self.integer and not float(value).is_integer():
            return "must be a whole number"
        v = float(value)
        low_ok = v > self.lo if self.lo_open else v >= self.lo
        if math.isfinite(v) and low_ok and v <= self.hi:
            return None
        return f"must be {'a whole' if self.integer else 'a finite'} number " \
               f"{'>' if self.lo_open else '>='} {self.lo:g} and <= {self.hi:g}{self.unit}"


def _option(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_value(dest: str, value, bound: Bound, where: str | None = None) -> None:
    """ConfigError "WHERE must be ... , got VALUE (why)" when `value` is outside `bound`."""
    if value is None:
        return
    why = bound.problem(value)
    if why is not None:
        tail = f" ({bound.why})" if bound.why else ""
        raise ConfigError(f"{where or _option(dest)} {why}, got {value!r}{tail}")


def check(values: Mapping[str, object], bounds: Mapping[str, Bound],
          options: Mapping[str, str] | None = None) -> None:
    """Every bounded value of `values` (dest -> value) within its Bound; `options` names an
    option whose flag is not its dest spelled with dashes (dest -> "--flag")."""
    for dest, bound in bounds.items():
        if dest in values:
            check_value(dest, values[dest], bound, (options or {}).get(dest))
