"""Pacing of the control loop: lockstep (sim time waits for the controller) or real time.

Lockstep: the vehicle publishes step k and waits for the setpoint stamped k; until it arrives,
step k's telemetry is re-sent every ``resend_s`` of wall time (so a controller that starts late,
or lost a datagram, finds it). Real time: step k+1 is due at start + (k+1) T / speed_factor on
the monotonic clock; a vehicle more than ``max_lag_s`` behind drops the backlog instead of
bursting. Each real-time step's wall time is recorded for the jitter statistics.
"""

from __future__ import annotations

import time

import numpy as np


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
        self._walls = np.empty(max_samples)
        self.restart()

    def restart(self, now_s: float | None = None) -> None:
        """Step 0 is now (call when the loop really starts)."""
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
        """Step-period statistics (microseconds) over the recorded steps."""
        w = self._walls[:self._n]
        if w.shape[0] < 3:
            return {"steps": int(w.shape[0])}
        d = np.diff(w) * 1e6
        nominal = self.period_s * 1e6
        dev = np.abs(d - nominal)
        return {"steps": int(w.shape[0]), "nominal_us": nominal,
                "period_p50_us": float(np.percentile(d, 50)),
                "period_p99_us": float(np.percentile(d, 99)),
                "abs_dev_p50_us": float(np.percentile(dev, 50)),
                "abs_dev_p99_us": float(np.percentile(dev, 99)),
                "abs_dev_max_us": float(dev.max()), "overruns": self.overruns}
