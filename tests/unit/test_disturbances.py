"""Disturbance documents: every accept/reject path, and evaluate against hand-computed values."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from quadsto_sitl import disturbance_table as dt
from quadsto_sitl import disturbances as d
from quadsto_sitl.disturbances import DisturbanceBounds, DisturbanceError, parse_document


def doc(*entries, **top) -> str:
    body = {"version": 1, **top, "disturbances": list(entries)}
    return json.dumps(body)


def sin_entry(**kw):
    e = {"type": "sinusoid", "channel": "z", "amplitude": 0.5, "frequency_hz": 0.2}
    e.update(kw)
    return e


def ev(s: d.DisturbanceSet, t: float) -> np.ndarray:
    out = np.full(12, 99.0)
    dt.evaluate(s.table, t, out)
    return out


# ------------------------------------------------------------------------------ accepting

def test_minimal_sinusoid_parses_with_defaults():
    s = parse_document(doc(sin_entry()))
    (e,) = s.entries
    assert (e.type, e.target, e.where, e.amplitude, e.frequency_hz) == ("sinusoid", "accel", "z",
                                                                         0.5, 0.2)
    assert e.phase_rad == 0.0 and e.bias == 0.0 and e.start_s is None and e.duration_s is None
    assert s.table.shape == (1, dt.NCOL) and not s.is_resolved


def test_empty_list_is_a_valid_clear_and_bytes_accepted():
    s = parse_document(b'{"version": 1, "disturbances": []}')
    assert len(s) == 0 and s.table.shape == (0, dt.NCOL)
    assert np.all(ev(s, 3.0) == 0.0)


def test_round_trip_document():
    s = parse_document(doc(
        sin_entry(phase_rad=0.3, bias=0.1, start_s=1.0, duration_s=2.0),
        {"type": "step", "target": "force", "axis": "x", "amplitude": 2.0},
        {"type": "gust", "target": "torque", "axis": "y", "amplitude": 0.1, "length_s": 0.5},
        {"type": "noise", "channel": "roll", "amplitude": 0.2, "cutoff_hz": 3.0, "seed": 7},
        id="abc"))
    again = d.parse_mapping(s.to_document())
    assert again == s and again.doc_id == "abc"
    assert np.array_equal(again.resolved(0.5).table, s.resolved(0.5).table)


def test_resolved_fills_only_absent_starts():
    s = parse_document(doc(sin_entry(), sin_entry(start_s=4.0)))
    r = s.resolved(2.5)
    assert [e.start_s for e in r.entries] == [2.5, 4.0] and r.is_resolved
    assert r.resolved(9.0) is r
    # unresolved rows never act
    assert np.all(ev(s, 4.5)[[5]] == ev(parse_document(doc(sin_entry(start_s=4.0))), 4.5)[5])


def test_table_is_read_only():
    s = parse_document(doc(sin_entry(start_s=0.0)))
    with pytest.raises(ValueError):
        s.table[0, 0] = 1.0


def test_table_of_a_next_step_set_is_built_when_first_read_and_equals_the_eager_one():
    """The vehicle's callback makes sets with "at the next step" entries that poll() replaces by
    resolved(now): their table is only built if read, and is then the same table, read-only."""
    text = doc(sin_entry(), {"type": "noise", "channel": "x", "amplitude": 0.1,
                             "cutoff_hz": 3.0, "seed": 7}, sin_entry(start_s=1.0))
    s = parse_document(text)
    assert s._table is None  # no table built by the parse
    t = s.table
    assert t is s.table and not t.flags.writeable
    assert np.array_equal(t, dt.build_table(s.entries), equal_nan=True)
    r = s.resolved(0.25)
    assert r._table is not None  # resolved: built at once, by the thread that resolved it
    assert np.array_equal(r.table, dt.build_table(r.entries)) and not r.table.flags.writeable
    assert parse_document(doc(sin_entry(start_s=0.5)))._table is not None
    assert d.EMPTY._table is not None and d.EMPTY.table.shape == (0, dt.NCOL)
    assert s == parse_document(text)  # equality ignores the cached table


def test_integers_accepted_as_numbers():
    s = parse_document(doc({"type": "step", "channel": "x", "amplitude": 1, "start_s": 0}))
    assert s.entries[0].amplitude == 1.0 and isinstance(s.entries[0].amplitude, float)


# Every document the accepting tests in this file use (test_disturbance_schema checks that the
# JSON Schema accepts each of them and rejects each of REJECTS).
ACCEPTS = [
    doc(sin_entry()),
    doc(),
    doc(sin_entry(phase_rad=0.3, bias=0.1, start_s=1.0, duration_s=2.0),
        {"type": "step", "target": "force", "axis": "x", "amplitude": 2.0},
        {"type": "gust", "target": "torque", "axis": "y", "amplitude": 0.1, "length_s": 0.5},
        {"type": "noise", "channel": "roll", "amplitude": 0.2, "cutoff_hz": 3.0, "seed": 7},
        id="abc"),
    doc(sin_entry(), sin_entry(start_s=4.0)),
    doc({"type": "step", "channel": "x", "amplitude": 1, "start_s": 0}),
    doc(sin_entry(channel="pitch", amplitude=0.5, frequency_hz=0.25, phase_rad=0.5, bias=0.1,
                  start_s=2.0, duration_s=3.0)),
    doc({"type": "step", "channel": "roll", "amplitude": 0.3, "start_s": 1.0},
        {"type": "step", "target": "force", "axis": "z", "amplitude": -2.0, "start_s": 0.0},
        {"type": "gust", "target": "torque", "axis": "x", "amplitude": 0.4, "length_s": 2.0,
         "start_s": 1.0},
        {"type": "step", "target": "torque", "axis": "z", "amplitude": 0.05, "start_s": 0.0}),
    doc({"type": "noise", "channel": "y", "amplitude": 0.7, "cutoff_hz": 4.0, "seed": 42,
         "start_s": 0.0}),
    doc({"type": "noise", "channel": "y", "amplitude": 0.7, "cutoff_hz": 4.0, "seed": 7.0}),
    doc(sin_entry(amplitude=30.0, bias=-20.0)),  # peak 50: at the bound, accepted
    doc(sin_entry(), id=None),
]


@pytest.mark.parametrize("payload", ACCEPTS)
def test_accepted_examples(payload):
    s = parse_document(payload)
    assert d.parse_mapping(s.to_document()) == s


def test_integral_float_seed_is_the_integer():
    s = parse_document(doc({"type": "noise", "channel": "y", "amplitude": 0.7, "cutoff_hz": 4.0,
                            "seed": 7.0}))
    assert s.entries[0].seed == 7 and isinstance(s.entries[0].seed, int)


def test_unknown_field_suggests_the_close_name():
    with pytest.raises(DisturbanceError, match=r"'amplitud'.*did you mean 'amplitude'"):
        parse_document(doc(sin_entry(amplitud=1.0)))
    with pytest.raises(DisturbanceError, match=r"'disturbance'.*did you mean 'disturbances'"):
        parse_document('{"version": 1, "disturbance": []}')


# ------------------------------------------------------------------------------ rejecting

REJECTS = [
    (b"\xff\xfe{}", "not UTF-8"),
    (b"", "empty"),
    (b"{not json", "not valid JSON"),
    (b'{"version": 1, "disturbances": [], "version": 1}', "duplicate key"),
    (b"[1, 2]", "must be a JSON object"),
    (b'"text"', "must be a JSON object"),
    (b'{"disturbances": []}', "missing field 'version'"),
    (b'{"version": 2, "disturbances": []}', "unsupported version 2"),
    (b'{"version": "1", "disturbances": []}', "unsupported version"),
    (b'{"version": true, "disturbances": []}', "unsupported version"),
    (b'{"version": 1}', "missing field 'disturbances'"),
    (b'{"version": 1, "disturbances": {}}', "'disturbances' must be an array"),
    (b'{"version": 1, "disturbances": [], "extra": 0}', "unknown document field(s) 'extra'"),
    (b'{"version": 1, "id": 5, "disturbances": []}', "'id' must be a string"),
    (doc(5), "disturbances[0] must be an object"),
    (doc({"channel": "z", "amplitude": 1}), "missing field 'type'"),
    (doc({"type": "square", "channel": "z", "amplitude": 1}), "type is 'square'"),
    (doc(sin_entry(colour="red")), "unknown field(s) 'colour'"),
    (doc({"type": "step", "channel": "z", "amplitude": 1, "frequency_hz": 1}),
     "unknown field(s) 'frequency_hz'"),
    (doc({"type": "step", "channel": "z"}), "missing field 'amplitude'"),
    (doc({"type": "sinusoid", "channel": "z", "amplitude": 1}), "missing field 'frequency_hz'"),
    (doc({"type": "gust", "channel": "z", "amplitude": 1}), "missing field 'length_s'"),
    (doc({"type": "noise", "channel": "z", "amplitude": 1}), "missing field 'cutoff_hz'"),
    (doc({"type": "step", "amplitude": 1}), "missing field 'channel'"),
    (doc({"type": "step", "target": "force", "amplitude": 1}), "missing field 'axis'"),
    (doc({"type": "step", "channel": "up", "amplitude": 1}), "channel is 'up'"),
    (doc({"type": "step", "target": "wind", "channel": "z", "amplitude": 1}), "target is 'wind'"),
    (doc({"type": "step", "target": "force", "axis": "roll", "amplitude": 1}), "axis is 'roll'"),
    (doc({"type": "step", "target": "force", "channel": "z", "amplitude": 1}),
     "'channel' is for target accel"),
    (doc({"type": "step", "channel": "z", "axis": "z", "amplitude": 1}),
     "'axis' is for target force/torque"),
    (doc(sin_entry(amplitude="0.5")), "amplitude must be a number, got a string"),
    (doc(sin_entry(amplitude=True)), "amplitude must be a number, got a boolean"),
    (doc(sin_entry(amplitude=None)), "amplitude must be a number, got null"),
    (doc(sin_entry(amplitude=[1])), "amplitude must be a number, got an array"),
    (doc(sin_entry(channel=3)), "channel must be a string"),
    (doc({"type": "noise", "channel": "z", "amplitude": 1, "cutoff_hz": 1, "seed": 1.5}),
     "seed must be an integer"),
    (doc({"type": "noise", "channel": "z", "amplitude": 1, "cutoff_hz": 1, "seed": -1}),
     "seed must be in"),
    (doc({"type": "noise", "channel": "z", "amplitude": 1, "cutoff_hz": 1, "seed": False}),
     "seed must be an integer"),
    (b'{"version": 1, "disturbances": [{"type": "step", "channel": "z", "amplitude": NaN}]}',
     "NaN is not a JSON number"),
    (b'{"version": 1, "disturbances": [{"type": "step", "channel": "z", "amplitude": Infinity}]}',
     "Infinity is not a JSON number"),
    (b'{"version": 1, "disturbances": [{"type": "step", "channel": "z", "amplitude": -Infinity}]}',
     "Infinity is not a JSON number"),
    (b'{"version": 1, "disturbances": [{"type": "step", "channel": "z", "amplitude": 1e999}]}',
     "must be a finite number"),
    (doc(sin_entry(amplitude=51.0)), "above the accel bound of 50"),
    (doc(sin_entry(amplitude=40.0, bias=-20.0)), "|bias| + |amplitude| = 60"),
    (doc({"type": "step", "target": "force", "axis": "z", "amplitude": -150}),
     "above the force bound of 100 N"),
    (doc({"type": "gust", "target": "torque", "axis": "z", "amplitude": 11, "length_s": 1}),
     "above the torque bound of 10 N m"),
    (doc(sin_entry(frequency_hz=500.0)), "frequency_hz = 500 Hz, above the bound"),
    (doc(sin_entry(frequency_hz=-1.0)), "frequency_hz must be >= 0 Hz"),
    (doc({"type": "noise", "channel": "z", "amplitude": 1, "cutoff_hz": 0}), "cutoff_hz must be > 0"),
    (doc({"type": "noise", "channel": "z", "amplitude": -1, "cutoff_hz": 1}), "RMS"),
    (doc({"type": "gust", "channel": "z", "amplitude": 1, "length_s": 0}), "length_s must be > 0"),
    (doc(sin_entry(duration_s=-1.0)), "duration_s must be > 0 s"),
    (doc(sin_entry(duration_s=0)), "duration_s must be > 0 s"),
    (doc(sin_entry(start_s=-0.5)), "start_s must be >= 0 s"),
    (doc(sin_entry(start_s=2e6)), "start_s = 2e+06 s, above the bound"),
    (doc(*[sin_entry()] * 33), "33 disturbances, above the bound of 32 entries"),
    (b"[" * 50000 + b"]" * 50000, "payload is 100000 bytes, above the bound"),
    (b"[" * 30000 + b"]" * 30000, "nested too deeply"),
    (doc(id="x" * 200), "'id' is 200 characters"),
]


@pytest.mark.parametrize("payload, reason", REJECTS, ids=[r for _, r in REJECTS])
def test_rejected_whole_with_reason(payload, reason):
    with pytest.raises(DisturbanceError) as info:
        parse_document(payload)
    assert reason in str(info.value), str(info.value)


def test_one_bad_entry_rejects_the_whole_document_and_names_it():
    with pytest.raises(DisturbanceError, match=r"disturbances\[2\] \(sinusoid\).amplitude"):
        parse_document(doc(sin_entry(), sin_entry(), sin_entry(amplitude="big")))


def test_bounds_are_configurable():
    tight = DisturbanceBounds(max_accel=0.1, max_entries=1, max_payload_bytes=200)
    with pytest.raises(DisturbanceError, match="above the accel bound of 0.1"):
        parse_document(doc(sin_entry()), tight)
    with pytest.raises(DisturbanceError, match="2 disturbances, above the bound of 1"):
        parse_document(doc(sin_entry(amplitude=0.01), sin_entry(amplitude=0.01)), tight)
    with pytest.raises(DisturbanceError, match="above the bound of 200 bytes"):
        parse_document(doc(sin_entry(amplitude=0.01), id="y" * 200), tight)
    assert len(parse_document(doc(sin_entry(amplitude=0.1)), tight)) == 1


def test_wrong_payload_type():
    with pytest.raises(DisturbanceError, match="bytes or text"):
        parse_document(12)  # type: ignore[arg-type]


def test_load_document_file(tmp_path):
    p = tmp_path / "d.json"
    p.write_text(doc(sin_entry(start_s=0.0)))
    assert len(d.load_document_file(p)) == 1
    with pytest.raises(DisturbanceError, match="no such file"):
        d.load_document_file(tmp_path / "missing.json")
    p.write_text("{")
    with pytest.raises(DisturbanceError, match=r"d\.json: not valid JSON"):
        d.load_document_file(p)


# ------------------------------------------------------------------------------ evaluate

def test_sinusoid_values_and_window():
    s = parse_document(doc(sin_entry(channel="pitch", amplitude=0.5, frequency_hz=0.25,
                                     phase_rad=0.5, bias=0.1, start_s=2.0, duration_s=3.0)))
    assert np.all(ev(s, 1.999) == 0.0)
    for t in (2.0, 3.3, 4.999):
        out = ev(s, t)
        assert out[1] == pytest.approx(0.1 + 0.5 * math.sin(2 * math.pi * 0.25 * (t - 2.0) + 0.5),
                                       abs=1e-15)
        assert np.count_nonzero(out) == 1
    assert np.all(ev(s, 5.0) == 0.0)  # end exclusive


def test_step_gust_and_targets_land_in_the_right_slots():
    s = parse_document(doc(
        {"type": "step", "channel": "roll", "amplitude": 0.3, "start_s": 1.0},
        {"type": "step", "target": "force", "axis": "z", "amplitude": -2.0, "start_s": 0.0},
        {"type": "gust", "target": "torque", "axis": "x", "amplitude": 0.4, "length_s": 2.0,
         "start_s": 1.0},
        {"type": "step", "target": "torque", "axis": "z", "amplitude": 0.05, "start_s": 0.0},
        {"type": "step", "target": "force", "axis": "y", "amplitude": 1.5, "start_s": 0.0},
    )).resolved(0.0)
    out = ev(s, 0.5)
    expect = np.zeros(12)
    expect[8], expect[11], expect[7] = -2.0, 0.05, 1.5
    assert np.array_equal(out, expect)
    out = ev(s, 1.5)  # gust at tau = 0.5 of 2.0: 0.2 * (1 - cos(pi/2)) = 0.2
    expect[0] = 0.3
    expect[9] = 0.5 * 0.4 * (1 - math.cos(2 * math.pi * 0.5 / 2.0))
    assert out == pytest.approx(expect, abs=1e-15)
    assert ev(s, 2.0)[9] == pytest.approx(0.4, abs=1e-15)  # peak at length/2
    assert ev(s, 3.0)[9] == pytest.approx(0.0, abs=1e-15)
    assert ev(s, 3.5)[9] == 0.0  # over after length_s


def test_entries_add_up_and_channels_map():
    ents = [{"type": "step", "channel": ch, "amplitude": float(i + 1), "start_s": 0.0}
            for i, ch in enumerate(d.CHANNELS)]
    ents.append({"type": "step", "channel": "z", "amplitude": 10.0, "start_s": 0.0})
    out = ev(parse_document(doc(*ents)), 1.0)
    assert list(out[:6]) == [1.0, 2.0, 3.0, 4.0, 5.0, 16.0] and np.all(out[6:] == 0.0)


def test_noise_repeats_with_seed_and_has_requested_rms_and_band():
    e = {"type": "noise", "channel": "y", "amplitude": 0.7, "cutoff_hz": 4.0, "seed": 42,
         "start_s": 0.0}
    a, b = parse_document(doc(e)), parse_document(doc(e))
    c = parse_document(doc({**e, "seed": 43}))
    assert np.array_equal(a.table, b.table) and not np.array_equal(a.table, c.table)
    freqs = [f for f, _ in dt.noise_components(4.0, 42)]
    assert all(0.0 < f <= 4.0 for f in freqs) and len(set(freqs)) == dt.NOISE_COMPONENTS
    ts = np.arange(0.0, 100.0, 0.002)
    v = np.array([ev(a, t)[4] for t in ts])
    assert np.sqrt(np.mean(v ** 2)) == pytest.approx(0.7, rel=0.05)
    # no energy above the cutoff: spectrum beyond 4 Hz is negligible
    spec = np.abs(np.fft.rfft(v)) ** 2
    f = np.fft.rfftfreq(len(v), 0.002)
    assert spec[f > 4.2].sum() < 1e-3 * spec.sum()
    # the same function of t whatever order it is evaluated in
    assert ev(a, 37.123)[4] == ev(b, 37.123)[4]


def test_noise_components_are_pinned():
    # splitmix64-based: fixed numbers, whatever numpy version; a change here changes runs.
    f0, p0 = dt.noise_components(1.0, 0)[0]
    assert 0.0 < f0 <= 1.0 / dt.NOISE_COMPONENTS and 0.0 <= p0 < 2 * math.pi
    assert dt.noise_components(1.0, 0) == dt.noise_components(1.0, 0)
    assert dt._splitmix64(0)[1] == 0xE220A8397B1DCDAF  # reference splitmix64 first output


def test_case3_helper():
    s = d.case3_set(amplitudes=0.5, frequencies_hz=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6),
                    phases_rad=0.0, start_s=0.0)
    assert [e.where for e in s.entries] == list(d.CHANNELS) and s.is_resolved
    out = ev(s, 1.25)
    for j, f in enumerate((0.1, 0.2, 0.3, 0.4, 0.5, 0.6)):
        assert out[j] == pytest.approx(0.5 * math.sin(2 * math.pi * f * 1.25), abs=1e-15)
    default = d.case3_set()
    assert ev(default, 2.0)[:6] == pytest.approx([0.5 * math.sin(2.0)] * 6, abs=1e-15)
    with pytest.raises(DisturbanceError):
        d.case3_set(amplitudes=(1.0, 2.0))
    with pytest.raises(DisturbanceError, match="above the accel bound"):
        d.case3_set(amplitudes=100.0)


def test_bounds_validate_themselves_and_load_from_toml(tmp_path):
    from quadsto_sitl.params import ConfigError
    with pytest.raises(DisturbanceError, match="max_accel must be a number > 0"):
        DisturbanceBounds(max_accel=-1.0)
    with pytest.raises(DisturbanceError, match="max_entries must be an integer"):
        DisturbanceBounds(max_entries=2.5)
    with pytest.raises(DisturbanceError, match="max_force_n must be a number > 0"):
        DisturbanceBounds(max_force_n=math.inf)
    assert d.load_bounds(None) == DisturbanceBounds()
    p = tmp_path / "b.toml"
    p.write_text("[disturbance_bounds]\nmax_accel = 2\nmax_entries = 3\n")
    b = d.load_bounds(p)
    assert b.max_accel == 2.0 and b.max_entries == 3 and b.max_force_n == 100.0
    with pytest.raises(DisturbanceError, match="above the accel bound of 2 m/s"):
        parse_document(doc(sin_entry(amplitude=2.5)), b)
    p.write_text("[disturbance_bounds]\nmax_acel = 2\n")
    with pytest.raises(ConfigError, match="unknown key.*max_acel"):
        d.load_bounds(p)
    p.write_text("[disturbance_bounds]\nmax_accel = 0\n")
    with pytest.raises(ConfigError, match="max_accel must be a number > 0"):
        d.load_bounds(p)
