"""Telemetry logs (.tlog): the writer (uncapped; the capped one is rotating_tlog) and the reader.

A tlog is what MAVProxy and QGroundControl record: per MAVLink frame, an 8-byte big-endian
Unix time in microseconds followed by the frame exactly as it travelled (MAVLink 1 or 2,
signed or not). The writer rounds the time to the nearest microsecond (a time given in whole
microseconds is stored exactly; truncation would store 1.000001 s as 1.000000 s). The reader
frames each record itself (header length + payload length + checksum + optional signature),
checks the CRC through pymavlink's `ardupilotmega` dialect (`common` plus what ArduPilot and
MAVProxy add), and on a bad record skips ahead byte by byte until the next record that checks,
counting what it skipped, so a truncated or corrupted log still yields every intact frame.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .rotating_tlog import RotatingTlogWriter, tlog_time_us

__all__ = ["TlogWriter", "TlogStats", "TlogError", "iter_tlog", "tlog_time_us"]

_TS = struct.Struct(">Q")
_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01
_SIGNATURE_LEN = 13
# A plausible record time: 2001 .. 2100 (rejects misframed junk that happens to hold a magic).
_TS_MIN_US, _TS_MAX_US = 978_307_200 * 10**6, 4_102_444_800 * 10**6


class TlogError(ValueError):
    """The file is not a readable tlog (missing, empty or holding no MAVLink frame)."""


class TlogWriter(RotatingTlogWriter):
    """The tlog writer without a size cap (mavwire.rotating_tlog is the one implementation),
    taking pymavlink messages too.

    Parameters
    ----------
    path : path
        File to create; an existing one is refused (safe_output.OutputError) unless `force`
        (then truncated).
    """

    def __init__(self, path: str | Path, *, force: bool = False, inputs=(),
                 what: str = "tlog") -> None:
        super().__init__(path, max_bytes=None, force=force, inputs=inputs, what=what)

    def write_message(self, msg, t_unix_s: float | None = None) -> None:
        """Record a pymavlink message (packed already, e.g. received or after `pack`)."""
        self.write_frame(msg.get_msgbuf(), t_unix_s)


@dataclass
class TlogStats:
    """What the reader saw: frames decoded, frames of unknown ids, bytes skipped."""

    frames: int = 0
    unknown: int = 0
    skipped_bytes: int = 0
    truncated_tail_bytes: int = 0


def _frame_len(buf: memoryview, i: int) -> int:
    """Length of the frame starting at buf[i] (its magic byte), 0 if no frame starts there."""
    n = len(buf)
    if i + 2 > n:
        return 0
    magic = buf[i]
    if magic == _V2:
        if i + 3 > n:
            return 0
        sig = _SIGNATURE_LEN if buf[i + 2] & _SIGNED else 0
        return 10 + buf[i + 1] + 2 + sig
    if magic == _V1:
        return 6 + buf[i + 1] + 2
    return 0


def _record_at(buf: memoryview, i: int) -> bool:
    """Whether a plausible record (time + frame header) starts at buf[i]."""
    return (i + 16 <= len(buf) and _TS_MIN_US <= _TS.unpack_from(buf, i)[0] <= _TS_MAX_US
            and _frame_len(buf, i + 8) > 0)


def _next_checked_record(buf: memoryview, i: int, mav) -> int | None:
    """First offset >= i where a record with a CRC-checked, complete frame starts, else None."""
    n = len(buf)
    for j in range(i, n - 15):
        if not _record_at(buf, j):
            continue
        flen = _frame_len(buf, j + 8)
        if j + 8 + flen > n:
            continue
        try:
            msg = mav.decode(bytearray(buf[j + 8:j + 8 + flen]))
        except Exception:
            continue
        if not isinstance(msg, mavlink2.MAVLink_unknown):
            return j
    return None


# The reader holds one chunk and the record straddling it: memory is independent of the
# file's size (an 8 GB log reads in a few MB), and bytes that cannot start a record (no
# magic byte where a record's frame would begin) are passed over with bytes.find, at disk
# speed (a sparse file of zeros costs its reading, not a Python loop per byte).
CHUNK_BYTES = 1 << 20
_MAX_RECORD = 8 + 10 + 255 + 2 + _SIGNATURE_LEN  # time + the longest MAVLink 2 frame
_LOOKAHEAD = _MAX_RECORD + 16  # a whole record and the head of the next (the unknown-id check)


def iter_tlog(path: str | Path, stats: TlogStats | None = None,
              chunk_bytes: int = CHUNK_BYTES) -> Iterator[tuple[float, object]]:
    """Yield (unix_time_s, message) for every intact frame of a tlog, in file order.

    Frames with an id outside the dialect are counted in `stats.unknown` and skipped;
    bytes that do not form a checked record are counted in `stats.skipped_bytes`. The file
    is read in chunks of `chunk_bytes` (never whole).
    """
    st = stats if stats is not None else TlogStats()
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise TlogError(f"{path}: {exc.strerror or exc}") from None
    with f:
        try:
            yield from _records(f, st, max(int(chunk_bytes), _LOOKAHEAD))
        except OSError as exc:  # e.g. a folder, or an I/O error mid-file
            raise TlogError(f"{path}: {exc.strerror or exc}") from None


def _records(f, st: TlogStats, chunk_bytes: int) -> Iterator[tuple[float, object]]:
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    buf, i, eof = b"", 0, False
    buf_mv = memoryview(buf)
    nxt = {_V2: -1, _V1: -1}  # next offset of each magic byte in buf (n: none), per chunk

    def next_candidate(p: int) -> int:
        """First offset >= p-8 whose frame would begin with a magic byte (the bytes before it
        cannot start a record); at most len(buf) - 15, where a scan of the file's end stops
        (what lies beyond is the end's to count, or the next chunk's)."""
        n = len(buf)
        for magic in (_V2, _V1):
            if nxt[magic] < p:
                k = buf.find(magic, p)
                nxt[magic] = n if k < 0 else k
        return min(nxt[_V2] - 8, nxt[_V1] - 8, n - 15)

    while True:
        n = len(buf)
        if not eof and n - i < _LOOKAHEAD:
            chunk = f.read(chunk_bytes)
            eof = not chunk
            buf = buf[i:] + chunk
            buf_mv.release()
            buf_mv = memoryview(buf)
            i = 0
            nxt[_V2] = nxt[_V1] = -1
            continue
        if i + 8 + 8 > n:  # (only at the end) timestamp + the smallest frame (v1, empty)
            break
        flen = _frame_len(buf_mv, i + 8)
        ts_us = _TS.unpack_from(buf_mv, i)[0]
        if flen == 0 or not (_TS_MIN_US <= ts_us <= _TS_MAX_US):
            j = next_candidate(i + 9)
            st.skipped_bytes += j - i
            i = j
            continue
        if i + 8 + flen > n:  # (only at the end: the look-ahead holds a whole record)
            # A frame running past the end is a cut tail, unless a checked record follows:
            # then its length byte was corrupted and the reader resynchronises there.
            j = _next_checked_record(buf_mv, i + 1, mav)
            if j is None:
                st.truncated_tail_bytes = n - i
                return
            st.skipped_bytes += j - i
            i = j
            continue
        frame = bytearray(buf_mv[i + 8:i + 8 + flen])
        try:
            msg = mav.decode(frame)
        except Exception:  # bad CRC or length: not a record boundary
            j = next_candidate(i + 9)
            st.skipped_bytes += j - i
            i = j
            continue
        if isinstance(msg, mavlink2.MAVLink_unknown):
            # No CRC to check for an unknown id: accept it only if a record follows it.
            j = i + 8 + flen
            if j != n and not _record_at(buf_mv, j):
                j = next_candidate(i + 9)
                st.skipped_bytes += j - i
                i = j
                continue
            st.unknown += 1
            i = j
            continue
        i += 8 + flen
        st.frames += 1
        yield ts_us * 1e-6, msg
    if i < n:
        st.truncated_tail_bytes = n - i
