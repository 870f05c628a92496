"""Disturbance documents: the schema and its validation (the evaluation: disturbance_table).

The offline engine, the vehicle (through its Zenoh channel) and the ground tools all read the
same JSON document and evaluate it with the same compiled function, so a disturbance acts
identically offline and live at any simulated time.

(About 500 lines, a third of them the schema text below: the schema and the per-field checks
stay in one module so that every rejection names its field and the JSON Schema export,
disturbance_schema.py, reads one set of rules.)

Document (INTERFACES.md, "Zenoh disturbance channel")::

    {"version": 1,
     "id": "optional correlation string, echoed in events",
     "disturbances": [ entry, ... ]}          # up to DisturbanceBounds.max_entries; [] = none

Entry fields (all numbers are JSON numbers; ``true``/``false`` are not numbers):

    type        "sinusoid" | "step" | "gust" | "noise"                    (required)
    target      "accel" (default) | "force" | "torque"
    channel     target "accel" only: "roll" "pitch" "yaw" "x" "y" "z"      (required there)
                an additive acceleration on that velocity state, the paper's d_j
                (rad/s^2 for angles, m/s^2 for positions), paper frame.
    axis        target "force": "x" "y" "z" of the world, N, paper frame NWU (z up);
                target "torque": "x" "y" "z" of the body, N m, body FLU       (required there)
    start_s     simulated time the entry starts; absent = "at the next step", fixed by
                DisturbanceSet.resolved(now_s). Must be >= 0.
    duration_s  optional, > 0: the entry acts on [start_s, start_s + duration_s); absent = forever.

    sinusoid:   amplitude, frequency_hz (required); phase_rad, bias (default 0)
                value = bias + amplitude * sin(2 pi frequency_hz (t - start_s) + phase_rad)
    step:       amplitude                      value = amplitude
    gust:       amplitude, length_s            value = amplitude/2 (1 - cos(2 pi tau / length_s))
                                               for tau = t - start_s in [0, length_s], then 0
                                               (peak = amplitude at tau = length_s / 2)
    noise:      amplitude (the RMS), cutoff_hz; seed (integer >= 0, default 0)
                band-limited noise as a deterministic function of t: NOISE_COMPONENTS
                sinusoids (disturbance_table), frequencies stratified-random in (0, cutoff_hz], phases random, each of amplitude
                amplitude * sqrt(2 / NOISE_COMPONENTS); the random numbers come from splitmix64
                seeded with `seed`, so every process and every run evaluates the same values.

Several entries add up. A document is validated whole; any problem rejects all of it with a
DisturbanceError whose message says what is wrong and where.

The compiled evaluation (the table the loops read and `evaluate`) is
quadsto_sitl.disturbance_table; a DisturbanceSet carries its table, built when first read.

Why one module, still: the schema, the per-type checks and the bounds are one table that issue
21 turns into a disturbance-type registry (validator, compiled kinds, CLI and JSON Schema
derived from it); splitting before that would move the same code twice.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .disturbance_table import build_table
from .errors import DisturbanceError  # noqa: F401  (import-free for the CLIs)
from .params import ConfigError, from_mapping, load_toml

__all__ = [
    "DisturbanceError", "DisturbanceBounds", "Disturbance", "DisturbanceSet", "EMPTY",
    "parse_document", "decode_payload", "parse_mapping", "load_document_file", "load_bounds",
    "case3_document", "case3_set", "CHANNELS", "AXES", "TARGETS", "TYPES",
]

SCHEMA_VERSION = 1

CHANNELS = ("roll", "pitch", "yaw", "x", "y", "z")
AXES = ("x", "y", "z")
TARGETS = ("accel", "force", "torque")
TYPES = ("sinusoid", "step", "gust", "noise")
_OUT_BASE = {"accel": 0, "force": 6, "torque": 9}
_UNITS = {"force": "N", "torque": "N m"}

_COMMON_FIELDS = ("type", "target", "channel", "axis", "start_s", "duration_s")
_TYPE_FIELDS = {
    "sinusoid": {"amplitude": True, "frequency_hz": True, "phase_rad": False, "bias": False},
    "step": {"amplitude": True},
    "gust": {"amplitude": True, "length_s": True},
    "noise": {"amplitude": True, "cutoff_hz": True, "seed": False},
}
_DOC_FIELDS = ("version", "id", "disturbances")


@dataclass(frozen=True)
class DisturbanceBounds:
    """Limits a document must respect (per entry; values are magnitudes)."""

    max_payload_bytes: int = 65536
    max_entries: int = 32
    max_accel: float = 50.0  # m/s^2 or rad/s^2, peak |bias| + |amplitude|
    max_force_n: float = 100.0
    max_torque_nm: float = 10.0
    max_frequency_hz: float = 200.0  # sinusoid frequency_hz and noise cutoff_hz
    max_time_s: float = 1.0e6  # start_s, duration_s, gust length_s
    max_id_chars: int = 128

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise DisturbanceError(f"disturbance bound {f.name} must be a number > 0, "
                                       f"got {v!r}")
            if f.type in ("int", int) and not isinstance(v, int):
                raise DisturbanceError(f"disturbance bound {f.name} must be an integer, "
                                       f"got {v!r}")


def load_bounds(path: str | Path | None) -> DisturbanceBounds:
    """Bounds from a TOML file (a [disturbance_bounds] table or top-level keys); None = defaults.

    Raises ConfigError (unknown key, wrong value) naming the file.
    """
    if path is None:
        return DisturbanceBounds()
    data = load_toml(path)
    data = data.get("disturbance_bounds", data)
    try:
        return from_mapping(DisturbanceBounds, data, f"{path} [disturbance_bounds]")
    except DisturbanceError as exc:
        raise ConfigError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class Disturbance:
    """One validated entry; fields not used by its type keep their defaults."""

    type: str
    target: str
    where: str  # channel (accel) or axis (force/torque)
    amplitude: float
    frequency_hz: float = 0.0
    phase_rad: float = 0.0
    bias: float = 0.0
    length_s: float = 0.0
    cutoff_hz: float = 0.0
    seed: int = 0
    start_s: float | None = None
    duration_s: float | None = None

    @property
    def out_index(self) -> int:
        names = CHANNELS if self.target == "accel" else AXES
        return _OUT_BASE[self.target] + names.index(self.where)

    def to_entry(self) -> dict:
        """The canonical JSON entry (parse_mapping(...) of it gives this object back)."""
        e: dict = {"type": self.type, "target": self.target}
        e["channel" if self.target == "accel" else "axis"] = self.where
        for name in _TYPE_FIELDS[self.type]:
            e[name] = getattr(self, name)
        if self.start_s is not None:
            e["start_s"] = self.start_s
        if self.duration_s is not None:
            e["duration_s"] = self.duration_s
        return e


@dataclass(frozen=True)
class DisturbanceSet:
    """An immutable validated document; `table` is computed once and is read-only.

    A set whose entries all have a start is tabled at once; one with "at the next step"
    entries when its table is first read: the vehicle replaces such a set by resolved(now)
    before a step reads it, so its Zenoh callback builds no table only to throw it away.
    """

    entries: tuple[Disturbance, ...] = ()
    doc_id: str | None = None
    _table: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "entries", tuple(self.entries))
        if self.is_resolved:
            self.table  # noqa: B018 (built now, on the thread that made the set)

    @property
    def table(self) -> np.ndarray:
        t = self._table
        if t is None:  # two threads racing here build the same table: either one is kept
            t = build_table(self.entries)
            t.flags.writeable = False
            object.__setattr__(self, "_table", t)
        return t

    @property
    def is_resolved(self) -> bool:
        return all(e.start_s is not None for e in self.entries)

    def resolved(self, now_s: float) -> DisturbanceSet:
        """This set with every absent start_s set to now_s (the next step's time)."""
        if self.is_resolved:
            return self
        ents = tuple(e if e.start_s is not None else replace(e, start_s=float(now_s))
                     for e in self.entries)
        return DisturbanceSet(ents, self.doc_id)

    def to_document(self) -> dict:
        doc: dict = {"version": SCHEMA_VERSION}
        if self.doc_id is not None:
            doc["id"] = self.doc_id
        doc["disturbances"] = [e.to_entry() for e in self.entries]
        return doc

    def __len__(self) -> int:
        return len(self.entries)


# ----------------------------------------------------------------------------------- parsing

def _reject_constant(name: str):
    raise DisturbanceError(f"not valid JSON: {name} is not a JSON number (numbers must be finite)")


def _pairs_no_duplicates(pairs):
    d = {}
    for k, v in pairs:
        if k in d:
            raise DisturbanceError(f"not valid JSON: duplicate key {k!r}")
        d[k] = v
    return d


def parse_document(payload: bytes | bytearray | memoryview | str,
                   bounds: DisturbanceBounds = DisturbanceBounds()) -> DisturbanceSet:
    """Validate a JSON document (bytes must be UTF-8) and return the set it describes.

    Raises
    ------
    DisturbanceError
        With the reason; nothing of the document is kept.
    """
    return parse_mapping(decode_payload(payload, bounds), bounds)


def decode_payload(payload: bytes | bytearray | memoryview | str,
                   bounds: DisturbanceBounds = DisturbanceBounds()):
    """The JSON value of a payload, checked as far as JSON goes (size, UTF-8, syntax, no
    NaN/Infinity, no duplicate keys); what the value must be is parse_mapping's (and the JSON
    Schema's, `disturbance_schema`) concern. Raises DisturbanceError."""
    if isinstance(payload, str):
        raw = payload.encode("utf-8", errors="surrogatepass")
    elif isinstance(payload, (bytes, bytearray, memoryview)):
        raw = bytes(payload)
    else:
        raise DisturbanceError(f"payload must be bytes or text, got {type(payload).__name__}")
    if len(raw) > bounds.max_payload_bytes:
        raise DisturbanceError(f"payload is {len(raw)} bytes, above the bound of "
                               f"{bounds.max_payload_bytes} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DisturbanceError(f"payload is not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                               f"offset {exc.start})") from None
    if not text.strip():
        raise DisturbanceError("payload is empty: expected a JSON object "
                               '{"version": 1, "disturbances": [...]}')
    try:
        data = json.loads(text, parse_constant=_reject_constant,
                          object_pairs_hook=_pairs_no_duplicates)
    except json.JSONDecodeError as exc:
        raise DisturbanceError(f"not valid JSON: {exc.msg} at line {exc.lineno} "
                               f"column {exc.colno}") from None
    except RecursionError:
        raise DisturbanceError("not valid JSON: nested too deeply") from None
    return data


def load_document_file(path: str | Path,
                       bounds: DisturbanceBounds = DisturbanceBounds()) -> DisturbanceSet:
    """Read and validate a document file; errors name the file."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(bounds.max_payload_bytes + 1)
    except FileNotFoundError:
        raise DisturbanceError(f"{path}: no such file") from None
    except OSError as exc:
        raise DisturbanceError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return parse_document(raw, bounds)
    except DisturbanceError as exc:
        raise DisturbanceError(f"{path}: {exc}") from None


def _did_you_mean(unknown, known) -> str:
    """' (did you mean 'x'?)' for the first unknown name close to a known one, else ''."""
    import difflib
    for name in unknown:
        close = difflib.get_close_matches(str(name), list(known), n=1, cutoff=0.6)
        if close:
            return f" (did you mean {close[0]!r}?)"
    return ""


def _type_name(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (int, float)):
        return "a number"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


def _number(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DisturbanceError(f"{where} must be a number, got {_type_name(v)} ({v!r})"
                               if not isinstance(v, (dict, list)) else
                               f"{where} must be a number, got {_type_name(v)}")
    try:
        f = float(v)
    except OverflowError:
        raise DisturbanceError(f"{where} is too large to be a number") from None
    if not math.isfinite(f):
        raise DisturbanceError(f"{where} must be a finite number, got {f!r}")
    return f


def _choice(v, where: str, options: tuple[str, ...]) -> str:
    if not isinstance(v, str):
        raise DisturbanceError(f"{where} must be a string, one of {', '.join(options)}; "
                               f"got {_type_name(v)}")
    if v not in options:
        raise DisturbanceError(f"{where} is {v!r}; must be one of {', '.join(options)}")
    return v


def parse_mapping(data, bounds: DisturbanceBounds = DisturbanceBounds()) -> DisturbanceSet:
    """Validate an already-decoded document (a dict) and return its set."""
    if not isinstance(data, dict):
        raise DisturbanceError(f"document must be a JSON object, got {_type_name(data)}")
    unknown = sorted(set(data) - set(_DOC_FIELDS))
    if unknown:
        raise DisturbanceError(f"unknown document field(s) {', '.join(map(repr, unknown))}"
                               f"{_did_you_mean(unknown, _DOC_FIELDS)}; "
                               f"known: {', '.join(_DOC_FIELDS)}")
    if "version" not in data:
        raise DisturbanceError(f"missing field 'version' (must be {SCHEMA_VERSION})")
    ver = data["version"]
    if isinstance(ver, bool) or not isinstance(ver, (int, float)) or ver != SCHEMA_VERSION:
        raise DisturbanceError(f"unsupported version {ver!r}: this vehicle reads version "
                               f"{SCHEMA_VERSION}")
    doc_id = data.get("id")
    if doc_id is not None:
        if not isinstance(doc_id, str):
            raise DisturbanceError(f"'id' must be a string, got {_type_name(doc_id)}")
        if len(doc_id) > bounds.max_id_chars:
            raise DisturbanceError(f"'id' is {len(doc_id)} characters, above the bound of "
                                   f"{bounds.max_id_chars}")
        if not doc_id.isprintable():
            raise DisturbanceError("'id' must be printable text")
    if "disturbances" not in data:
        raise DisturbanceError("missing field 'disturbances' (an array of entries; [] for none)")
    lst = data["disturbances"]
    if not isinstance(lst, list):
        raise DisturbanceError(f"'disturbances' must be an array, got {_type_name(lst)}")
    if len(lst) > bounds.max_entries:
        raise DisturbanceError(f"{len(lst)} disturbances, above the bound of "
                               f"{bounds.max_entries} entries")
    entries = tuple(_parse_entry(e, i, bounds) for i, e in enumerate(lst))
    return DisturbanceSet(entries, doc_id)


def _parse_entry(e, i: int, b: DisturbanceBounds) -> Disturbance:
    here = f"disturbances[{i}]"
    if not isinstance(e, dict):
        raise DisturbanceError(f"{here} must be an object, got {_type_name(e)}")
    if "type" not in e:
        raise DisturbanceError(f"{here}: missing field 'type' (one of {', '.join(TYPES)})")
    typ = _choice(e["type"], f"{here}.type", TYPES)
    here = f"disturbances[{i}] ({typ})"
    spec = _TYPE_FIELDS[typ]
    unknown = sorted(set(e) - set(_COMMON_FIELDS) - set(spec))
    if unknown:
        raise DisturbanceError(
            f"{here}: unknown field(s) {', '.join(map(repr, unknown))}"
            f"{_did_you_mean(unknown, list(spec) + list(_COMMON_FIELDS))}; a {typ} takes "
            f"{', '.join(list(spec) + list(_COMMON_FIELDS[1:]))}")
    target = _choice(e.get("target", "accel"), f"{here}.target", TARGETS)
    if target == "accel":
        if "axis" in e:
            raise DisturbanceError(f"{here}: 'axis' is for target force/torque; an accel "
                                   f"entry names a 'channel' ({', '.join(CHANNELS)})")
        if "channel" not in e:
            raise DisturbanceError(f"{here}: missing field 'channel' (one of "
                                   f"{', '.join(CHANNELS)})")
        where = _choice(e["channel"], f"{here}.channel", CHANNELS)
        limit = b.max_accel
    else:
        if "channel" in e:
            raise DisturbanceError(f"{here}: 'channel' is for target accel; a {target} entry "
                                   f"names an 'axis' ({', '.join(AXES)})")
        if "axis" not in e:
            raise DisturbanceError(f"{here}: missing field 'axis' (one of {', '.join(AXES)})")
        where = _choice(e["axis"], f"{here}.axis", AXES)
        limit = b.max_force_n if target == "force" else b.max_torque_nm
    for name, required in spec.items():
        if required and name not in e:
            raise DisturbanceError(f"{here}: missing field {name!r}")
    kw: dict = {}
    for name in spec:
        if name in e and name != "seed":
            kw[name] = _number(e[name], f"{here}.{name}")
    unit = _UNITS[target] if target != "accel" else (
        "rad/s^2" if where in ("roll", "pitch", "yaw") else "m/s^2")
    peak = abs(kw["amplitude"]) + abs(kw.get("bias", 0.0))
    if typ == "noise":
        peak = abs(kw["amplitude"])
        if kw["amplitude"] < 0:
            raise DisturbanceError(f"{here}.amplitude is the RMS of the noise and must be >= 0, "
                                   f"got {kw['amplitude']!r}")
    if peak > limit:
        what = "|bias| + |amplitude|" if typ == "sinusoid" else "amplitude"
        raise DisturbanceError(f"{here}: {what} = {peak:g} {unit}, above the {target} bound "
                               f"of {limit:g} {unit}")
    for name in ("frequency_hz", "cutoff_hz"):
        if name in kw:
            f = kw[name]
            if name == "cutoff_hz" and f <= 0:
                raise DisturbanceError(f"{here}.cutoff_hz must be > 0 Hz, got {f!r}")
            if f < 0:
                raise DisturbanceError(f"{here}.{name} must be >= 0 Hz, got {f!r}")
            if f > b.max_frequency_hz:
                raise DisturbanceError(f"{here}.{name} = {f:g} Hz, above the bound of "
                                       f"{b.max_frequency_hz:g} Hz")
    if "length_s" in kw:
        _time(kw["length_s"], f"{here}.length_s", b, positive=True)
    if "seed" in e:
        s = e["seed"]
        if isinstance(s, float) and s.is_integer():
            s = int(s)  # JSON has one number type: 7.0 is the integer 7 (as JSON Schema says)
        if isinstance(s, bool) or not isinstance(s, int):
            raise DisturbanceError(f"{here}.seed must be an integer, got {_type_name(s)} "
                                   f"({s!r})")
        if not 0 <= s < 2**64:
            raise DisturbanceError(f"{here}.seed must be in [0, 2^64), got {s}")
        kw["seed"] = s
    start = None
    if "start_s" in e:
        start = _time(_number(e["start_s"], f"{here}.start_s"), f"{here}.start_s", b,
                      positive=False)
    dur = None
    if "duration_s" in e:
        dur = _time(_number(e["duration_s"], f"{here}.duration_s"), f"{here}.duration_s", b,
                    positive=True)
    return Disturbance(type=typ, target=target, where=where, start_s=start, duration_s=dur, **kw)


def _time(v: float, where: str, b: DisturbanceBounds, *, positive: bool) -> float:
    if positive and v <= 0:
        raise DisturbanceError(f"{where} must be > 0 s, got {v!r}")
    if v < 0:
        raise DisturbanceError(f"{where} must be >= 0 s (simulated time), got {v!r}")
    if v > b.max_time_s:
        raise DisturbanceError(f"{where} = {v:g} s, above the bound of {b.max_time_s:g} s")
    return v


EMPTY = DisturbanceSet()


# ---------------------------------------------------------------------------- paper case 3

def case3_document(amplitudes=(0.5, 0.5, 0.5, 0.5, 0.5, 0.5),
                   frequencies_hz=(1.0 / (2.0 * math.pi),) * 6,
                   phases_rad=(0.0,) * 6, start_s: float = 0.0,
                   doc_id: str | None = "case3") -> dict:
    """The paper's case 3: a bounded sinusoid on each of the six velocity equations.

    The paper gives neither amplitudes nor frequencies; the defaults (0.5 sin(t) on every
    channel) respect its condition kappa1 = 1 > dbar. Each argument is a 6-sequence in the
    order roll pitch yaw x y z (a scalar is used for all six).
    """
    def six(v):
        return tuple(v) if isinstance(v, (list, tuple)) else (v,) * 6
    amps, freqs, phases = six(amplitudes), six(frequencies_hz), six(phases_rad)
    if not (len(amps) == len(freqs) == len(phases) == 6):
        raise DisturbanceError("case3_document needs six values per argument")
    doc: dict = {"version": SCHEMA_VERSION}
    if doc_id is not None:
        doc["id"] = doc_id
    doc["disturbances"] = [
        {"type": "sinusoid", "channel": ch, "amplitude": float(a), "frequency_hz": float(f),
         "phase_rad": float(p), "bias": 0.0, "start_s": float(start_s)}
        for ch, a, f, p in zip(CHANNELS, amps, freqs, phases)]
    return doc


def case3_set(*args, bounds: DisturbanceBounds = DisturbanceBounds(), **kw) -> DisturbanceSet:
    """case3_document(...) validated into a DisturbanceSet."""
    return parse_mapping(case3_document(*args, **kw), bounds)
