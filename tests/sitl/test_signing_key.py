"""One signing-key parser for vehicle and daemon: hex, key file, explicit passphrase; no guesses."""

import hashlib
import subprocess
import sys

import pytest

from quadsto_sitl.mavwire.signing import SigningKeyError, parse_signing_key

KEY = bytes(range(32))


def test_hex_file_raw_file_and_passphrase(tmp_path):
    assert parse_signing_key(KEY.hex()) == KEY
    assert parse_signing_key(f"  {KEY.hex().upper()}\n") == KEY
    hexfile = tmp_path / "k.hex"
    hexfile.write_text(KEY.hex() + "\n")
    assert parse_signing_key(str(hexfile)) == KEY
    raw = tmp_path / "k.bin"
    raw.write_bytes(KEY)
    assert parse_signing_key(str(raw)) == KEY
    assert parse_signing_key("passphrase:correct horse") == hashlib.sha256(b"correct horse").digest()


@pytest.mark.parametrize("text", ["abc", "", "passphrase:", "/no/such/key/file", "zz" * 32, "00" * 31])
def test_bad_keys_are_errors_without_the_key(text):
    with pytest.raises(SigningKeyError) as info:
        parse_signing_key(text)
    if len(text) > 8:
        assert text not in str(info.value)


def test_bad_key_file_contents(tmp_path):
    f = tmp_path / "k"
    f.write_text("00" * 20)
    with pytest.raises(SigningKeyError, match="expected 32 bytes"):
        parse_signing_key(str(f))
    f.write_bytes(b"\xff" * 7)
    with pytest.raises(SigningKeyError, match="64 hex digits or 32 raw bytes"):
        parse_signing_key(str(f))


def test_vehicle_and_daemon_refuse_the_same_bad_key():
    for argv in (["-m", "vehicle", "--signing-key", "abc", "--no-zenoh", "--max-steps", "1"],
                 ["-m", "quadsto_sitl.cli", "offboard", "--signing-key", "abc", "--connect", "udpin:127.0.0.1:0"]):
        p = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (argv, p.stderr)
        assert "signing key must be 64 hex digits" in p.stderr
        assert "Traceback" not in p.stderr
