"""What the vehicle does with each incoming MAVLink message (commands, parameters, setpoints).

Every COMMAND_LONG/COMMAND_INT gets a COMMAND_ACK: ARM_DISARM (400), GET_HOME_POSITION (410),
GET_MESSAGE_INTERVAL (510), SET_MESSAGE_INTERVAL (511), REQUEST_MESSAGE (512; 148
AUTOPILOT_VERSION, 242 HOME_POSITION and every streamable message), REQUEST_AUTOPILOT_
CAPABILITIES (520); anything else MAV_RESULT_UNSUPPORTED. MAVLink FTP gets a NAK.
PARAM_REQUEST_LIST is answered at most once per PARAM_LIST_INTERVAL_S per link (counted
``param_list_throttled``): one request is a whole table of replies.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .core import SetpointStatus
from .params_table import STREAM_PARAMS
from .streams import ATTITUDE, LOCAL_POSITION_NED, STREAMABLE
from .telemetry import command_ack, ftp_nak, mavlink, message_interval, param_value

if TYPE_CHECKING:
    from .link import Link
    from .runner import VehicleProcess

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSGID_BY_STREAM_PARAM = STREAM_PARAMS
STREAM_PARAM_BY_MSGID = {v: k for k, v in STREAM_PARAMS.items()}
PARAM_LIST_INTERVAL_S = 0.5


def handle(proc: VehicleProcess, link: Link, msg) -> None:
    t = msg.get_type()
    fn = _TABLE.get(t)
    if fn is None:
        proc.counters.count(f"ignored.{t}")
        return
    fn(proc, link, msg)


# ---------------------------------------------------------------------- setpoints
def _setpoint(proc: VehicleProcess, link: Link, msg) -> None:
    c = proc.counters
    if msg.group_mlx != 0:
        c.note("setpoint_wrong_group", f"group_mlx {msg.group_mlx} (only group 0)")
        return
    core = proc.core
    lockstep = proc.cfg.clock == "lockstep"
    if lockstep and msg.time_usec != core.time_us:
        c.note("setpoint_stale", f"time_usec {msg.time_usec} while waiting for {core.time_us}")
        return
    status, n_clamped = core.submit_setpoint(msg.controls, msg.time_usec)
    if status is SetpointStatus.NONFINITE:
        c.note("setpoint_nonfinite", f"rejected whole: {list(msg.controls)}")
    elif n_clamped:
        c.note("setpoint_clamped", f"{n_clamped} value(s) clamped", n=1)
    if status is SetpointStatus.IGNORED_DISARMED or status is SetpointStatus.IGNORED_FAILSAFE:
        c.count(f"setpoint_{status.value}")
    elif status is not SetpointStatus.NONFINITE:
        c.count("setpoint_accepted")
    if lockstep:
        proc.advance()  # the stamped reply releases step k (even a rejected one: command held)


# ---------------------------------------------------------------------- commands
def _command(proc: VehicleProcess, link: Link, msg) -> None:
    cmd = msg.command
    p = (msg.param1, msg.param2, msg.param3, msg.param4)
    if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        if not math.isfinite(p[0]):
            result = DENIED
        else:
            events = proc.core.arm() if p[0] >= 0.5 else proc.core.disarm("command")
            proc.statustext(events)
            result = ACCEPTED
        link.send(command_ack(cmd, result, msg))
    elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        link.send(command_ack(cmd, _set_interval(proc, link, p[0], p[1]), msg))
    elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
        mid = int(p[0]) if math.isfinite(p[0]) else -1
        if mid in STREAMABLE:
            link.send(command_ack(cmd, ACCEPTED, msg))
            link.send(message_interval(mid, proc.streams[link.name].interval_us(mid)))
        else:
            link.send(command_ack(cmd, DENIED, msg))
    elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
        mid = int(p[0]) if math.isfinite(p[0]) else -1
        built = proc.build(mid)
        link.send(command_ack(cmd, ACCEPTED if built is not None else DENIED, msg))
        if built is not None:
            link.send(built)
    elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
        link.send(command_ack(cmd, ACCEPTED, msg))
        link.send(proc.build(mavlink.MAVLINK_MSG_ID_HOME_POSITION))
    elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        link.send(command_ack(cmd, ACCEPTED, msg))
        link.send(proc.build(AUTOPILOT_VERSION))
    else:
        proc.counters.note("command_unsupported", f"command {cmd}")
        link.send(command_ack(cmd, UNSUPPORTED, msg))


def _set_interval(proc: VehicleProcess, link: Link, msgid_f: float, interval_f: float) -> int:
    if not (math.isfinite(msgid_f) and math.isfinite(interval_f)):
        return DENIED
    mid = int(msgid_f)
    if mid not in STREAMABLE or (link.name == "offboard" and mid in (ATTITUDE, LOCAL_POSITION_NED)):
        return DENIED  # on the offboard link those two are the per-step messages
    sched = proc.streams[link.name]
    if interval_f < 0:
        rate = 0.0
    elif interval_f == 0:
        rate = sched.default_rates_hz.get(mid, 0.0)
    else:
        rate = 1e6 / interval_f
    if rate > 1000.0:
        return DENIED
    sched.set_rate(mid, rate, proc.now())
    name = STREAM_PARAM_BY_MSGID.get(mid)
    if link.name == "gcs" and name is not None:
        proc.params.force(name, rate)
    return ACCEPTED


# ---------------------------------------------------------------------- parameters
def _send_param(proc: VehicleProcess, link: Link, index: int) -> None:
    t = proc.params
    link.send(param_value(t.specs[index].name, t.value_at(index), len(t), index))


def _param_list(proc: VehicleProcess, link: Link, msg) -> None:
    # One request costs len(params) replies and may come unsigned: answer at most one full list
    # per PARAM_LIST_INTERVAL_S per link, so a flood of requests cannot multiply into a flood
    # of replies (ground stations ask once, MAVProxy again after 2 s; single reads are free).
    now = proc.now()
    if now - link.param_list_s < PARAM_LIST_INTERVAL_S:
        proc.counters.note("param_list_throttled", f"{link.name}: list requested again within "
                           f"{PARAM_LIST_INTERVAL_S:g} s")
        return
    link.param_list_s = now
    for i in range(len(proc.params)):
        _send_param(proc, link, i)


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]


def _param_read(proc: VehicleProcess, link: Link, msg) -> None:
    t = proc.params
    if 0 <= msg.param_index < len(t):
        _send_param(proc, link, msg.param_index)
        return
    name = _param_name(msg.param_id)
    if msg.param_index < 0 and name in t:
        _send_param(proc, link, t.index(name))
    else:
        proc.counters.note("param_unknown", f"read {name!r} / index {msg.param_index}")


def _param_set(proc: VehicleProcess, link: Link, msg) -> None:
    t = proc.params
    name = _param_name(msg.param_id)
    if name not in t:
        proc.counters.note("param_unknown", f"set {name!r}")
        return
    reason = t.set(name, float(msg.param_value))
    if reason is not None:
        proc.counters.note("param_set_rejected", reason)
        proc.statustext([("WARNING", f"Param refused: {reason}")])
    elif name in MSGID_BY_STREAM_PARAM:
        proc.streams["gcs"].set_rate(MSGID_BY_STREAM_PARAM[name], t[name], proc.now())
    _send_param(proc, link, t.index(name))


# ---------------------------------------------------------------------- the rest
def _ftp(proc: VehicleProcess, link: Link, msg) -> None:
    proc.counters.count("ftp_nak")
    link.send(ftp_nak(msg))


def _ping(proc: VehicleProcess, link: Link, msg) -> None:
    if msg.target_system == 0:
        link.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                               msg.get_srcComponent()))


_TABLE = {
    "SET_ACTUATOR_CONTROL_TARGET": _setpoint,
    "COMMAND_LONG": _command,
    "COMMAND_INT": _command,
    "PARAM_REQUEST_LIST": _param_list,
    "PARAM_REQUEST_READ": _param_read,
    "PARAM_SET": _param_set,
    "FILE_TRANSFER_PROTOCOL": _ftp,
    "PING": _ping,
}
