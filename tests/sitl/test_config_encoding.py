"""Every configuration file a command reads goes through the one TOML reader
(quadsto_sitl.tomlfile.load_toml): a file that is not UTF-8 (or not TOML, or a folder) is a
one-line error naming the option and the file, exit 2, never a UnicodeDecodeError traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from quadsto_sitl.errors import ConfigError
from quadsto_sitl.tomlfile import MAX_CONFIG_BYTES, load_toml

# Latin-1 "é" (0xe9) in a comment and a value: valid TOML bytes, not UTF-8.
NOT_UTF8 = b'# r\xe9glage\nmass_kg = 1.4\nname = "caf\xe9"\n'

COMMANDS = [  # (module, argv before the file), the file named by {f}
    ("vehicle.cli", ["--config", "{f}"]),
    ("vehicle.cli", ["--airframe", "{f}"]),
    ("vehicle.cli", ["--disturbance-bounds", "{f}"]),
    ("quadsto_sitl.cli", ["sweep", "{f}"]),
    ("quadsto_sitl.cli", ["simulate", "--scenario", "{f}"]),
    ("quadsto_sitl.cli", ["offboard", "--config", "{f}"]),
    ("gcs_tools.cli", ["disturb", "schema", "--disturbance-bounds", "{f}"]),
]


def _run(module, argv, f, cwd):
    args = [a.replace("{f}", str(f)) for a in argv]
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("module, argv", COMMANDS, ids=[" ".join([m] + a) for m, a in COMMANDS])
def test_non_utf8_config_is_one_line_and_exit_2(module, argv, tmp_path):
    f = tmp_path / "bad.toml"
    f.write_bytes(NOT_UTF8)
    p = _run(module, argv, f, tmp_path)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and "UnicodeDecodeError" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert f"{f}: not UTF-8 text (byte 0xe9 at offset 3)" in lines[0], lines[0]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.toml"]  # nothing written


def test_the_reader_names_the_option_and_each_failure(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(NOT_UTF8)
    with pytest.raises(ConfigError, match=r"^--config .*bad.toml: not UTF-8 text \(byte 0xe9 at offset 3\)$"):
        load_toml(bad, "--config")
    with pytest.raises(ConfigError, match="is a folder, not a file"):
        load_toml(tmp_path)
    with pytest.raises(ConfigError, match="no such file"):
        load_toml(tmp_path / "missing.toml")
    (tmp_path / "syntax.toml").write_text("a = = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(tmp_path / "syntax.toml")
    (tmp_path / "deep.toml").write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(tmp_path / "deep.toml")
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:  # sparse: the reader stops after MAX_CONFIG_BYTES + 1
        fh.truncate(MAX_CONFIG_BYTES + 10)
    with pytest.raises(ConfigError, match="not a configuration file"):
        load_toml(big)
    good = tmp_path / "good.toml"
    good.write_text('mass_kg = 1.4\nname = "café"\n', encoding="utf-8")
    assert load_toml(good) == {"mass_kg": 1.4, "name": "café"}
