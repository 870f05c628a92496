"""kernel_cache: a kernel's cache key covers every package file it can reach, and every kernel
module of the package takes `njit` from there (so no kernel is keyed by numba's per-file
stamp, which kept stale callees)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from quadsto_sitl import kernel_cache

PKG = Path(kernel_cache.__file__).parent


def test_every_kernel_module_takes_njit_from_kernel_cache():
    kernels = []
    for path in sorted(PKG.rglob("*.py")):
        text = path.read_text()
        if "@njit" in text or "@jit" in text:
            kernels.append(path.name)
            assert "from numba import njit" not in text and "import numba" not in text, path
            assert "kernel_cache import njit" in text, path
    assert {"engine.py", "controllers.py", "rigidbody.py", "cascade.py"} <= set(kernels)


def test_engine_key_covers_its_callees_and_constants():
    seen, todo = set(), [str(PKG / "engine.py")]
    while todo:
        for dep in kernel_cache._direct_imports(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    names = {os.path.relpath(p, PKG) for p in seen}
    assert {"controllers.py", "observer.py", "compensation.py", "params.py", "model.py",
            "kernel_util.py", "kernel_cache.py"} <= names
    assert "cli.py" not in names and "paper.py" not in names  # orchestration: no kernel reaches it


@pytest.fixture
def toy(tmp_path, monkeypatch):
    pkg = tmp_path / "toy"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import g\nfrom . import other as o, \\\n    c\n")
    (pkg / "b.py").write_text("import toy.sub.d\nfrom .sub import (\n    e,\n)\nK = 1.0\n")
    (pkg / "c.py").write_text("X = 1\n")
    (pkg / "sub" / "d.py").write_text("from ..c import X\n")
    (pkg / "sub" / "e.py").write_text("Y = 2\n")
    (pkg / "other.py").write_text("Z = 3\n")
    monkeypatch.setattr(kernel_cache, "ROOTS", [str(pkg)])
    for fn in (kernel_cache._direct_imports, kernel_cache._file_digest,
               kernel_cache.dependency_stamp):
        fn.cache_clear()
    yield pkg
    for fn in (kernel_cache._direct_imports, kernel_cache._file_digest,
               kernel_cache.dependency_stamp):
        fn.cache_clear()


def _stamp(pkg: Path) -> str:
    for fn in (kernel_cache._direct_imports, kernel_cache._file_digest,
               kernel_cache.dependency_stamp):
        fn.cache_clear()
    return kernel_cache.dependency_stamp(str(pkg / "a.py"))


def test_stamp_follows_relative_absolute_parenthesised_and_submodule_imports(toy):
    deps = {os.path.relpath(p, toy) for p in kernel_cache._direct_imports(str(toy / "a.py"))}
    assert deps == {"b.py", "c.py", "other.py", "__init__.py"}  # c: after a backslash
    deps = {os.path.relpath(p, toy) for p in kernel_cache._direct_imports(str(toy / "b.py"))}
    assert deps == {"sub/d.py", "sub/__init__.py", "sub/e.py"}
    before = _stamp(toy)
    assert _stamp(toy) == before  # deterministic
    (toy / "sub" / "unused.py").write_text("Z = 4\n")  # nothing a.py reaches
    assert _stamp(toy) == before
    for f in ("b.py", "sub/d.py", "sub/e.py", "c.py", "other.py"):  # direct, transitive,
        # parenthesised, continued
        stamp = _stamp(toy)
        (toy / f).write_text((toy / f).read_text() + "# changed\n")
        assert _stamp(toy) != stamp, f


def test_files_outside_the_roots_keep_numbas_locators(toy, tmp_path):
    outside = tmp_path / "elsewhere.py"
    outside.write_text("def f():\n    return 1\n")
    ns: dict = {}
    exec(compile(outside.read_text(), str(outside), "exec"), ns)
    for cls in kernel_cache._LOCATORS:
        assert cls.from_function(ns["f"], str(outside)) is None
