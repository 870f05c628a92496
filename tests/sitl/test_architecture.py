"""The import contracts of pyproject.toml ([tool.importlinter]) hold, and they bite.

Layers point one way: orchestration -> processes (vehicle | offboard daemon) -> MAVLink wire
code -> numerics, and the numerics import no socket, process, MAVLink, Zenoh or plotting
module. `lint-imports` checks the tree as it is; on a copy with one upward import added it
must fail, naming that import; every module of the three packages must sit in a layer.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

PACKAGES = ("quadsto_sitl", "vehicle", "gcs_tools")


def _root() -> Path:
    for p in Path(__file__).resolve().parents:
        if (p / "pyproject.toml").is_file() and (p / "quadsto_sitl").is_dir():
            return p
    raise RuntimeError("project root not found")


ROOT = _root()
LINT = ("import sys; from importlinter.cli import lint_imports_command; "
        "sys.exit(lint_imports_command())")


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    """lint-imports on the tree in `cwd` (it puts its working directory first on the path)."""
    return subprocess.run([sys.executable, "-c", LINT], cwd=cwd, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


def test_the_import_contracts_hold():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 kept, 0 broken" in r.stdout


@pytest.mark.parametrize("module, line, message", [
    ("quadsto_sitl/metrics.py", "from vehicle import runner",
     "quadsto_sitl.metrics is not allowed to import vehicle"),
    ("quadsto_sitl/mavwire/parser.py", "from quadsto_sitl.offboard import shell",
     "quadsto_sitl.mavwire is not allowed to import quadsto_sitl.offboard"),
    ("vehicle/link.py", "from quadsto_sitl.offboard import supervisor",
     "vehicle is not allowed to import quadsto_sitl.offboard"),
    ("quadsto_sitl/offboard/supervisor.py", "import gcs_tools.report",
     "quadsto_sitl.offboard is not allowed to import gcs_tools"),
    ("quadsto_sitl/cascade.py", "import socket",
     "quadsto_sitl.cascade is not allowed to import socket"),
], ids=["numerics->vehicle", "wire->daemon", "vehicle->daemon", "daemon->gcs", "numerics-io"])
def test_one_upward_import_breaks_the_contract(tmp_path, module, line, message):
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    with open(tmp_path / module, "a") as fh:
        fh.write(f"\n{line}  # an upward import\n")
    r = _lint(tmp_path)
    assert r.returncode != 0 and "BROKEN" in r.stdout
    assert message in r.stdout, r.stdout


def _layer_modules() -> list[str]:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in cfg["contracts"] if c["type"] == "layers")["layers"]
    names = []
    for layer in layers:
        names += [n.strip() for n in layer.replace("|", ":").split(":")]
    return names


def test_every_module_is_declared_in_a_layer():
    declared = _layer_modules()
    missing = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            name = ".".join(parts)
            if rel.name == "__init__" and not any(
                    isinstance(n, (ast.Import, ast.ImportFrom))
                    for n in ast.walk(ast.parse(path.read_text()))):
                continue  # a package whose __init__ imports nothing: nothing to place
            if not any(name == d or name.startswith(d + ".") for d in declared):
                missing.append(name)
    assert not missing, f"modules in no layer of pyproject.toml: {missing}"
