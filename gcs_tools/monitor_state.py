"""What `quadsto-gcs monitor` knows about a vehicle, updated message by message (no I/O).

`MonitorState.feed(msg, now_s)` folds one received MAVLink message into the latest vehicle
state (mode, armed, status, attitude, position, applied setpoint, the offboard controller's
STO estimates, STATUSTEXT, disturbances) and into the link statistics (`LinkHealth`: rates
per message type over a sliding window, sequence-number loss per source, the longest silence).
`snapshot()` is the JSON-ready summary the renderer and `--json` use.
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from quadsto_sitl import frames
from quadsto_sitl.mavwire.statustext import StatusTextAssembler

from .tlog import add_statustext

__all__ = ["LinkHealth", "MonitorState", "enum_name"]

RATE_WINDOW_S = 2.0
MAX_EVENTS = 50
STO_NAME = "sto"  # offboard daemon: [0:6] v_hat, [6:12] z1_hat, [12:18] refs, [18:24] measured
_DIST_APPLIED = re.compile(r"Disturbance applied: (\d+) entries at t=([-\d.]+)s")
_DIST_CLEARED = re.compile(r"Disturbance cleared at t=([-\d.]+)s")


def enum_name(enum: str, value: int, prefix: str) -> str:
    """'ACTIVE' for enum_name('MAV_STATE', 4, 'MAV_STATE_'); the number if unknown."""
    e = mav.enums.get(enum, {}).get(value)
    return e.name[len(prefix):] if e is not None and e.name.startswith(prefix) else str(value)


@dataclass
class _Source:
    last_seq: int | None = None
    received: int = 0
    lost: int = 0
    repeated: int = 0


class LinkHealth:
    """Message rates, sequence loss and silences of everything heard on the link."""

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        self.window_s = window_s
        self.arrivals: dict[str, deque] = {}
        self.counts: dict[str, int] = {}
        self.sources: dict[tuple[int, int], _Source] = {}
        self.total = 0
        self.first_s: float | None = None
        self.last_s: float | None = None
        self.max_gap_s = 0.0

    def feed(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        self.total += 1
        self.counts[kind] = self.counts.get(kind, 0) + 1
        q = self.arrivals.setdefault(kind, deque())
        q.append(now_s)
        while q and q[0] < now_s - self.window_s:
            q.popleft()
        if self.last_s is not None:
            self.max_gap_s = max(self.max_gap_s, now_s - self.last_s)
        self.first_s = now_s if self.first_s is None else self.first_s
        self.last_s = now_s
        src = self.sources.setdefault((msg.get_srcSystem(), msg.get_srcComponent()), _Source())
        seq = msg.get_seq()
        if src.last_seq is not None:
            step = (seq - src.last_seq) % 256
            if step == 0:
                src.repeated += 1  # same sequence number again: a duplicate, not a loss
            else:
                src.lost += step - 1
        src.last_seq = seq
        src.received += 1

    def rate_hz(self, kind: str, now_s: float) -> float:
        q = self.arrivals.get(kind)
        if not q:
            return 0.0
        n = sum(1 for t in q if t >= now_s - self.window_s)
        span = min(self.window_s, now_s - self.first_s) if self.first_s is not None else 0.0
        return n / span if span > 0 else 0.0

    def loss_fraction(self) -> float:
        lost = sum(s.lost for s in self.sources.values())
        got = sum(s.received for s in self.sources.values())
        return lost / (lost + got) if lost + got else 0.0


@dataclass
class MonitorState:
    """Latest state of one vehicle (sysid None: the first autopilot heard) and the link."""

    sysid: int | None = None
    link: LinkHealth = field(default_factory=LinkHealth)
    heartbeat: dict | None = None
    attitude: tuple | None = None           # roll pitch yaw p q r (NED/FRD as sent)
    position: tuple | None = None           # x y z vx vy vz NED
    time_boot_s: float | None = None
    setpoint: tuple | None = None           # controls[0..3] group 0
    setpoint_time_s: float | None = None
    sto: tuple | None = None                # the controller's 24 values
    sto_time_s: float | None = None
    landed_state: str | None = None
    sensors_unhealthy: list = field(default_factory=list)
    events: deque = field(default_factory=lambda: deque(maxlen=MAX_EVENTS))
    disturbance: str = "none reported"
    zenoh_active: list | None = None         # entries from the Zenoh query, when used
    zenoh_sim_time_s: float | None = None
    vehicle_heard_s: float | None = None
    _texts: StatusTextAssembler = field(default_factory=StatusTextAssembler)
    _raw_events: list = field(default_factory=list)

    def feed(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        self.link.feed(msg, now_s)
        if kind == "DEBUG_FLOAT_ARRAY" and msg.name == STO_NAME:  # from the controller's sysid
            self.sto, self.sto_time_s = tuple(msg.data[:24]), msg.time_usec * 1e-6
            return
        if kind == "HEARTBEAT" and self.sysid is None and msg.get_srcComponent() == 1 \
                and msg.type not in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER):
            self.sysid = msg.get_srcSystem()
        if self.sysid is None or msg.get_srcSystem() != self.sysid:
            return
        self.vehicle_heard_s = now_s
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is not None:
            handler(msg, now_s)

    # -- per message -----------------------------------------------------------------------
    def _on_heartbeat(self, m, now_s) -> None:
        if m.get_srcComponent() != 1:
            return
        mode = (mavutil.interpret_px4_mode(m.base_mode, m.custom_mode)
                if m.autopilot == mav.MAV_AUTOPILOT_PX4 else f"custom {m.custom_mode}")
        self.heartbeat = {
            "armed": bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED), "mode": mode,
            "system_status": enum_name("MAV_STATE", m.system_status, "MAV_STATE_"),
            "type": enum_name("MAV_TYPE", m.type, "MAV_TYPE_"),
            "autopilot": enum_name("MAV_AUTOPILOT", m.autopilot, "MAV_AUTOPILOT_")}

    def _on_attitude(self, m, now_s) -> None:
        self.attitude = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
        self.time_boot_s = m.time_boot_ms * 1e-3

    def _on_local_position_ned(self, m, now_s) -> None:
        self.position = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        self.time_boot_s = m.time_boot_ms * 1e-3

    def _on_actuator_control_target(self, m, now_s) -> None:
        if m.group_mlx == 0:
            self.setpoint, self.setpoint_time_s = tuple(m.controls[:4]), m.time_usec * 1e-6

    def _on_extended_sys_state(self, m, now_s) -> None:
        self.landed_state = enum_name("MAV_LANDED_STATE", m.landed_state, "MAV_LANDED_STATE_")

    def _on_sys_status(self, m, now_s) -> None:
        bad = m.onboard_control_sensors_enabled & ~m.onboard_control_sensors_health
        self.sensors_unhealthy = [enum_name("MAV_SYS_STATUS_SENSOR", 1 << b, "MAV_SYS_STATUS_")
                                  for b in range(32) if bad & (1 << b)]

    def _on_statustext(self, m, now_s) -> None:
        raw = self._raw_events
        n = len(raw)
        add_statustext(raw, self._texts, self.time_boot_s, m)  # joins chunks, drops copies
        if len(raw) == n:
            return
        t, sev, text = raw[-1]
        del raw[:-8]
        self.events.append((t, enum_name("MAV_SEVERITY", sev, "MAV_SEVERITY_"), text))
        if (a := _DIST_APPLIED.search(text)) is not None:
            self.disturbance = f"{a.group(1)} entries since t={a.group(2)} s"
        elif (c := _DIST_CLEARED.search(text)) is not None:
            self.disturbance = f"none (cleared at t={c.group(1)} s)"

    def set_zenoh_reply(self, reply: dict | None) -> None:
        """Fold in the vehicle's Zenoh queryable reply (active set + simulated time)."""
        if reply is None:
            return
        self.zenoh_active = list((reply.get("active") or {}).get("disturbances", []))
        self.zenoh_sim_time_s = reply.get("sim_time_s")

    # -- derived ---------------------------------------------------------------------------
    def paper_state(self) -> tuple[list, list] | None:
        """(q, v) in the paper frame [phi theta psi x y z] and rates, from the telemetry."""
        if self.attitude is None or self.position is None:
            return None
        phi, theta, psi = frames.euler_paper_from_ned(*self.attitude[:3])
        rates = frames.euler_rates_from_body_rates(phi, theta,
                                                   *frames.body_flu_from_frd(self.attitude[3:]))
        pos = frames.vec_paper_from_ned(self.position[:3]).tolist()
        vel = frames.vec_paper_from_ned(self.position[3:]).tolist()
        return [phi, theta, psi, *pos], [*rates, *vel]

    def snapshot(self, now_s: float) -> dict:
        lk = self.link
        ps = self.paper_state()
        return {
            "sysid": self.sysid, "heartbeat": self.heartbeat, "landed_state": self.landed_state,
            "time_boot_s": self.time_boot_s, "attitude_ned": self.attitude,
            "position_ned": self.position, "paper_q": ps[0] if ps else None,
            "paper_v": ps[1] if ps else None, "setpoint": self.setpoint,
            "sto_vhat": list(self.sto[0:6]) if self.sto else None,
            "sto_ref": list(self.sto[12:18]) if self.sto else None,
            "sensors_unhealthy": self.sensors_unhealthy,
            "disturbance": self.disturbance, "zenoh_active": self.zenoh_active,
            "events": [list(e) for e in self.events],
            "link": {"messages": lk.total, "counts": dict(sorted(lk.counts.items())),
                     "rates_hz": {k: round(lk.rate_hz(k, now_s), 2) for k in sorted(lk.counts)},
                     "seq_lost": sum(s.lost for s in lk.sources.values()),
                     "loss_fraction": lk.loss_fraction(), "max_gap_s": lk.max_gap_s,
                     "silent_s": (now_s - self.vehicle_heard_s) if self.vehicle_heard_s
                     is not None else math.inf}}
