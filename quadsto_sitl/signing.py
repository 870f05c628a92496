"""MAVLink 2 signing keys: one parser for the vehicle, the daemon and the tools.

A key is 32 bytes. On a command line it is given as 64 hex digits, as a file holding them
(or the 32 raw bytes), or as `passphrase:TEXT`, hashed with SHA-256 as MAVProxy's
`signing setup` does. Anything else is an error rather than a guess, so a mistyped file name
never becomes a silent passphrase. A key file keeps the key out of `ps`; the key itself is never
printed or logged.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

KEY_BYTES = 32
PASSPHRASE_PREFIX = "passphrase:"


class SigningKeyError(ValueError):
    """The signing key given cannot be used; the message never contains the key."""


def parse_signing_key(text: str) -> bytes:
    """32-byte key from 64 hex digits, a key file, or `passphrase:TEXT`."""
    t = text.strip()
    if t.startswith(PASSPHRASE_PREFIX):
        phrase = t[len(PASSPHRASE_PREFIX):]
        if not phrase:
            raise SigningKeyError("signing key: the passphrase is empty")
        return hashlib.sha256(phrase.encode()).digest()
    if len(t) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass  # 64 characters but not hex: perhaps a file name
    path = Path(t)
    if t and path.is_file():
        raw = path.read_bytes()
        if len(raw) == KEY_BYTES:
            return raw
        try:
            key = bytes.fromhex(raw.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError):
            raise SigningKeyError(f"signing key file {t}: expected 64 hex digits or 32 raw bytes") from None
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"signing key file {t}: expected 32 bytes, got {len(key)}")
        return key
    raise SigningKeyError("signing key must be 64 hex digits, a file holding them (or 32 raw "
                          "bytes), or passphrase:TEXT")
