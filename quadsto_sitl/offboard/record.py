"""What the daemon keeps of a flight: its counters, the segments the vehicle cut short (a
restart or a disarm in flight) with their totals, and the JSON summary; the estimates payload.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TOTAL_KEYS = ("telemetry_received", "telemetry_accepted", "telemetry_rejected", "telemetry_lost",
              "resyncs", "duplicates")


@dataclass
class VehicleEvent:
    """The vehicle stopped obeying in flight: restarted (clock went back) or disarmed."""

    kind: str           # "restarted" or "disarmed"
    detail: str
    old_ms: int | None  # last time_boot_ms the flight used


@dataclass
class Stats:
    setpoints_sent: int = 0
    estimates_sent: int = 0
    bad_packets: int = 0
    foreign_messages: int = 0
    telemetry_gaps: int = 0
    samples_before_params: int = 0  # answered with idle setpoints while no core flew
    lane_steps: int = 0             # samples flown by the lockstep lane (offboard/lane.py)
    vehicle_restarts: int = 0
    vehicle_disarmed: int = 0
    statustext: list = field(default_factory=list)


class FlightRecord:
    """Counters and closed segments; the summary's metrics are the last segment's, the
    telemetry counters totals over every segment."""

    def __init__(self) -> None:
        self.stats = Stats()
        self.segments: list[dict] = []
        self._totals = dict.fromkeys(TOTAL_KEYS, 0)
        self._rejected: dict[str, int] = {}

    def close_segment(self, core, kind: str, detail: str, last_ms: int | None) -> None:
        """The vehicle `kind` ("restarted" / "disarmed") ended the segment `core` flew."""
        if kind == "restarted":
            self.stats.vehicle_restarts += 1
        else:
            self.stats.vehicle_disarmed += 1
        m = core.metrics()
        self.segments.append({"ended_by": f"vehicle {kind}", "detail": detail,
                              "start_ms": m["start_ms"], "last_ms": last_ms, "t_s": core.t_s,
                              "steps": m["steps"], "position_rms_m": m["position_rms_m"]})
        for k in TOTAL_KEYS:
            self._totals[k] += m[k]
        for k, v in m["rejected"].items():
            self._rejected[k] = self._rejected.get(k, 0) + v

    @property
    def events(self) -> int:
        """Restarts and disarms in flight so far."""
        return self.stats.vehicle_restarts + self.stats.vehicle_disarmed

    def summary(self, core, about: dict) -> dict:
        """The JSON summary: metrics of `core` (the flying one, or None), counters, `about`."""
        m = core.metrics() if core else {}
        s = self.stats
        if m:
            for k in TOTAL_KEYS:
                m[k] += self._totals[k]
            for k, v in self._rejected.items():
                m["rejected"][k] += v
        elif self.segments:
            m = {**self._totals, "rejected": dict(self._rejected)}
        if m:
            m["telemetry_received"] += s.samples_before_params
        doc = {**m, "setpoints_sent": s.setpoints_sent, "estimates_sent": s.estimates_sent,
               "bad_packets": s.bad_packets, "foreign_messages": s.foreign_messages,
               "telemetry_gaps": s.telemetry_gaps, "lane_steps": s.lane_steps}
        doc.update(about)
        doc.update(vehicle_restarts=s.vehicle_restarts, vehicle_disarmed_in_flight=s.vehicle_disarmed,
                   segments=self.segments)
        return doc


def estimates_payload(core) -> list:
    """DEBUG_FLOAT_ARRAY "sto" data: [0:6] velocity estimates, [6:12] position estimates,
    [12:18] references, [18:24] measurement, as float32 (beyond float32 range: inf, which packs;
    a finite 1e39 made the pack raise and killed the daemon)."""
    data = np.zeros(58, dtype=np.float32)
    with np.errstate(over="ignore"):
        data[0:6] = core.velocity_estimate
        data[6:12] = core.position_estimate
        data[12:18] = core.reference
        data[18:24] = core.y
    return data.tolist()
