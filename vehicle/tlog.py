"""Telemetry log (.tlog): per message ``struct.pack('>Q', unix_time_usec) + msgbuf``.

Both directions go into one file, in the order the vehicle sent or received them; mavlogdump.py
and MAVExplorer read it.
"""

from __future__ import annotations

import struct
import time


class TlogWriter:
    def __init__(self, path: str) -> None:
        self._fh = open(path, "wb")

    def write(self, msgbuf: bytes, unix_time_s: float | None = None) -> None:
        t = time.time() if unix_time_s is None else unix_time_s
        self._fh.write(struct.pack(">Q", int(t * 1e6)) + bytes(msgbuf))

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()
