"""Pacing of the control loop: lockstep (sim time waits for the controller) or real time.

Lockstep: the vehicle publishes step k and waits for the setpoint stamped k; until it arrives,
step k's telemetry is re-sent every ``resend_s`` of wall time (so a controller that starts late,
or lost a datagram, finds it). Real time: step k+1 is due at start + (k+1) T / speed_factor on
the monotonic clock; a vehicle more than ``max_lag_s`` behind drops the backlog instead of
bursting. Each real-time step's wall time is recorded for the jitter statistics.

Memory: the record and the scratch array its statistics are computed in are allocated and
touched once, here (2 x 8 B x ``max_samples``, 3.2 MB by default), and ``jitter_stats``
allocates nothing in proportion to the record. It is called every second when the vehicle
writes ``--stats-file``; it used to build four record-sized temporaries per call
(``np.diff``, ``abs``, two ``np.percentile`` copies), each a little larger than the last,
which made glibc's heap (whose mmap threshold adapts upwards to the largest freed block)
grow with the record: +0.5 MiB/min in a real-time soak (benchmarks/bench_soak.py).
"""

from __future__ import annotations

import sys
import time

import numpy as np


_PR_SET_TIMERSLACK = 29


def set_timer_slack_ns(ns: int) -> bool:
    """prctl(PR_SET_TIMERSLACK) for the calling thread; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0,
                                                       0) == 0
    except (OSError, AttributeError):
        return False


class LockstepClock:
    def __init__(self, resend_s: float = 0.25) -> None:
        self.resend_s = resend_s
        self.published_k = -1
        self.last_publish_s = -1e18

    def must_publish(self, k: int, now_s: float) -> bool:
        return k != self.published_k or now_s - self.last_publish_s >= self.resend_s

    def published(self, k: int, now_s: float) -> bool:
        """Record a publication; returns True if it was a re-send of the same step."""
        resend = k == self.published_k
        self.published_k = k
        self.last_publish_s = now_s
        return resend

    def next_deadline(self) -> float:
        return self.last_publish_s + self.resend_s


class RealtimeClock:
    def __init__(self, control_s: float, speed_factor: float = 1.0, max_lag_s: float = 0.1,
                 max_samples: int = 200_000) -> None:
        if not speed_factor > 0:
            raise ValueError("speed factor must be > 0")
        self.period_s = control_s / speed_factor
        self.max_lag_s = max_lag_s
        self.overruns = 0
        self._walls = np.zeros(max_samples)
        self._scratch = np.zeros(max(max_samples - 1, 1))  # step periods, then deviations
        self._walls.fill(0.0)  # touch every page now: resident from the start, not creeping
        self._scratch.fill(0.0)
        self.restart()

    def restart(self, now_s: float | None = None) -> None:
        """Step 0 is now (call when the loop really starts, on the loop's thread).

        Also sets this thread's timer slack to 1 ns (Linux): with the default 50 us the
        kernel may end the select that waits for a step's deadline up to 50 us late, which
        delays every step, and the step a disturbance acts in (benchmarks/bench_zenoh.py)."""
        set_timer_slack_ns(1)
        self.start_s = time.monotonic() if now_s is None else now_s
        self.next_s = self.start_s + self.period_s
        self._n = 0

    def due(self, now_s: float) -> bool:
        return now_s >= self.next_s

    def stepped(self, now_s: float) -> None:
        if self._n < self._walls.shape[0]:
            self._walls[self._n] = now_s
            self._n += 1
        self.next_s += self.period_s
        if now_s - self.next_s > self.max_lag_s:
            self.overruns += 1
            self.next_s = now_s + self.period_s

    def next_deadline(self) -> float:
        return self.next_s

    def jitter_stats(self) -> dict:
        """Step-period statistics (microseconds) over the recorded steps.

        The same numbers as ``np.percentile`` (linear) on ``np.diff`` of the record, computed
        in the preallocated scratch array (in-place partition), so a call costs no memory
        proportional to the record."""
        n = self._n
        if n < 3:
            return {"steps": int(n)}
        d = self._scratch[:n - 1]
        np.subtract(self._walls[1:n], self._walls[:n - 1], out=d)
        d *= 1e6
        nominal = self.period_s * 1e6
        p50, p99 = percentiles_in_place(d, (50.0, 99.0))
        d -= nominal  # element-wise: the order partition left does not matter
        np.abs(d, out=d)
        dev50, dev99 = percentiles_in_place(d, (50.0, 99.0))
        return {"steps": int(n), "nominal_us": nominal,
                "period_p50_us": p50, "period_p99_us": p99,
                "abs_dev_p50_us": dev50, "abs_dev_p99_us": dev99,
                "abs_dev_max_us": float(d.max()), "overruns": self.overruns}


def percentiles_in_place(a: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """``np.percentile(a, q)`` (linear interpolation) for each q, reordering ``a`` in place
    (``ndarray.partition``) instead of copying it.

    Parameters
    ----------
    a : np.ndarray
        1-d float array, non-empty; its order is changed.
    qs : tuple of float
        Percentiles in [0, 100].

    Returns
    -------
    list of float
        One value per q, as np.percentile computes it (including its lerp for t >= 0.5).
    """
    m = a.shape[0]
    pos = [q / 100.0 * (m - 1) for q in qs]
    lo = [int(np.floor(p)) for p in pos]
    a.partition(sorted({k for i in lo for k in (i, min(i + 1, m - 1))}))
    out = []
    for p, i in zip(pos, lo):
        x, y, t = a[i], a[min(i + 1, m - 1)], p - i
        diff = y - x
        out.append(float(y - diff * (1.0 - t) if t >= 0.5 else x + diff * t))
    return out
