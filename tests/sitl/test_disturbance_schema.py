"""The published JSON Schema of the disturbance document agrees with the Python validator.

On every accepted and rejected example of the suite (test_disturbances, test_zenoh_channel)
and on Hypothesis-generated documents near the rules' edges: the schema (validated with the
`jsonschema` package, plus the schema's one custom keyword x-maxAbsSum) accepts a decoded
document exactly when `parse_mapping` does. Payloads rejected before a document exists (not
UTF-8, not JSON, NaN, duplicate keys, too large) are `decode_payload`'s and are checked to be
rejected there.
"""

from __future__ import annotations

import json
import subprocess
import sys

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import test_disturbances as td
import test_zenoh_channel as tz
from quadsto_sitl import disturbance_schema as ds
from quadsto_sitl.disturbances import (DisturbanceBounds, DisturbanceError, case3_document,
                                       decode_payload, parse_mapping)

DEFAULT = DisturbanceBounds()
CHANNEL_BOUNDS = DisturbanceBounds(max_accel=2.0, max_force_n=10.0, max_payload_bytes=4096)


def python_accepts(data, bounds) -> bool:
    try:
        parse_mapping(data, bounds)
        return True
    except DisturbanceError:
        return False


def agree(payload, bounds, expect: bool | None = None) -> None:
    """The schema and parse_document give the same verdict on `payload` (and `expect`)."""
    try:
        data = decode_payload(payload, bounds)
    except DisturbanceError:
        assert expect is not True
        return  # rejected before there is a document: the schema does not apply
    py = python_accepts(data, bounds)
    sch = ds.validator(bounds).is_valid(data)
    assert py == sch, (payload[:300], py, sch)
    if expect is not None:
        assert py == expect


def test_schema_is_valid_draft_2020_12():
    jsonschema.Draft202012Validator.check_schema(ds.document_schema())


@pytest.mark.parametrize("payload", td.ACCEPTS + [json.dumps(case3_document(start_s=1.0))])
def test_accepted_examples_valid(payload):
    agree(payload, DEFAULT, expect=True)


@pytest.mark.parametrize("payload, reason", td.REJECTS, ids=[r for _, r in td.REJECTS])
def test_rejected_examples_invalid(payload, reason):
    agree(payload, DEFAULT, expect=False)


@pytest.mark.parametrize("payload, reason", tz.BAD, ids=[r for _, r in tz.BAD])
def test_channel_rejects_invalid_under_its_bounds(payload, reason):
    agree(payload, CHANNEL_BOUNDS, expect=False)


def test_shipped_case3_file_valid():
    from importlib.resources import files
    raw = (files("quadsto_sitl") / "data/scenarios/case3_disturbance.json").read_bytes()
    agree(raw, DEFAULT, expect=True)


def test_printable_pattern_matches_isprintable_on_the_bmp():
    import re
    rx = re.compile(ds.printable_pattern())
    for c in range(0, 0x10000, 7):
        ch = chr(c)
        assert bool(rx.match(ch)) == ch.isprintable(), hex(c)


def test_a_standard_validator_without_the_custom_keyword_is_only_more_permissive():
    doc = json.loads(td.doc(td.sin_entry(amplitude=40.0, bias=-20.0)))
    assert not ds.validator().is_valid(doc)
    assert jsonschema.Draft202012Validator(ds.document_schema()).is_valid(doc)


def test_cli_prints_the_schema_with_the_vehicle_bounds(tmp_path):
    b = tmp_path / "b.toml"
    b.write_text("[disturbance_bounds]\nmax_accel = 2\n")
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "disturb", "schema",
                          "--disturbance-bounds", str(b)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    schema = json.loads(out.stdout)
    assert schema == ds.document_schema(DisturbanceBounds(max_accel=2.0))
    bad = tmp_path / "bad.toml"
    bad.write_text("[disturbance_bounds]\nmax_acel = 2\n")
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "disturb", "schema",
                          "--disturbance-bounds", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "max_acel" in out.stderr and "Traceback" not in out.stderr


# ------------------------------------------------------------------ generated documents

_NUMBERS = st.one_of(
    st.floats(-60, 60), st.integers(-60, 60), st.sampled_from([0, 0.0, 50, -50, 1e6, 2e6, 200,
                                                               201, 10, 100, 2**64, 1e308]),
    st.floats(allow_nan=False, allow_infinity=True), st.integers(-2**70, 2**70))
_JUNK = st.one_of(st.none(), st.booleans(), st.text(max_size=4), st.lists(st.integers(),
                                                                          max_size=2), st.just({}))
_VALUE = st.one_of(_NUMBERS, _NUMBERS, _NUMBERS, _JUNK)
_FIELDS = ("target", "channel", "axis", "start_s", "duration_s", "amplitude", "frequency_hz",
           "phase_rad", "bias", "length_s", "cutoff_hz", "seed", "colour")


@st.composite
def entries(draw):
    typ = draw(st.sampled_from(["sinusoid", "step", "gust", "noise", "square", 3]))
    e: dict = {} if draw(st.integers(0, 20)) == 0 else {"type": typ}
    target = draw(st.sampled_from([None, "accel", "force", "torque", "wind", 1]))
    if target is not None:
        e["target"] = target
    if draw(st.booleans()):
        e["channel"] = draw(st.sampled_from(["roll", "z", "x", "up", 2]))
    if draw(st.booleans()) or target in ("force", "torque"):
        e["axis"] = draw(st.sampled_from(["x", "y", "z", "roll", None]))
    for name in _FIELDS[3:]:
        if draw(st.integers(0, 3)) == 0:
            continue
        if name == "seed":
            e[name] = draw(st.one_of(st.integers(-3, 2**65), st.floats(-2, 1e20), _JUNK))
        elif name != "colour" or draw(st.integers(0, 5)) == 0:
            e[name] = draw(_VALUE)
    return e


@st.composite
def documents(draw):
    d: dict = {}
    if draw(st.integers(0, 15)):
        d["version"] = draw(st.sampled_from([1, 1, 1, 1.0, 2, "1", True, None]))
    if draw(st.booleans()):
        d["id"] = draw(st.one_of(st.none(), st.integers(), st.text(alphabet=st.characters(max_codepoint=0xFFFF), max_size=140),
                                 st.text(alphabet=st.characters(max_codepoint=0xFFFF),
                                         max_size=8)))
    if draw(st.integers(0, 15)):
        n = draw(st.sampled_from([0, 1, 1, 2, 3, 33]))
        base = draw(entries())
        d["disturbances"] = ([base] * n if n > 3 else [draw(entries()) for _ in range(n)])
    if draw(st.integers(0, 20)) == 0:
        d["extra"] = 1
    return d


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(documents(), st.sampled_from([DEFAULT, CHANNEL_BOUNDS]))
def test_schema_and_validator_agree_on_generated_documents(doc, bounds):
    id_ = doc.get("id")
    if isinstance(id_, str) and any(ord(c) > 0xFFFF for c in id_):
        return  # the printable pattern is exact on the BMP only (module docstring)
    assert python_accepts(doc, bounds) == ds.validator(bounds).is_valid(doc), doc


def test_cli_schema_out_never_writes_over_its_input_or_an_existing_file(tmp_path):
    b = tmp_path / "b.toml"
    b.write_text("[disturbance_bounds]\nmax_accel = 2\n")
    cmd = [sys.executable, "-m", "gcs_tools.cli", "disturb", "schema", "--disturbance-bounds",
           str(b), "--out"]
    out = subprocess.run(cmd + [str(b)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "input" in out.stderr and "Traceback" not in out.stderr
    assert b.read_text() == "[disturbance_bounds]\nmax_accel = 2\n"
    target = tmp_path / "schema.json"
    target.write_text("mine")
    out = subprocess.run(cmd + [str(target)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--force" in out.stderr and target.read_text() == "mine"
    out = subprocess.run(cmd + [str(target), "--force"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(target.read_text()) == ds.document_schema(DisturbanceBounds(max_accel=2.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.toml", "schema.json"]
