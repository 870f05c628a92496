"""Vehicle tlog writer: cost per record with and without the size cap.

Prints the median cost of one record (8-byte time + a 60-byte frame) over 5 repeats of 200,000
records, for the plain file writer (Python's buffered file, the baseline, measured in the same
run) and RotatingTlogWriter without a cap and with a 1 MB cap (rotating every ~14,700 records).
Never asserted: speeds belong here, not in tests.
"""

from __future__ import annotations

import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from quadsto_sitl.mavwire.rotating_tlog import RotatingTlogWriter  # noqa: E402

_TS = struct.Struct(">Q")


class PlainWriter:
    """The baseline: what a tlog writer without a cap does (one buffered file write)."""

    def __init__(self, path) -> None:
        self._f = open(path, "wb")

    def write(self, frame: bytes, t: float) -> None:
        self._f.write(_TS.pack(int(round(t * 1e6))) + frame)

    def close(self) -> None:
        self._f.close()


def per_record_us(make, n: int = 200_000) -> float:
    frame = bytes(60)
    w = make()
    t0 = time.perf_counter()
    for k in range(n):
        w.write(frame, 1.7e9 + k * 1e-3)
    w.close()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    d = Path(tempfile.mkdtemp())
    runs = {"plain file (baseline)": lambda: PlainWriter(d / "a.tlog"),
            "RotatingTlogWriter, no cap": lambda: RotatingTlogWriter(d / "b.tlog", force=True),
            "RotatingTlogWriter, 1 MB cap, keep 2":
                lambda: RotatingTlogWriter(d / "c.tlog", max_bytes=1_000_000, keep=2,
                                           force=True)}
    res = {name: [] for name in runs}
    for _ in range(5):
        for name, make in runs.items():
            res[name].append(per_record_us(make))
    base = statistics.median(res["plain file (baseline)"])
    for name, xs in res.items():
        m = statistics.median(xs)
        print(f"{name:40s} {m:6.3f} us/record  ({m / base:.2f}x the baseline)")


if __name__ == "__main__":
    main()
