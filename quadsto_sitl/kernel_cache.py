"""numba's on-disk cache for our kernels, keyed on every file a kernel can reach (numerics).

numba keys a cached kernel on its own source file only, so a kernel calling one of another
file (``engine.run_loop`` -> ``controllers.bsmc_accel``) kept the old compiled callee, or an
old constant such as ``params.P_M``, after that file changed, until its own file changed. Here
the key of a kernel in file F is a hash of F and of every module of the package that F
imports, directly or through the modules it imports (read from their import lines: a superset
of what the kernel can reach). A kernel is recompiled when any of those files changes, and
only then; an installed package, whose files do not change, never recompiles. The cache stays
where numba puts it (``NUMBA_CACHE_DIR``, else ``__pycache__`` beside the source, else the
user-wide cache). Kernel modules import `njit` from here, so the locators are registered
before their first decorator runs; functions outside `ROOTS` are numba's as usual.
"""

from __future__ import annotations

import hashlib
import os
import re
from functools import lru_cache

from numba import njit  # noqa: F401  (re-exported: the decorator of every kernel module)
from numba.core import caching

ROOTS: list[str] = [os.path.dirname(os.path.abspath(__file__))]  # package directories covered

_IMPORT = re.compile(r"^[ \t]*from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)"
                     r"|^[ \t]*import[ \t]+([^\n]*)", re.M)


def _root_of(path: str) -> str | None:
    return next((r for r in ROOTS if path.startswith(r + os.sep)), None)


def _module_file(root: str, parts: list[str]) -> str | None:
    """The file of module `parts` (names below the package `root`), or None if not ours."""
    base = os.path.join(root, *parts)
    for cand in (base + ".py", os.path.join(base, "__init__.py")):
        if os.path.isfile(cand):
            return cand
    return None


@lru_cache(maxsize=None)
def _direct_imports(path: str) -> tuple[str, ...]:
    """Files of the package that `path` imports (module level or in functions)."""
    root = _root_of(path)
    if root is None:
        return ()
    with open(path, encoding="utf-8") as fh:
        text = fh.read().replace("\\\n", " ")  # join backslash-continued lines
    here = os.path.relpath(os.path.dirname(path), root)
    pkg = [] if here == os.curdir else here.split(os.sep)
    top = os.path.basename(root)
    found: set[str] = set()
    for dots, mod, names, plain in _IMPORT.findall(text):
        if plain:  # import a.b, c as d
            targets = [n.split()[0] for n in plain.split(",") if n.strip()]
            bases = [t.split(".")[1:] for t in targets if t.split(".")[0] == top]
            sub = []
        else:
            if dots:
                up = len(dots) - 1
                if up > len(pkg):
                    continue
                base = pkg[:len(pkg) - up] + ([p for p in mod.split(".") if p])
            elif mod.split(".")[0] == top:
                base = mod.split(".")[1:]
            else:
                continue
            bases = [base]
            sub = [base + [n.split()[0]] for n in names.strip("()").replace("\n", " ").split(",")
                   if n.split() and n.split()[0].isidentifier()]
        for parts in bases + sub:
            f = _module_file(root, parts)
            if f is not None and f != path:
                found.add(f)
    return tuple(sorted(found))


@lru_cache(maxsize=None)
def _file_digest(path: str) -> bytes:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).digest()


@lru_cache(maxsize=None)
def dependency_stamp(path: str) -> str:
    """Hash of `path` and of every package file it imports, transitively (once per process)."""
    root = _root_of(path)
    seen, todo = {path}, [path]
    while todo:
        for dep in _direct_imports(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    h = hashlib.sha256()
    for f in sorted(seen):
        h.update(os.path.relpath(f, root).encode() + b"\0" + _file_digest(f))
    return h.hexdigest()


class _DependencyStamped:
    """Mixin: numba's locator, with the source stamp of `dependency_stamp`, for our files."""

    def get_source_stamp(self):
        return dependency_stamp(os.path.abspath(self._py_file))

    @classmethod
    def from_function(cls, py_func, py_file):
        if _root_of(os.path.abspath(py_file)) is None:
            return None  # not ours: numba's own locators decide
        return super().from_function(py_func, py_file)


def _numba_locator(name: str):
    """numba's class `name` (older releases spell it with a leading underscore)."""
    return getattr(caching, name, None) or getattr(caching, "_" + name, None)


_IMPL = _numba_locator("CacheImpl")  # holds the list of locator classes numba tries in order
_LOCATORS = [type("Dependency" + n, (_DependencyStamped, b), {})
             for n in ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")
             if (b := _numba_locator(n)) is not None]
if _IMPL is not None and not any(issubclass(c, _DependencyStamped)
                                 for c in _IMPL._locator_classes):
    _IMPL._locator_classes[:0] = _LOCATORS  # tried first, in numba's own order
