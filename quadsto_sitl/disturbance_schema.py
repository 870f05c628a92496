"""The disturbance document as a JSON Schema (draft 2020-12), generated from the validator's rules.

`document_schema(bounds)` states in JSON Schema everything `disturbances.parse_mapping` checks
on a decoded document: fields per type and per target, types, enums, the numeric bounds of
`DisturbanceBounds`, finiteness (as +-DBL_MAX), the id's length and printability (Python's
`str.isprintable`, exact for every character of the Basic Multilingual Plane).

Two rules are not JSON Schema:

- the sinusoid's peak |bias| + |amplitude| <= bound is a sum; the schema carries it as the
  custom keyword ``x-maxAbsSum`` (a validator that does not know it ignores it, so it is more
  permissive there only). `validator()` returns a `jsonschema` validator that enforces it.
- what happens before a document exists (UTF-8, valid JSON, no NaN/Infinity, no duplicate
  keys, payload size, nesting) is `disturbances.decode_payload`'s job, not the schema's.

`jsonschema` is needed only to call `validator()` (it is in the test extra).
"""

from __future__ import annotations

import sys
from functools import lru_cache

from .disturbances import (AXES, CHANNELS, SCHEMA_VERSION, TARGETS, TYPES, _COMMON_FIELDS,
                           _TYPE_FIELDS, DisturbanceBounds)

__all__ = ["document_schema", "validator", "printable_pattern"]

SCHEMA_ID = "https://quadsto-sitl.invalid/schemas/disturbance-v1.json"
_DBL_MAX = sys.float_info.max


@lru_cache(maxsize=1)
def printable_pattern() -> str:
    """A regex matching text made only of characters `str.isprintable` accepts (BMP exact).

    Written with \\uXXXX escapes, which ECMA-262 and Python's `re` read alike.
    """
    ranges, start = [], None
    for c in range(0x10000):
        bad = not chr(c).isprintable()
        if bad and start is None:
            start = c
        elif not bad and start is not None:
            ranges.append((start, c - 1))
            start = None
    if start is not None:
        ranges.append((start, 0xFFFF))
    cls = "".join(f"\\u{a:04x}" if a == b else f"\\u{a:04x}-\\u{b:04x}" for a, b in ranges)
    return f"^[^{cls}]*$"


def _num(lo: float = -_DBL_MAX, hi: float = _DBL_MAX, *, lo_excl: bool = False,
         desc: str = "") -> dict:
    s: dict = {"type": "number", "exclusiveMinimum" if lo_excl else "minimum": lo, "maximum": hi}
    if desc:
        s["description"] = desc
    return s


def _entry_schema(b: DisturbanceBounds) -> dict:
    time_desc = "simulated time, s"
    props = {
        "type": {"enum": list(TYPES)},
        "target": {"enum": list(TARGETS), "default": "accel"},
        "channel": {"enum": list(CHANNELS),
                    "description": "target accel: the velocity state (the paper's d_j)"},
        "axis": {"enum": list(AXES), "description": "target force (world NWU, N) or torque "
                                                    "(body FLU, N m)"},
        "start_s": _num(0.0, b.max_time_s, desc=time_desc + "; absent = the next step"),
        "duration_s": _num(0.0, b.max_time_s, lo_excl=True, desc="s; absent = forever"),
        "amplitude": _num(),
        "frequency_hz": _num(0.0, b.max_frequency_hz),
        "phase_rad": _num(),
        "bias": _num(),
        "length_s": _num(0.0, b.max_time_s, lo_excl=True, desc="gust length, s"),
        "cutoff_hz": _num(0.0, b.max_frequency_hz, lo_excl=True),
        "seed": {"type": "integer", "minimum": 0, "exclusiveMaximum": 2**64},
    }
    per_type = []
    for typ, spec in _TYPE_FIELDS.items():
        allowed = list(_COMMON_FIELDS) + list(spec)
        per_type.append({
            "if": {"properties": {"type": {"const": typ}}, "required": ["type"]},
            "then": {"required": [k for k, req in spec.items() if req],
                     "propertyNames": {"enum": allowed}}})
    limits = {"accel": b.max_accel, "force": b.max_force_n, "torque": b.max_torque_nm}
    per_target = []
    for target, limit in limits.items():
        where, other = ("channel", "axis") if target == "accel" else ("axis", "channel")
        cond: dict = {"properties": {"target": {"const": target}}}
        if target == "accel":
            cond = {"anyOf": [{"not": {"required": ["target"]}}, cond]}
        else:
            cond["required"] = ["target"]
        bounded = {"type": "number", "minimum": -limit, "maximum": limit}
        per_target.append({
            "if": cond,
            "then": {"required": [where], "not": {"required": [other]},
                     "properties": {"amplitude": bounded, "bias": bounded},
                     "x-maxAbsSum": {"fields": ["amplitude", "bias"], "maximum": limit}}})
    noise = {"if": {"properties": {"type": {"const": "noise"}}, "required": ["type"]},
             "then": {"properties": {"amplitude": {"minimum": 0,
                                                   "description": "the noise's RMS"}}}}
    return {"type": "object", "required": ["type"], "properties": props,
            "allOf": per_type + per_target + [noise]}


def document_schema(bounds: DisturbanceBounds = DisturbanceBounds()) -> dict:
    """The JSON Schema of a document under `bounds` (the vehicle's --disturbance-bounds)."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "quadsto-sitl disturbance document",
        "description": "Replaces a vehicle's active disturbance set (Zenoh key "
                       "quadsto/<v>/disturbance). The sinusoid peak |bias| + |amplitude| is "
                       "bounded by the custom keyword x-maxAbsSum. Before validation the "
                       f"payload must be UTF-8 JSON of at most {bounds.max_payload_bytes} bytes "
                       "without duplicate keys.",
        "type": "object",
        "required": ["version", "disturbances"],
        "additionalProperties": False,
        "properties": {
            "version": {"const": SCHEMA_VERSION},
            "id": {"type": ["string", "null"], "maxLength": bounds.max_id_chars,
                   "pattern": printable_pattern(),
                   "description": "correlation id, echoed in the vehicle's events; null = none"},
            "disturbances": {"type": "array", "maxItems": bounds.max_entries,
                             "items": {"$ref": "#/$defs/entry"}},
        },
        "$defs": {"entry": _entry_schema(bounds)},
    }


def _max_abs_sum(validator, spec, instance, schema):
    """The x-maxAbsSum keyword: sum of |field| over the numeric fields present <= maximum."""
    if not isinstance(instance, dict):
        return
    vals = [instance[f] for f in spec["fields"] if f in instance]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return  # the type keywords report those
    try:
        total = sum(abs(float(v)) for v in vals)
    except OverflowError:
        total = float("inf")
    if total > spec["maximum"]:
        import jsonschema
        yield jsonschema.ValidationError(
            f"|{'| + |'.join(spec['fields'])}| = {total:g} is above {spec['maximum']:g}")


def validator(bounds: DisturbanceBounds = DisturbanceBounds()):
    """A `jsonschema` Draft 2020-12 validator of `document_schema(bounds)` with x-maxAbsSum."""
    import jsonschema
    cls = jsonschema.validators.extend(jsonschema.Draft202012Validator,
                                       {"x-maxAbsSum": _max_abs_sum})
    return cls(document_schema(bounds), format_checker=None)
