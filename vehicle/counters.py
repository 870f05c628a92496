"""Counters of everything the vehicle rejects or notices, with rate-limited logging."""

from __future__ import annotations

import sys
import time
from collections import Counter
from typing import TextIO


class Counters:
    """Named event counters; ``note`` counts and logs at most once per ``interval_s`` per name.

    Suppressed log lines are summarised in the next line for that name.
    """

    def __init__(self, stream: TextIO | None = None, interval_s: float = 1.0,
                 clock=time.monotonic) -> None:
        self.counts: Counter[str] = Counter()
        self._stream = stream if stream is not None else sys.stderr
        self._interval_s = interval_s
        self._clock = clock
        self._last_log: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()

    def note(self, name: str, detail: str = "", n: int = 1) -> None:
        self.counts[name] += n
        now = self._clock()
        last = self._last_log.get(name)
        if last is not None and now - last < self._interval_s:
            self._suppressed[name] += n
            return
        self._last_log[name] = now
        extra = ""
        if name in self._suppressed:
            extra = f" (+{self._suppressed.pop(name)} more since last log)"
        detail = f": {detail}" if detail else ""
        try:
            print(f"quadsto-vehicle: {name} (total {self.counts[name]}){detail}{extra}",
                  file=self._stream, flush=True)
        except (OSError, ValueError):
            pass

    def count(self, name: str, n: int = 1) -> None:
        """Count without logging (routine events such as datagrams received)."""
        self.counts[name] += n

    def as_dict(self) -> dict[str, int]:
        return dict(sorted(self.counts.items()))
