"""JSON out is JSON: every JSON the project prints, writes or sends is written by
quadsto_sitl.jsonout.dumps (non-finite numbers as null, with a "nonfinite" key saying why) or by
json.dump(s) with allow_nan=False; a strict parser reads every --json line."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import pytest

from quadsto_sitl.jsonout import dumps

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("quadsto_sitl", "vehicle", "gcs_tools")
# Files whose JSON writers another branch still converts (none left: export, report, demo and
# sitl came with "safeio"). Once a file here is clean the test says so, so this set only shrinks.
OTHER_BRANCHES: set[str] = set()


def strict_loads(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity (as JSON.parse, jq, serde do)."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def loose_json_calls(path: Path) -> list[int]:
    """Lines of json.dump/json.dumps calls that do not pass allow_nan=False."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr in ("dump", "dumps") and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "json"):
            continue
        strict = any(k.arg == "allow_nan" and isinstance(k.value, ast.Constant)
                     and k.value.value is False for k in node.keywords)
        if not strict:
            out.append(node.lineno)
    return out


def test_no_json_writer_can_write_nan_or_infinity():
    found, cleaned = {}, []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            if rel == "quadsto_sitl/jsonout.py":
                continue
            lines = loose_json_calls(path)
            if lines and rel not in OTHER_BRANCHES:
                found[rel] = lines
            if not lines and rel in OTHER_BRANCHES:
                cleaned.append(rel)
    assert not found, f"use quadsto_sitl.jsonout.dumps (or allow_nan=False): {found}"
    assert not cleaned, f"converted now: drop from OTHER_BRANCHES: {cleaned}"


def test_the_grep_sees_a_loose_call(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import json\nx = json.dumps({})\ny = json.dumps({}, allow_nan=False)\n"
                 "json.dump({}, open('f', 'w'), indent=1)\n")
    assert loose_json_calls(f) == [2, 4]


def test_dumps_is_strict_and_says_why():
    doc = {"a": math.inf, "b": [1.0, math.nan], "c": {"d": -math.inf}, "e": object()}
    text = dumps(doc, default=lambda o: "an object")
    got = strict_loads(text)
    assert got == {"a": None, "b": [1.0, None], "c": {"d": None}, "e": "an object",
                   "nonfinite": {"a": "inf", "b[1]": "nan", "c.d": "-inf"}}
    with pytest.raises(TypeError):
        dumps({"e": object()})
    with pytest.raises(ValueError):
        strict_loads(json.dumps(doc, default=str))
