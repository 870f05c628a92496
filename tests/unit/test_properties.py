"""Property-based tests (Hypothesis) of the parsers that take outside input.

Each has a bounded example budget (`max_examples`) so the suite stays quick; `deadline=None`
because the machine is shared and a slow example is not a failure.

- telemetry fast path: any bytes give None (pymavlink's path) or exactly pymavlink's decode;
- disturbance parser: accepted documents re-serialise to an equal set, rejected ones raise a
  DisturbanceError with a reason and leave the input untouched;
- tlog reader: any corruption of a real log never raises, accounts for every byte, and still
  yields every record the corruption did not touch;
- parameter table: a write succeeds exactly when writable, finite and in bounds, and a refused
  write changes nothing;
- `--set` parser: section.key=<any TOML literal> comes back as that value; anything else is a
  ConfigError naming the --set, never another exception;
- vehicle --config: any file gives values the parser keeps, or a ConfigError naming the file.
"""

from __future__ import annotations

import copy
import json
import math
import struct

import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from quadsto_sitl.disturbances import DisturbanceError, parse_document, parse_mapping
from quadsto_sitl.mavwire.fastpath import decode_telemetry
from quadsto_sitl.mavwire.tlog import TlogStats, TlogWriter, iter_tlog
from quadsto_sitl.params import Airframe, ConfigError
from quadsto_sitl.scenario import SECTIONS, parse_override
from test_disturbance_schema import documents
from vehicle.params_table import ParamTable, default_specs

BUDGET = settings(max_examples=200, deadline=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

_f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


def _mav(sysid: int = 1, compid: int = 1):
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    return m


@st.composite
def telemetry_frames(draw) -> bytes:
    """One packed ATTITUDE or LOCAL_POSITION_NED (or another message) from pymavlink."""
    m = _mav(draw(st.integers(1, 255)), draw(st.integers(0, 255)))
    m.seq = draw(st.integers(0, 255))
    t = draw(st.integers(0, 2**32 - 1))
    kind = draw(st.sampled_from(["att", "lpos", "att", "lpos", "hb"]))
    if kind == "hb":
        return m.heartbeat_encode(2, 12, 0, 0, 4).pack(m)
    v = [draw(_f32) for _ in range(6)]
    enc = m.attitude_encode if kind == "att" else m.local_position_ned_encode
    return enc(t, *v).pack(m)


@st.composite
def datagrams(draw) -> bytes:
    """Real telemetry frames glued into one datagram, then maybe flipped, cut or extended."""
    data = b"".join(draw(st.lists(telemetry_frames(), min_size=1, max_size=3)))
    op = draw(st.sampled_from(["none", "flip", "cut", "junk", "none"]))
    b = bytearray(data)
    if op == "flip":
        i = draw(st.integers(0, len(b) - 1))
        b[i] ^= draw(st.integers(1, 255))
    elif op == "cut":
        b = b[:draw(st.integers(0, len(b) - 1))]
    elif op == "junk":
        b += draw(st.binary(min_size=1, max_size=8))
    return bytes(b)


def _same_value(a: float, b: float) -> bool:
    return struct.pack("<f", a) == struct.pack("<f", b) or (math.isnan(a) and math.isnan(b))


@BUDGET
@given(st.one_of(st.binary(max_size=120), datagrams()))
def test_telemetry_decoder_rejects_cleanly_or_equals_pymavlink(data):
    fast = decode_telemetry(data)
    event("fast path" if fast is not None else "left to pymavlink")
    if fast is None:
        return
    msgs = _mav().parse_buffer(bytearray(data)) or []
    assert len(msgs) == len(fast)
    for (mid, sysid, compid, t_ms, vals), m in zip(fast, msgs):
        assert (mid, sysid, compid) == (m.get_msgId(), m.get_srcSystem(), m.get_srcComponent())
        assert t_ms == m.time_boot_ms
        names = (("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
                 if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE else ("x", "y", "z", "vx", "vy", "vz"))
        assert all(_same_value(a, getattr(m, n)) for a, n in zip(vals, names))


def test_telemetry_decoder_fast_path_is_exercised():
    m = _mav(7, 1)
    data = m.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(m)
    assert decode_telemetry(data)[0][:4] == (mavlink.MAVLINK_MSG_ID_ATTITUDE, 7, 1, 5)


# ------------------------------------------------------------------------ disturbances

@BUDGET
@given(documents())
def test_disturbance_parser_round_trips_or_rejects_with_a_reason(doc):
    before = copy.deepcopy(doc)
    try:
        s = parse_document(json.dumps(doc))
    except DisturbanceError as exc:
        assert str(exc).strip()
        assert doc == before
        return
    assert doc == before
    again = parse_document(json.dumps(s.to_document()))
    assert again == s and again.to_document() == s.to_document()
    assert parse_mapping(s.to_document()) == s


@BUDGET
@given(st.binary(max_size=200))
def test_disturbance_parser_on_any_bytes_raises_only_its_error(raw):
    try:
        parse_document(raw)
    except DisturbanceError as exc:
        assert str(exc).strip()


# ------------------------------------------------------------------------ tlog reader

def _log_records() -> list[bytes]:
    m = _mav(1, 1)
    frames = []
    for k in range(12):
        frames.append(m.attitude_encode(k * 4, 0.01 * k, -0.02, 0.5, 0, 0, 0).pack(m))
        frames.append(m.local_position_ned_encode(k * 4, 1.0, 2.0, -k * 0.1, 0, 0, 0).pack(m))
        if k % 4 == 0:
            frames.append(m.heartbeat_encode(2, 12, 128, 0, 4).pack(m))
            frames.append(m.statustext_encode(6, f"note {k}".encode()).pack(m))
    return frames


_RECORDS = _log_records()


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.data())
def test_tlog_reader_survives_any_corruption_and_counts_it(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("tlog") / "run.tlog"
    with TlogWriter(path) as w:
        for i, f in enumerate(_RECORDS):
            w.write_frame(f, 1.7e9 + i * 0.004)
    raw = bytearray(path.read_bytes())
    offsets, pos = [], 0
    for f in _RECORDS:
        offsets.append((pos, pos + 8 + len(f)))
        pos += 8 + len(f)
    op = data.draw(st.sampled_from(["flip", "flips", "cut", "insert", "delete", "none"]))
    touched: set[int] = set()   # records whose bytes changed
    if op in ("flip", "flips"):
        for _ in range(1 if op == "flip" else data.draw(st.integers(2, 20))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] ^= data.draw(st.integers(1, 255))
            touched |= {k for k, (a, b) in enumerate(offsets) if a <= i < b}
    elif op == "cut":
        n = data.draw(st.integers(0, len(raw) - 1))
        touched |= {k for k, (a, b) in enumerate(offsets) if b > n}
        del raw[n:]
    elif op in ("insert", "delete"):
        i = data.draw(st.integers(0, len(raw) - 1))
        if op == "insert":
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=30))
        else:
            del raw[i:i + data.draw(st.integers(1, 30))]
        touched |= {k for k, (a, b) in enumerate(offsets) if b > i}  # may shift: unchecked
        if op == "insert":
            touched -= {k for k, (a, b) in enumerate(offsets) if a >= i}  # shifted, intact
    path.write_bytes(bytes(raw))
    st_ = TlogStats()
    got = [m.get_msgbuf() for _, m in iter_tlog(path, st_)]  # never raises
    event(f"{op}: {'skipped bytes' if st_.skipped_bytes else 'no skip'}")
    assert st_.frames == len(got)
    used = sum(8 + len(b) for b in got) + st_.skipped_bytes + st_.truncated_tail_bytes
    assert used <= len(raw) and (st_.unknown or used == len(raw))
    if op == "none":
        assert got == _RECORDS and st_.skipped_bytes == st_.truncated_tail_bytes == 0
    if op in ("flip", "flips", "cut", "insert"):
        intact = [bytes(f) for k, f in enumerate(_RECORDS) if k not in touched]
        it = iter(bytes(b) for b in got)
        assert all(any(f == g for g in it) for f in intact)  # in order, none lost


# ------------------------------------------------------------------------ parameter table

_TABLE_SPECS = default_specs(Airframe(), sysid=1, control_ms=1, physics_hz=4000)
_NAMES = [s.name for s in _TABLE_SPECS]


@BUDGET
@given(st.lists(st.tuples(st.one_of(st.sampled_from(_NAMES), st.text(max_size=17)),
                          st.one_of(st.floats(), st.floats(-1e3, 1e3), st.integers(-5, 5))),
                max_size=20))
def test_parameter_table_writes_exactly_the_valid_values(writes):
    table = ParamTable(_TABLE_SPECS)
    expect = {s.name: float(s.default) for s in _TABLE_SPECS}
    for name, value in writes:
        spec = next((s for s in _TABLE_SPECS if s.name == name), None)
        ok = (spec is not None and spec.writable and math.isfinite(value)
              and spec.minimum <= value <= spec.maximum)
        reason = table.set(name, value)
        assert (reason is None) == ok, (name, value, reason)
        if ok:
            expect[name] = float(value)
        else:
            assert reason and (name in reason or repr(name) in reason)
        assert [table.value_at(i) for i in range(len(table))] == [expect[n] for n in _NAMES]
    assert [table.index(n) for n in _NAMES] == list(range(len(_NAMES)))


# ------------------------------------------------------------------------ --set parser

_KEY = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,11}", fullmatch=True)
_TOML_VALUE = st.one_of(st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=False),
                        st.booleans(), st.lists(st.integers(-100, 100), max_size=4),
                        st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7e,
                                                       exclude_characters='"\\'), max_size=12))


def _toml_literal(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "inf" if v == math.inf else "-inf" if v == -math.inf else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(str, v)) + "]"
    return str(v)


@BUDGET
@given(st.sampled_from(SECTIONS), _KEY, _TOML_VALUE)
def test_set_parser_reads_any_toml_literal(section, key, value):
    assert parse_override(f"{section}.{key}={_toml_literal(value)}") == (section, key, value)
    assert parse_override(f" {section}.{key} = {_toml_literal(value)} ") == (section, key, value)


@BUDGET
@given(st.text(max_size=40))
def test_set_parser_on_any_text_gives_a_triple_or_a_config_error(text):
    try:
        section, key, _ = parse_override(text)
    except ConfigError as exc:
        assert "--set" in str(exc)
        return
    assert section in SECTIONS and key and "." not in key


# ------------------------------------------------------------------------ vehicle --config

def _vehicle_parser():
    from vehicle import cli
    return cli.build_parser()


_VALUES = st.one_of(st.integers(-5, 5000), st.floats(allow_nan=False), st.booleans(),
                    st.text(max_size=12), st.sampled_from(["lockstep", "realtime", "partial",
                                                           "land", "127.0.0.1:0"]))


@BUDGET
@given(st.dictionaries(st.one_of(st.sampled_from(
    ["clock", "control_ms", "physics_hz", "tlog", "no_zenoh", "sensors", "failsafe",
     "speed_factor", "seed", "tlog_max_mb", "colour"]), st.text(max_size=8)), _VALUES,
    max_size=6), st.sampled_from([None, "clock", "logs", "sensors", "nope"]))
def test_vehicle_config_file_gives_valid_values_or_a_config_error(tmp_path_factory, keys, table):
    from vehicle.config_file import _toml_value, config_defaults
    path = tmp_path_factory.mktemp("cfg") / "v.toml"
    body = "".join(f'"{k}" = {_toml_value(v)}\n' for k, v in keys.items()
                   if '"' not in k and "\\" not in k)
    path.write_text((f"[{table}]\n" if table else "") + body)
    parser = _vehicle_parser()
    try:
        values = config_defaults(parser, str(path))
    except ConfigError as exc:
        assert str(path) in str(exc)
        return
    parser.set_defaults(**values)
    ns = parser.parse_args([])
    for k, v in values.items():
        assert getattr(ns, k) == v
