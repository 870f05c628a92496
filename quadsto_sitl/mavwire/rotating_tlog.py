"""A tlog writer with a size cap: rotation, and every byte that leaves the live file counted.

Records are the tlog's (8-byte big-endian Unix time in microseconds + the frame as it
travelled), so each file, rotated or not, is a whole tlog that mavlogdump and
`quadsto-gcs report` read. When a record would take the live file past `max_bytes`, the file
is closed and renamed PATH.1.tlog (PATH.1 -> PATH.2 ... up to `keep`; the oldest beyond `keep`
is deleted) and a new PATH starts: a record is never split. The files go through
quadsto_sitl.safe_output: an existing PATH (or, with a cap, an existing PATH.n.tlog of an
earlier run) is refused unless `force`, and rotation deletes only rotated files this writer
created (an earlier run's, allowed by `force`, are replaced only when a newer one takes their
name). Counted in `stats`:

    frames, bytes_written      everything on disk (live + rotated files)
    rotations, bytes_rotated   how often, and how many bytes moved into rotated files
    bytes_deleted              bytes of rotated files deleted beyond `keep`
    frames_dropped, bytes_dropped   records not written (the disk refused them; last_error says
                               why); the vehicle goes on

so bytes_written == (bytes in PATH and its rotated files) + bytes_deleted at any time.
"""

from __future__ import annotations

import errno
import os
import struct
import time
from collections.abc import Iterable
from pathlib import Path

from ..safe_output import OutputError, open_stream

__all__ = ["RotatingTlogWriter", "rotated_path", "tlog_time_us"]

_TS = struct.Struct(">Q")


def tlog_time_us(t_unix_s: float | None = None) -> int:
    """A record's time: `t_unix_s` (default: now) rounded to the nearest microsecond, the one
    timestamp rule (truncation would store 1.000001 s as 1.000000 s)."""
    return int(round((time.time() if t_unix_s is None else t_unix_s) * 1e6))


def rotated_path(path: Path, n: int) -> Path:
    """RUN.tlog, 2 -> RUN.2.tlog (RUN -> RUN.2)."""
    return path.with_name(f"{path.stem}.{n}{path.suffix}") if path.suffix else \
        path.with_name(f"{path.name}.{n}")


class RotatingTlogWriter:
    """Append frames to `path`; rotate at `max_bytes` (None: no cap), keeping `keep` files."""

    def __init__(self, path: str | Path, max_bytes: int | None = None, keep: int = 3,
                 buffer_bytes: int = 65536, *, force: bool = False,
                 inputs: Iterable[str | Path] = (), what: str = "--tlog") -> None:
        if max_bytes is not None and max_bytes < 64:
            raise ValueError(f"tlog cap must be >= 64 bytes, got {max_bytes}")
        if keep < 0:
            raise ValueError(f"tlog keep must be >= 0, got {keep}")
        self.path = Path(path)
        self.max_bytes = max_bytes
        self.keep = int(keep)
        self.buffer_bytes = int(buffer_bytes)
        self._what = what
        self._mine: set[Path] = set()  # rotated files this writer made: the only ones it deletes
        if max_bytes is not None and not force:
            for n in range(1, self.keep + 1):
                if os.path.lexists(old := rotated_path(self.path, n)):
                    raise OutputError(f"{what} {self.path}: {old} exists (an earlier run's "
                                      f"rotated log; use --force to let rotation replace it)")
        # our own buffer (unbuffered file): every byte accounted
        self._f = open_stream(self.path, inputs=inputs, force=force, what=what, buffering=0)
        self._buf = bytearray()
        self._lens: list[int] = []  # record lengths in the buffer, to count whole frames
        self._size = 0  # bytes of the live file, buffered ones included
        self.stats = {"frames": 0, "bytes_written": 0, "rotations": 0, "bytes_rotated": 0,
                      "bytes_deleted": 0, "frames_dropped": 0, "bytes_dropped": 0,
                      "last_error": None}

    def write_frame(self, frame: bytes, t_unix_s: float | None = None) -> None:
        """Record one raw frame at `t_unix_s` (default: now)."""
        if self._f is None:
            raise ValueError(f"tlog {self.path} is closed")
        n = 8 + len(frame)
        if self.max_bytes is not None and self._size and self._size + n > self.max_bytes:
            self._rotate()
        buf = self._buf
        buf += _TS.pack(tlog_time_us(t_unix_s))  # the one timestamp rule (mavwire.tlog)
        buf += frame
        self._lens.append(n)
        self._size += n
        if len(buf) >= self.buffer_bytes:
            self._drain()

    write = write_frame  # the vehicle link's name for it

    def _drain(self) -> None:
        """Write the buffer out; what the disk refuses is dropped and counted, never raised.

        A record cut by a full disk counts as dropped (its head stays on disk as a truncated
        tail, which the reader counts too)."""
        view, done = memoryview(self._buf), 0
        try:
            while done < len(view):
                n = self._f.write(view[done:])
                if not n:
                    raise OSError(28, "No space left on device")
                done += n
        except OSError as exc:  # a full disk must not stop the vehicle: count, go on
            self.stats["last_error"] = f"{self.path}: {exc.strerror or exc}"
        finally:
            view.release()
        whole, acc = 0, 0
        for n in self._lens:
            if acc + n > done:
                break
            acc += n
            whole += 1
        st = self.stats
        st["frames"] += whole
        st["bytes_written"] += done
        st["frames_dropped"] += len(self._lens) - whole
        st["bytes_dropped"] += len(self._buf) - done
        self._size -= len(self._buf) - done
        self._buf.clear()
        self._lens.clear()

    def _rotate(self) -> None:
        self._drain()
        self._f.close()
        st = self.stats
        try:
            if self.keep == 0:
                st["bytes_deleted"] += self._size
                os.unlink(self.path)  # the live file: this writer's (created, or --force)
            else:
                oldest = rotated_path(self.path, self.keep)
                if oldest in self._mine:  # never an earlier run's file
                    st["bytes_deleted"] += oldest.stat().st_size
                    oldest.unlink()
                    self._mine.discard(oldest)
                for n in range(self.keep - 1, 0, -1):
                    if (src := rotated_path(self.path, n)) in self._mine:
                        os.replace(src, dst := rotated_path(self.path, n + 1))
                        self._mine.discard(src)
                        self._mine.add(dst)
                os.replace(self.path, dst := rotated_path(self.path, 1))
                self._mine.add(dst)
        except OSError as exc:
            st["last_error"] = f"{self.path}: rotation failed ({exc.strerror or exc})"
        st["rotations"] += 1
        st["bytes_rotated"] += self._size
        try:  # a new live file (the old one was renamed away: anything there now is not ours)
            self._f = open_stream(self.path, what=self._what, buffering=0)
        except (OSError, OutputError) as exc:
            st["last_error"] = f"{self.path}: {exc}"
            self._f = _Refused(str(exc))  # later records are dropped and counted, not raised
        self._size = 0

    def files(self) -> list[Path]:
        """The live file then the rotated ones, newest first."""
        out = [self.path] if self.path.exists() else []
        return out + [p for n in range(1, self.keep + 1)
                      if (p := rotated_path(self.path, n)).exists()]

    def flush(self) -> None:
        if self._f is not None and self._buf:
            self._drain()

    def close(self) -> None:
        if self._f is None:
            return
        self._drain()
        f, self._f = self._f, None
        f.close()

    def __enter__(self) -> RotatingTlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Refused:
    """The live file when it could not be reopened after a rotation: every write fails, so
    _drain counts the records dropped (write_frame's path stays as it is)."""

    def __init__(self, why: str) -> None:
        self.why = why

    def write(self, data) -> int:
        raise OSError(errno.EEXIST, self.why)

    def close(self) -> None:
        pass
