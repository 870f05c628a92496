"""numba's cache across processes, with kernel_cache's key: a kernel whose callee (in another
file) changed is recompiled in the next process, then loaded from the cache again; a change
to a file it does not reach keeps its cache (numba alone kept the stale callee)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

RUN = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from quadsto_sitl import kernel_cache
kernel_cache.ROOTS.append(sys.argv[1] + "/toy")
from toy.a import f
v = f(1.0)
print(json.dumps({"value": v, "hits": sum(f.stats.cache_hits.values()),
                  "misses": sum(f.stats.cache_misses.values())}))
"""


def _run(root: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", RUN, str(root)], capture_output=True, text=True,
                         timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_changed_callee_is_recompiled_and_then_cached(tmp_path):
    pkg = tmp_path / "toy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from numba import njit\nfrom .b import g\n\n"
                              "@njit(cache=True)\ndef f(x):\n    return g(x) * 2.0\n")
    (pkg / "b.py").write_text("from numba import njit\nK = 1.0\n\n"
                              "@njit(cache=True)\ndef g(x):\n    return x + K\n")
    (pkg / "c.py").write_text("X = 1\n")
    assert _run(tmp_path) == {"value": 4.0, "hits": 0, "misses": 1}
    assert _run(tmp_path) == {"value": 4.0, "hits": 1, "misses": 0}
    (pkg / "b.py").write_text((pkg / "b.py").read_text().replace("K = 1.0", "K = 100.0"))
    assert _run(tmp_path) == {"value": 202.0, "hits": 0, "misses": 1}
    assert _run(tmp_path) == {"value": 202.0, "hits": 1, "misses": 0}
    (pkg / "c.py").write_text("X = 2\n")  # not reached from a.py: the cache stays
    assert _run(tmp_path) == {"value": 202.0, "hits": 1, "misses": 0}
