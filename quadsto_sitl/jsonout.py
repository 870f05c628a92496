"""JSON out is JSON: the one serialiser for every ``--json`` line and JSON file we write.

``json.dumps`` writes ``NaN`` and ``Infinity`` by default, which no strict parser
(``JSON.parse``, jq, serde) accepts. ``dumps`` writes each non-finite number as ``null`` and,
when there was any, adds one top-level key, ``"nonfinite"``, mapping the JSON path of each
such value to what it was (``"nan"``, ``"inf"``, ``"-inf"``), so a reader knows why a value is
null. numpy scalars and arrays are written as numbers and lists.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

__all__ = ["NONFINITE_KEY", "dumps", "sanitize"]

NONFINITE_KEY = "nonfinite"


def _word(x: float) -> str:
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def sanitize(doc: Any, default: Callable[[Any], Any] | None = None) -> tuple[Any, dict[str, str]]:
    """(a copy of `doc` with every non-finite float as None, {json path: "nan"|"inf"|"-inf"}).
    `default`, as json's, turns any other object into something serialisable (e.g. str)."""
    found: dict[str, str] = {}

    def walk(v: Any, path: str) -> Any:
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return v
        if isinstance(v, int):
            return v
        if isinstance(v, float):
            if math.isfinite(v):
                return v
            found[path or "$"] = _word(v)
            return None
        if isinstance(v, dict):
            return {str(k): walk(x, f"{path}.{k}" if path else str(k)) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [walk(x, f"{path}[{i}]") for i, x in enumerate(v)]
        tolist = getattr(v, "tolist", None)  # numpy scalars and arrays
        if callable(tolist):
            return walk(tolist(), path)
        if hasattr(v, "__float__"):
            return walk(float(v), path)
        if default is not None:
            return walk(default(v), path)
        raise TypeError(f"not JSON-serialisable at {path or '$'}: {type(v).__name__}")

    return walk(doc, ""), found


def dumps(doc: Any, **kw) -> str:
    """``json.dumps`` that never writes NaN/Infinity (see the module doc); `kw` as json's."""
    clean, found = sanitize(doc, kw.pop("default", None))
    if found:
        if isinstance(clean, dict):
            clean = {**clean, NONFINITE_KEY: found}
        else:
            clean = {"value": clean, NONFINITE_KEY: found}
    kw.pop("allow_nan", None)
    return json.dumps(clean, allow_nan=False, **kw)
