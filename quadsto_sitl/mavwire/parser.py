"""The verifying MAVLink parser and the per-datagram parse every endpoint uses.

A UDP datagram holds whole frames: `parse_datagram` restarts the parser for each one, so
garbage or a truncated frame at the end of one datagram is never joined to the next.
"""

from __future__ import annotations

import hashlib
from collections import deque
from typing import Callable, Collection

from .dialect import mavlink
from .signing import setup_signing

__all__ = ["VerifyingMAVLink", "new_parser", "parse_datagram"]


class VerifyingMAVLink(mavlink.MAVLink):
    """pymavlink's parser, except that a packet failing the signature check does not move its
    stream's timestamp (pymavlink stores it before comparing signatures, so a forged packet
    with a future timestamp would lock the real sender out). Each failure is classified in
    ``signature_failures`` ("replayed": the signature is right, the timestamp old;
    "bad_signature": wrong key or tampered), in order, for the caller to count (a bounded
    deque: a user that never reads it keeps only the latest 64)."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.signature_failures: deque[str] = deque(maxlen=64)

    def check_signature(self, msgbuf, srcSystem, srcComponent):  # noqa: N803 (pymavlink's)
        key = (msgbuf[-13], srcSystem, srcComponent)
        stamps = self.signing.stream_timestamps
        before = stamps.get(key)
        ok = super().check_signature(msgbuf, srcSystem, srcComponent)
        if not ok:  # verify first, store the timestamp only for a genuine frame
            if before is None:
                stamps.pop(key, None)
            else:
                stamps[key] = before
            h = hashlib.sha256(self.signing.secret_key)
            h.update(msgbuf[:-6])
            genuine = h.digest()[:6] == bytes(msgbuf[-6:])
            self.signature_failures.append("replayed" if genuine else "bad_signature")
        return ok


def new_parser(sysid: int, compid: int, signing_key: bytes | None = None, link_id: int = 0,
               unsigned_ok: Collection[int] | Callable[[int], bool] = ()) -> VerifyingMAVLink:
    """A robust (never raising on garbage) verifying parser/packer for one endpoint, signing
    with `signing_key` if given (see `signing.setup_signing` for `unsigned_ok`)."""
    mav = VerifyingMAVLink(None, sysid, compid)
    mav.robust_parsing = True
    if signing_key is not None:
        setup_signing(mav, signing_key, link_id, unsigned_ok)
    return mav


def parse_datagram(mav: mavlink.MAVLink, data: bytes) -> tuple[list, int]:
    """The messages of one datagram (MAVLink_bad_data included) and the bytes left over (a
    truncated frame). Raises what parse_buffer raises (robust parsing should not)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
    if isinstance(mav, VerifyingMAVLink):
        mav.signature_failures.clear()
    msgs = mav.parse_buffer(data) or []
    return msgs, mav.buf_len()
