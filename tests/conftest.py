"""Shared test configuration.

Layout: ``tests/unit/`` runs in-process only (numerics, socket-free decision classes, codecs);
``tests/sitl/`` starts real processes or opens sockets on loopback (vehicle, daemon, CLIs,
MAVProxy, MAVSDK, Zenoh sessions, Dask). The support modules beside this file
(``zenoh_support``, ``mavsdk_support``, ``sweep_support``) are importable from both, because
pytest puts this folder on ``sys.path`` when it loads this conftest; ``tests/unit`` is put there
and ``tests/sitl`` too, so a test can reuse another module's examples.

Every test under ``tests/sitl/`` is marked ``sitl``, so ``pytest -m "not sitl"`` is the quick
in-process run and ``pytest tests/sitl`` the process tests.
"""
from __future__ import annotations

import compileall
import subprocess
import sys
import time
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent
SITL_DIR = TESTS_DIR / "sitl"

# Some tests reuse another module's examples across the two folders (the disturbance
# documents, the supervisor's scripted vehicle), so both folders are importable from either.
for _folder in (TESTS_DIR / "unit", SITL_DIR):
    if str(_folder) not in sys.path:
        sys.path.insert(0, str(_folder))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if SITL_DIR in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.sitl)


def pytest_configure(config: pytest.Config) -> None:
    """Byte-compile the packages once (the tests start hundreds of Python processes, and
    PYTHONDONTWRITEBYTECODE, where it is set, would have each compile our sources again);
    under pytest-xdist also compile the kernels once before the workers start (warm_kernels)."""
    if hasattr(config, "workerinput"):
        return
    for package in ("quadsto_sitl", "vehicle", "gcs_tools"):
        if (TESTS_DIR.parent / package).is_dir():
            compileall.compile_dir(str(TESTS_DIR.parent / package), quiet=1)
    if not getattr(config.option, "numprocesses", None):
        return
    script = TESTS_DIR / "warm_kernels.py"
    procs = {part: subprocess.Popen([sys.executable, str(script), part]) for part in
             ("engine", "vehicle")}
    deadline = time.monotonic() + 600.0
    for part, proc in procs.items():
        try:
            code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        if code != 0:
            print(f"conftest: warming the kernels ({part}) exited {code}; the tests compile "
                  "them themselves", file=sys.stderr)
