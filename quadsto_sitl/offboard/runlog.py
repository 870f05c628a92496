"""The daemon's --log CSV: one row per control step, written (buffered) as it goes.

Nothing is kept in memory: 10 minutes at 1 kHz would otherwise be ~200 MB of rows. The text is
what np.savetxt(fmt="%.9g", delimiter=",") writes. The path is checked when the log is made,
before the flight (quadsto_sitl.safe_output: an input, a folder or an existing file without
--force is refused, OutputError); it is opened with safe_output.open_stream at the first row,
so a killed daemon leaves the rows it wrote. A path that fails then is reported once and the
flight goes on without a log.
"""

from __future__ import annotations

import io
import sys
import time
from collections.abc import Iterable

from ..safe_output import OutputError, check_target, open_stream

_N = ("phi", "theta", "psi", "x", "y", "z")
LOG_HEADER = ("t_s,time_boot_ms," + ",".join(f"y_{n}" for n in _N) + ","
              + ",".join(f"vhat_{n}" for n in _N) + "," + ",".join(f"zhat_{n}" for n in _N)
              + "," + ",".join(f"ref_{n}" for n in _N) + ",ctl_roll,ctl_pitch,ctl_yaw")
LOG_FLUSH_ROWS = 1000   # flushed at least this often (when a second has passed) and at close
BUFFER_BYTES = 1 << 16


class RunLog:
    """Rows to `path`, opened at the first row; `rows` counts what was written."""

    def __init__(self, path: str, *, force: bool = False, inputs: Iterable[str] = ()) -> None:
        self.path = path
        self.force = force
        self.inputs = tuple(inputs)
        check_target(path, inputs=self.inputs, force=force, what="--log")
        self.rows = 0
        self.disabled = False
        self._f = None
        self._flushed_s = 0.0

    def write(self, values) -> None:
        f = self._f
        if f is None:
            if self.disabled or self.rows:  # unwritable, or closed at exit: nothing appended
                return
            try:
                raw = open_stream(self.path, inputs=self.inputs, force=self.force,
                                  what="--log", buffering=BUFFER_BYTES)
                f = self._f = io.TextIOWrapper(raw, encoding="ascii", newline="")
            except (OSError, OutputError) as exc:
                why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
                print(f"offboard: --log {self.path}: {why}; run log disabled",
                      file=sys.stderr, flush=True)
                self.disabled = True
                return
            f.write(LOG_HEADER + "\n")
        f.write(",".join(["%.9g" % v for v in values]) + "\n")
        self.rows += 1
        if self.rows % LOG_FLUSH_ROWS == 0:
            now = time.monotonic()
            if now - self._flushed_s >= 1.0:
                self._flushed_s = now
                f.flush()

    def close(self) -> None:
        f, self._f = self._f, None
        if f is not None:
            try:
                f.close()
            except OSError as exc:
                print(f"offboard: --log {self.path}: {exc.strerror or exc}", file=sys.stderr,
                      flush=True)
