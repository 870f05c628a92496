"""One vehicle's flight out of a telemetry log (.tlog).

The tlog format itself (writer, framing reader) is quadsto_sitl.mavwire.tlog. `load_flight` turns the frames of one system into arrays (NED/FRD as sent, simulated
`time_boot_ms` as the time base) for `gcs_tools.report`.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadsto_sitl.mavwire.statustext import StatusTextAssembler
from quadsto_sitl.mavwire.tlog import TlogError, TlogStats, iter_tlog

__all__ = ["Flight", "load_flight", "add_statustext"]

@dataclass
class Flight:
    """One system's telemetry from a tlog, as sent (NED world, FRD body, SI, rad).

    Times `*_t_s` are the vehicle's `time_boot_ms` / `time_usec` in seconds (simulated time in
    lockstep). Events without a time field (HEARTBEAT, STATUSTEXT) carry the latest boot time
    received before them. `debug_arrays` holds DEBUG_FLOAT_ARRAY by name from any system
    (the offboard controller's "sto" estimates come from the controller's own sysid).
    """

    sysid: int
    att_t_s: np.ndarray           # (n,)
    att: np.ndarray               # (n, 6) roll pitch yaw rollspeed pitchspeed yawspeed
    pos_t_s: np.ndarray           # (m,)
    pos: np.ndarray               # (m, 6) x y z vx vy vz (NED)
    act_t_s: np.ndarray           # (k,) ACTUATOR_CONTROL_TARGET time_usec
    act: np.ndarray               # (k, 4) controls[0..3] group 0
    cmd_t_s: np.ndarray           # (j,) SET_ACTUATOR_CONTROL_TARGET time_usec (a vehicle's own
    cmd: np.ndarray               # (j, 4)  tlog records what the controller sent it)
    armed: list = field(default_factory=list)           # [(boot_t_s, armed, system_status)]
    modes: list = field(default_factory=list)           # [(boot_t_s, offboard or no PX4 mode)]
    statustext: list = field(default_factory=list)      # [(boot_t_s, severity, text)]
    debug_arrays: dict = field(default_factory=dict)    # {name: (t_s array, (k, len) array)}
    wall_span_s: float = 0.0
    counts: dict = field(default_factory=dict)          # message type -> frames
    stats: TlogStats = field(default_factory=TlogStats)

    def arm_time_s(self) -> float | None:
        """Boot time of the first HEARTBEAT that reports armed (None if never armed)."""
        for t, armed, _ in self.armed:
            if armed:
                return t
        return None

    def first_setpoint_time_s(self) -> float | None:
        """Measurement time of the first controller setpoint with thrust: the controller's own
        (SET_ACTUATOR_CONTROL_TARGET, exact) if logged, else the first applied one the vehicle
        reported (ACTUATOR_CONTROL_TARGET, as late as that stream's period) outside failsafe
        (the failsafe's own landing thrust is no controller's)."""
        nz = np.flatnonzero(self.cmd[:, 3] > 0) if self.cmd.size else []
        if len(nz):
            return float(self.cmd_t_s[nz[0]])
        for k in (np.flatnonzero(self.act[:, 3] > 0) if self.act.size else []):
            if self._controlled_at(float(self.act_t_s[k])):
                return float(self.act_t_s[k])
        return None

    def _controlled_at(self, t_s: float) -> bool:
        """Whether applied thrust at boot time t_s is an offboard controller's: the vehicle
        outside failsafe (no "Failsafe: ..." STATUSTEXT, sent at the very step, without its
        "Failsafe cleared" / "landing complete" since; the latest HEARTBEAT not CRITICAL or
        EMERGENCY) and in OFFBOARD by the HEARTBEAT before or the one after t_s (1 Hz: the
        mode change may fall between; a vehicle without PX4 modes counts as OFFBOARD). The
        vehicle's own autopilot (AUTO.TAKEOFF, LAND, RTL...) is no controller."""
        in_failsafe = False
        for t, _, text in self.statustext:
            if t > t_s:
                break
            if text.startswith("Failsafe:"):
                in_failsafe = True
            elif text.startswith(("Failsafe cleared", "Failsafe landing complete")):
                in_failsafe = False
        status = None
        for t, _, st in self.armed:
            if t > t_s:
                break
            status = st
        before = after = None
        for t, offboard in self.modes:
            if t <= t_s:
                before = offboard
            else:
                after = offboard
                break
        mode_ok = not self.modes or bool(before) or bool(after)
        return not in_failsafe and mode_ok and status not in (mavlink2.MAV_STATE_CRITICAL,
                                                              mavlink2.MAV_STATE_EMERGENCY)


def _offboard_or_unknown(hb) -> bool:
    """A HEARTBEAT in PX4's OFFBOARD main mode (6), or one without PX4 custom modes."""
    if not hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or hb.custom_mode == 0:
        return True
    return (hb.custom_mode >> 16) & 0xFF == 6


def add_statustext(out: list, assembler: StatusTextAssembler, t_s: float, m) -> None:
    """Append a STATUSTEXT once whole (see mavwire.statustext: chunks joined, copies dropped);
    the same text seen among the last few entries (the other link's copy) is not repeated."""
    text = assembler.feed(m)
    if text is None:
        return
    entry = (t_s, int(m.severity), text)
    if entry not in out[-4:]:
        out.append(entry)


def _pick_sysid(path, stats) -> int | None:
    for _, m in iter_tlog(path, stats):
        if (m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                and m.type != mavlink2.MAV_TYPE_GCS):
            return m.get_srcSystem()
    return None


def load_flight(path: str | Path, sysid: int | None = None) -> Flight:
    """Collect the telemetry of vehicle `sysid` (default: the first autopilot heard)."""
    if sysid is None:
        seen = TlogStats()
        sysid = _pick_sysid(path, seen)
        if sysid is None and not seen.frames:
            raise TlogError(f"{path}: no MAVLink frame in this file ({seen.skipped_bytes} bytes "
                            f"skipped)")
        if sysid is None:
            raise TlogError(f"{path}: no HEARTBEAT from a vehicle (component 1) in this tlog")
    st = TlogStats()
    # flat float64 buffers, not lists of tuples: ~8 bytes a value, not ~40 (a long log's
    # samples are what a report holds; the file itself is streamed)
    att_t, att, pos_t, pos, act_t, act, cmd_t, cmd = (array("d") for _ in range(8))
    fl = Flight(sysid, *(np.empty(0),) * 8, stats=st)
    darr: dict[str, tuple[array, array, int]] = {}
    last_t = 0.0
    texts = StatusTextAssembler()
    first_wall = last_wall = None
    for wall, m in iter_tlog(path, st):
        kind = m.get_type()
        if kind == "DEBUG_FLOAT_ARRAY":  # the controller's (any system): it has no target
            ts, vs, _ = darr.setdefault(m.name, (array("d"), array("d"), len(m.data)))
            ts.append(m.time_usec * 1e-6)
            vs.extend(m.data)
            continue
        if kind == "SET_ACTUATOR_CONTROL_TARGET":  # the controller's, to this vehicle
            if m.group_mlx == 0 and m.target_system in (0, sysid):
                cmd_t.append(m.time_usec * 1e-6)
                cmd.extend(m.controls[:4])
            continue
        if m.get_srcSystem() != sysid:
            continue
        first_wall = wall if first_wall is None else first_wall
        last_wall = wall
        fl.counts[kind] = fl.counts.get(kind, 0) + 1
        if kind == "ATTITUDE":
            last_t = m.time_boot_ms * 1e-3
            att_t.append(last_t)
            att.extend((m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed))
        elif kind == "LOCAL_POSITION_NED":
            last_t = m.time_boot_ms * 1e-3
            pos_t.append(last_t)
            pos.extend((m.x, m.y, m.z, m.vx, m.vy, m.vz))
        elif kind == "ACTUATOR_CONTROL_TARGET" and m.group_mlx == 0:
            act_t.append(m.time_usec * 1e-6)
            act.extend(m.controls[:4])
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            fl.armed.append((last_t, armed, int(m.system_status)))
            fl.modes.append((last_t, _offboard_or_unknown(m)))
        elif kind == "STATUSTEXT":
            add_statustext(fl.statustext, texts, last_t, m)
    fl.att_t_s, fl.att = np.array(att_t), np.array(att).reshape(-1, 6)
    fl.pos_t_s, fl.pos = np.array(pos_t), np.array(pos).reshape(-1, 6)
    fl.act_t_s, fl.act = np.array(act_t), np.array(act).reshape(-1, 4)
    fl.cmd_t_s, fl.cmd = np.array(cmd_t), np.array(cmd).reshape(-1, 4)
    fl.debug_arrays = {k: (np.array(t), np.array(v).reshape(-1, w))
                       for k, (t, v, w) in darr.items()}
    fl.wall_span_s = (last_wall - first_wall) if first_wall is not None else 0.0
    return fl
