"""Telemetry logs (.tlog): write them, read them back, and pull one vehicle's flight out of one.

A tlog is what MAVProxy and QGroundControl record: per MAVLink frame, an 8-byte big-endian
Unix time in microseconds followed by the frame exactly as it travelled (MAVLink 1 or 2,
signed or not). The reader frames each record itself (header length + payload length +
checksum + optional signature), checks the CRC through pymavlink's `ardupilotmega` dialect
(`common` plus what ArduPilot and MAVProxy add), and on
a bad record skips ahead byte by byte until the next record that checks, counting what it
skipped, so a truncated or corrupted log still yields every intact frame.

`load_flight` turns the frames of one system into arrays (NED/FRD as sent, simulated
`time_boot_ms` as the time base) for `gcs_tools.report`.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Iterator

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["TlogWriter", "TlogStats", "iter_tlog", "Flight", "load_flight", "TlogError",
           "add_statustext"]

_TS = struct.Struct(">Q")
_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01
_SIGNATURE_LEN = 13
# A plausible record time: 2001 .. 2100 (rejects misframed junk that happens to hold a magic).
_TS_MIN_US, _TS_MAX_US = 978_307_200 * 10**6, 4_102_444_800 * 10**6


class TlogError(ValueError):
    """The file is not a readable tlog (missing, empty or holding no MAVLink frame)."""


class TlogWriter:
    """Append MAVLink frames to a tlog, each prefixed by its receive time.

    Parameters
    ----------
    path : path
        File to create (truncated if it exists).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f: BinaryIO | None = open(self.path, "wb")
        self.frames = 0

    def write_frame(self, frame: bytes, t_unix_s: float | None = None) -> None:
        """Record one raw frame (as received or sent) at `t_unix_s` (default: now)."""
        if self._f is None:
            raise ValueError(f"tlog {self.path} is closed")
        t = time.time() if t_unix_s is None else t_unix_s
        self._f.write(_TS.pack(int(round(t * 1e6))) + bytes(frame))
        self.frames += 1

    def write_message(self, msg, t_unix_s: float | None = None) -> None:
        """Record a pymavlink message (packed already, e.g. received or after `pack`)."""
        self.write_frame(msg.get_msgbuf(), t_unix_s)

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        f, self._f = self._f, None
        if f is not None:
            f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class TlogStats:
    """What the reader saw: frames decoded, frames of unknown ids, bytes skipped."""

    frames: int = 0
    unknown: int = 0
    skipped_bytes: int = 0
    truncated_tail_bytes: int = 0


def _frame_len(buf: memoryview, i: int) -> int:
    """Length of the frame starting at buf[i] (its magic byte), 0 if no frame starts there."""
    n = len(buf)
    if i + 2 > n:
        return 0
    magic = buf[i]
    if magic == _V2:
        if i + 3 > n:
            return 0
        sig = _SIGNATURE_LEN if buf[i + 2] & _SIGNED else 0
        return 10 + buf[i + 1] + 2 + sig
    if magic == _V1:
        return 6 + buf[i + 1] + 2
    return 0


def _record_at(buf: memoryview, i: int) -> bool:
    """Whether a plausible record (time + frame header) starts at buf[i]."""
    return (i + 16 <= len(buf) and _TS_MIN_US <= _TS.unpack_from(buf, i)[0] <= _TS_MAX_US
            and _frame_len(buf, i + 8) > 0)


def iter_tlog(path: str | Path, stats: TlogStats | None = None) -> Iterator[tuple[float, object]]:
    """Yield (unix_time_s, message) for every intact frame of a tlog, in file order.

    Frames with an id outside the dialect are counted in `stats.unknown` and skipped;
    bytes that do not form a checked record are counted in `stats.skipped_bytes`.
    """
    st = stats if stats is not None else TlogStats()
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise TlogError(f"{path}: {exc.strerror or exc}") from None
    buf = memoryview(data)
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    i, n = 0, len(data)
    while i + 8 + 8 <= n:  # timestamp + the smallest frame (v1, empty payload)
        flen = _frame_len(buf, i + 8)
        ts_us = _TS.unpack_from(buf, i)[0]
        if flen == 0 or not (_TS_MIN_US <= ts_us <= _TS_MAX_US):
            i += 1
            st.skipped_bytes += 1
            continue
        if i + 8 + flen > n:
            st.truncated_tail_bytes = n - i
            return
        frame = bytearray(buf[i + 8:i + 8 + flen])
        try:
            msg = mav.decode(frame)
        except Exception:  # bad CRC or length: not a record boundary
            i += 1
            st.skipped_bytes += 1
            continue
        if isinstance(msg, mavlink2.MAVLink_unknown):
            # No CRC to check for an unknown id: accept it only if a record follows it.
            j = i + 8 + flen
            if j != n and not _record_at(buf, j):
                i += 1
                st.skipped_bytes += 1
                continue
            st.unknown += 1
            i = j
            continue
        i += 8 + flen
        st.frames += 1
        yield ts_us * 1e-6, msg
    if i < n:
        st.truncated_tail_bytes = n - i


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


def add_statustext(out: list, chunks: dict, t_s: float, m) -> None:
    """Append a STATUSTEXT. MAVLink 2 chunks (id != 0) are joined by chunk_seq up to the one
    shorter than 50 bytes; copies (the same text on the other link) are dropped."""
    text = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
    if m.id:
        parts, done = chunks.setdefault(m.id, ({}, set()))
        if m.chunk_seq in done:
            return  # the other link's copy of a text already complete
        if done:
            done.clear()  # the id came round again: a new text
        parts[m.chunk_seq] = text
        if len(text.encode()) >= 50:
            return
        text = "".join(parts[k] for k in sorted(parts))
        done.update(parts)
        parts.clear()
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
        sysid = _pick_sysid(path, TlogStats())
        if sysid is None:
            raise TlogError(f"{path}: no HEARTBEAT from a vehicle (component 1) in this tlog")
    st = TlogStats()
    att_t, att, pos_t, pos, act_t, act, cmd_t, cmd = [], [], [], [], [], [], [], []
    fl = Flight(sysid, *(np.empty(0),) * 8, stats=st)
    darr: dict[str, tuple[list, list]] = {}
    last_t = 0.0
    chunks: dict[int, tuple[dict, set]] = {}
    first_wall = last_wall = None
    for wall, m in iter_tlog(path, st):
        kind = m.get_type()
        if kind == "DEBUG_FLOAT_ARRAY":  # the controller's (any system): it has no target
            ts, vs = darr.setdefault(m.name, ([], []))
            ts.append(m.time_usec * 1e-6)
            vs.append(tuple(m.data))
            continue
        if kind == "SET_ACTUATOR_CONTROL_TARGET":  # the controller's, to this vehicle
            if m.group_mlx == 0 and m.target_system in (0, sysid):
                cmd_t.append(m.time_usec * 1e-6)
                cmd.append(tuple(m.controls[:4]))
            continue
        if m.get_srcSystem() != sysid:
            continue
        first_wall = wall if first_wall is None else first_wall
        last_wall = wall
        fl.counts[kind] = fl.counts.get(kind, 0) + 1
        if kind == "ATTITUDE":
            last_t = m.time_boot_ms * 1e-3
            att_t.append(last_t)
            att.append((m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed))
        elif kind == "LOCAL_POSITION_NED":
            last_t = m.time_boot_ms * 1e-3
            pos_t.append(last_t)
            pos.append((m.x, m.y, m.z, m.vx, m.vy, m.vz))
        elif kind == "ACTUATOR_CONTROL_TARGET" and m.group_mlx == 0:
            act_t.append(m.time_usec * 1e-6)
            act.append(tuple(m.controls[:4]))
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            fl.armed.append((last_t, armed, int(m.system_status)))
            fl.modes.append((last_t, _offboard_or_unknown(m)))
        elif kind == "STATUSTEXT":
            add_statustext(fl.statustext, chunks, last_t, m)
    fl.att_t_s, fl.att = np.array(att_t), np.array(att).reshape(-1, 6)
    fl.pos_t_s, fl.pos = np.array(pos_t), np.array(pos).reshape(-1, 6)
    fl.act_t_s, fl.act = np.array(act_t), np.array(act).reshape(-1, 4)
    fl.cmd_t_s, fl.cmd = np.array(cmd_t), np.array(cmd).reshape(-1, 4)
    fl.debug_arrays = {k: (np.array(t), np.array(v)) for k, (t, v) in darr.items()}
    fl.wall_span_s = (last_wall - first_wall) if first_wall is not None else 0.0
    return fl
