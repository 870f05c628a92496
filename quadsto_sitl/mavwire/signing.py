"""MAVLink 2 signing: the key parser, the signing epoch and the one signing setup.

A key is 32 bytes. On a command line it is given as 64 hex digits, as a file holding them
(or the 32 raw bytes), or as `passphrase:TEXT`, hashed with SHA-256 as MAVProxy's
`signing setup` does. Anything else is an error rather than a guess, so a mistyped file name
never becomes a silent passphrase. A key file keeps the key out of `ps`; the key itself is never
printed or logged.

`setup_signing` is the only place a parser is given a key: the vehicle's links (some messages
allowed unsigned), the daemon (nothing unsigned) and the test/tool peers.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Callable, Collection

from ..errors import ConfigError

KEY_BYTES = 32
PASSPHRASE_PREFIX = "passphrase:"
SIGNING_EPOCH_S = 1420070400  # MAVLink 2 signing timestamps count from 2015-01-01T00:00:00Z
TIMESTAMP_UNITS_PER_S = 100_000  # ... in units of 10 us


class SigningKeyError(ConfigError):
    """The signing key given cannot be used (a configuration error: one line, exit 2); the
    message never contains the key."""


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


def signing_timestamp(unix_time_s: float | None = None) -> int:
    """A MAVLink 2 signing timestamp (10 us units since SIGNING_EPOCH_S) for `unix_time_s`
    (default: now); a clock before the epoch gives 0."""
    t = time.time() if unix_time_s is None else unix_time_s
    return int((max(t, SIGNING_EPOCH_S) - SIGNING_EPOCH_S) * TIMESTAMP_UNITS_PER_S)


def setup_signing(mav, key: bytes, link_id: int = 0,
                  unsigned_ok: Collection[int] | Callable[[int], bool] = ()) -> None:
    """Sign everything `mav` sends with `key`, and accept unsigned input only for the message
    ids in `unsigned_ok` (a collection, or a predicate on the id); by default none."""
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"signing key must be {KEY_BYTES} bytes, got {len(key)}")
    allowed = unsigned_ok if callable(unsigned_ok) else frozenset(unsigned_ok).__contains__
    s = mav.signing
    s.secret_key = key
    s.sign_outgoing = True
    s.link_id = link_id
    s.timestamp = signing_timestamp()
    s.allow_unsigned_callback = lambda _mav, msgid: bool(allowed(msgid))
