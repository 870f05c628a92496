"""The README's scripted-SITL example is a real file, shown verbatim, and it passes."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "test_helix_case3.py"


def test_readme_shows_the_example_verbatim():
    body = EXAMPLE.read_text().split('"""', 2)[2].strip()
    assert body in (ROOT / "README.md").read_text()


def test_example_passes_under_pytest(tmp_path):
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(EXAMPLE),
                        "--rootdir", str(tmp_path)], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "1 passed" in p.stdout
