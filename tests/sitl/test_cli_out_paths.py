"""`simulate --out` and `paper --out`: a path that cannot be a folder, or that is an input, is
one line and exit 2 (safe_output.check_target), and nothing is written; an existing folder is
refused unless --force, then each file is replaced whole (safe_output)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from sweep_support import REPO, env

pytestmark = pytest.mark.slow


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300, env=env(), cwd=REPO)


def test_simulate_out_under_a_file_or_over_an_input_is_one_line(tmp_path):
    afile = tmp_path / "afile.txt"
    afile.write_text("mine")
    scen = tmp_path / "s.toml"
    scen.write_text('[scenario]\nname = "s"\n[sim]\nduration_s = 0.2\n')
    for target, msg in ((afile / "sub", f"{afile} is not a folder"),
                        (afile, "is a file, not a folder"),
                        (tmp_path, "refusing to write over the input")):
        p = _cli("simulate", "--scenario", scen, "--out", target)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and msg in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert afile.read_text() == "mine"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["afile.txt", "s.toml"]
    out = tmp_path / "run"
    p = _cli("simulate", "--scenario", scen, "--out", out)
    assert p.returncode == 0, p.stderr
    p = _cli("simulate", "--scenario", scen, "--out", out)  # an earlier run's: refused
    assert p.returncode == 2 and "exists (use --force" in p.stderr, p.stderr
    p = _cli("simulate", "--scenario", scen, "--out", out, "--force")  # each file replaced whole
    assert p.returncode == 0, p.stderr
    names = sorted(x.name for x in out.iterdir())
    assert "run.json" in names and "trajectories.npz" in names
    assert not [n for n in names if n.startswith(".")]  # no temporary left


def test_paper_out_under_a_file_is_one_line(tmp_path):
    afile = tmp_path / "afile.txt"
    afile.write_text("mine")
    p = _cli("paper", "--out", afile / "sub")
    assert p.returncode == 2 and f"{afile} is not a folder" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
