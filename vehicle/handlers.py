"""What the vehicle does with each incoming MAVLink message (commands, parameters, setpoints).

A handler is ``fn(vehicle, link, msg) -> Result``: it may change the vehicle's state (core,
parameters, stream rates) and returns what to send: ``replies`` on the link the message came
in on, ``statustexts`` on every link, and ``advance`` = the lockstep step may be released. It
never sends or steps itself; the loop (vehicle.runner) does. Handlers are looked up by message
type in tables (dicts type -> handler) merged by ``Dispatcher``; to add messages, write a
module with its own table and pass it to the runner's Dispatcher (see vehicle.runner).

Every COMMAND_LONG/COMMAND_INT gets exactly one COMMAND_ACK (its fields checked first against
vehicle.field_ranges: out of range -> DENIED with a STATUSTEXT; a handler that raises ->
FAILED), looked up by command id in the vehicle's
merged command tables (``COMMANDS`` here, vehicle.commands.COMMANDS for flying):
GET_HOME_POSITION (410), GET_MESSAGE_INTERVAL (510), SET_MESSAGE_INTERVAL
(511), REQUEST_MESSAGE (512; 148 AUTOPILOT_VERSION, 242 HOME_POSITION and every streamable
message), REQUEST_AUTOPILOT_CAPABILITIES (520); anything else MAV_RESULT_UNSUPPORTED. MAVLink
FTP gets a NAK. PARAM_REQUEST_LIST is answered at most once per PARAM_LIST_INTERVAL_S per link
(counted ``param_list_throttled``): one request is a whole table of replies. A read or set of
an unknown parameter gets PX4's answer: STATUSTEXT "[pm] unknown param: NAME" (at most one a
second), no PARAM_VALUE. The MISSION_* messages: vehicle.mission_handlers.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from .config import VehicleConfig
from .core import VehicleCore
from .counters import Counters
from .field_ranges import check_command, rounded
from .link import Link
from .params_table import STREAM_PARAMS, ParamTable
from .streams import (ATTITUDE, AUTOPILOT_VERSION, HOME_POSITION, LOCAL_POSITION_NED, STREAMABLE,
                      StreamScheduler)
from .telemetry import command_ack, ftp_nak, mavlink, message_interval, param_value

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
MSGID_BY_STREAM_PARAM = STREAM_PARAMS
STREAM_PARAM_BY_MSGID = {v: k for k, v in STREAM_PARAMS.items()}
PARAM_LIST_INTERVAL_S = 0.5


@dataclass
class Result:
    """What one handled message asks the loop to do."""

    replies: list = field(default_factory=list)       # MAVLink messages for the input's link
    statustexts: list = field(default_factory=list)   # (severity, text), sent on every link
    advance: bool = False                             # lockstep: release the waiting step

    def reply(self, *msgs) -> Result:
        self.replies.extend(msgs)
        return self

    def say(self, events) -> Result:
        self.statustexts.extend(events)
        return self


NOTHING = Result  # a handler with nothing to send returns NOTHING()


class Vehicle(Protocol):
    """What a handler may use of the vehicle process (vehicle.runner.VehicleProcess)."""

    cfg: VehicleConfig
    core: VehicleCore
    params: ParamTable
    counters: Counters
    streams: dict[str, StreamScheduler]
    commands: dict[int, Any]   # command id -> CommandHandler (merged tables)
    onboard: Any               # vehicle.autopilot.Onboard: flight modes + autopilot
    mission: Any               # vehicle.mission_handlers.MissionService

    def announce(self, key: str, text: str) -> list: ...

    def now(self) -> float: ...

    def build(self, msgid: int) -> Any: ...


Handler = Callable[[Vehicle, Link, Any], Result]


def merge(*tables: Mapping) -> dict:
    """One dict from handler tables; a key claimed twice is an error."""
    out: dict = {}
    for t in tables:
        for key, fn in t.items():
            if key in out:
                raise ValueError(f"two handlers for {key}")
            out[key] = fn
    return out


class Dispatcher:
    """Message type -> handler, merged from tables; a type claimed twice is an error."""

    def __init__(self, *tables: Mapping[str, Handler]) -> None:
        self.table: dict[str, Handler] = merge(*tables)

    def __call__(self, vehicle: Vehicle, link: Link, msg) -> Result:
        t = msg.get_type()
        fn = self.table.get(t)
        if fn is None:
            vehicle.counters.count(f"ignored.{t}")
            return NOTHING()
        return fn(vehicle, link, msg)


# ---------------------------------------------------------------------- commands
CommandHandler = Callable[[Vehicle, Link, Any, tuple], Result]


def _command(v: Vehicle, link: Link, msg) -> Result:
    """COMMAND_LONG / COMMAND_INT -> exactly one COMMAND_ACK: UNSUPPORTED for an unknown id,
    DENIED (+ a STATUSTEXT naming the field, counted) for a field outside vehicle.field_ranges,
    FAILED (counted handler_error) if the handler raises; else the handler's own."""
    fn = v.commands.get(msg.command)
    p = (msg.param1, msg.param2, msg.param3, msg.param4)
    if fn is None:
        v.counters.note("command_unsupported", f"command {msg.command}")
        return Result([command_ack(msg.command, UNSUPPORTED, msg)])
    bad = check_command(msg, v.cfg.home)
    if bad is not None:  # said at most once a second per command and field
        v.counters.note("command_out_of_range", bad[1])
        return _ack(msg, DENIED).say(v.announce(f"range:{msg.command}:{bad[0]}", bad[1]))
    try:
        out = fn(v, link, msg, p)
    except Exception as exc:  # a handler's bug must not cost the sender its ACK
        v.counters.note("handler_error", f"command {msg.command}: {type(exc).__name__}: {exc}")
        return _ack(msg, FAILED).say(v.announce(f"failed:{msg.command}",
                                                f"Command {msg.command} failed"))
    return _one_ack(v, msg, out)


def _one_ack(v: Vehicle, msg, out: Result) -> Result:
    """`out` with exactly one COMMAND_ACK for `msg` (FAILED added if it had none)."""
    acks = [m for m in out.replies if m.get_type() == "COMMAND_ACK"]
    if len(acks) == 1:
        return out
    v.counters.note("command_ack_fixed", f"command {msg.command}: {len(acks)} ACKs")
    if not acks:
        out.replies.insert(0, command_ack(msg.command, FAILED, msg))
    else:
        extra = {id(m) for m in acks[1:]}
        out.replies = [m for m in out.replies if id(m) not in extra]
    return out


def _ack(msg, result: int) -> Result:
    return Result([command_ack(msg.command, result, msg)])


def _set_message_interval(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    return _ack(msg, _set_interval(v, link, p[0], p[1]))


def _get_message_interval(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    mid = rounded(p[0])
    if mid not in STREAMABLE:
        return _ack(msg, DENIED)
    return _ack(msg, ACCEPTED).reply(message_interval(mid, v.streams[link.name].interval_us(mid)))


def _request_message(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    mid = rounded(p[0])
    built = v.build(mid)
    if built is None:
        return _ack(msg, DENIED)
    return _ack(msg, ACCEPTED).reply(built)


def _reply_with(msgid: int) -> CommandHandler:
    def fn(v: Vehicle, link: Link, msg, p: tuple) -> Result:
        return _ack(msg, ACCEPTED).reply(v.build(msgid))
    return fn


COMMANDS: dict[int, CommandHandler] = {
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_GET_HOME_POSITION: _reply_with(HOME_POSITION),
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _reply_with(AUTOPILOT_VERSION),
}
"""Command id -> handler(vehicle, link, msg, (param1..param4)); each returns its COMMAND_ACK."""


def _set_interval(v: Vehicle, link: Link, msgid_f: float, interval_f: float) -> int:
    """(The fields are in range: vehicle.field_ranges, interval -1, 0 or 1 ms .. 1 h.)"""
    mid = rounded(msgid_f)
    if mid not in STREAMABLE or (link.name == "offboard" and mid in (ATTITUDE, LOCAL_POSITION_NED)):
        return DENIED  # on the offboard link those two are the per-step messages
    sched = v.streams[link.name]
    if interval_f < 0:
        rate = 0.0
    elif interval_f == 0:
        rate = sched.default_rates_hz.get(mid, 0.0)
    else:
        rate = 1e6 / interval_f
    sched.set_rate(mid, rate, v.now())
    name = STREAM_PARAM_BY_MSGID.get(mid)
    if link.name == "gcs" and name is not None:
        v.params.force(name, rate)
    return ACCEPTED


# ---------------------------------------------------------------------- parameters
def _param(v: Vehicle, index: int):
    t = v.params
    return param_value(t.specs[index].name, t.value_at(index), len(t), index)


def _param_list(v: Vehicle, link: Link, msg) -> Result:
    # One request costs len(params) replies and may come unsigned: answer at most one full list
    # per PARAM_LIST_INTERVAL_S per link, so a flood of requests cannot multiply into a flood
    # of replies (ground stations ask once, MAVProxy again after 2 s; single reads are free).
    now = v.now()
    if now - link.param_list_s < PARAM_LIST_INTERVAL_S:
        v.counters.note("param_list_throttled", f"{link.name}: list requested again within "
                        f"{PARAM_LIST_INTERVAL_S:g} s")
        return NOTHING()
    link.param_list_s = now
    return Result([_param(v, i) for i in range(len(v.params))])


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]


def _param_read(v: Vehicle, link: Link, msg) -> Result:
    t = v.params
    if 0 <= msg.param_index < len(t):
        return Result([_param(v, msg.param_index)])
    name = _param_name(msg.param_id)
    if msg.param_index < 0 and name in t:
        return Result([_param(v, t.index(name))])
    v.counters.note("param_unknown", f"read {name!r} / index {msg.param_index}")
    return _unknown_param(v, name)


def _unknown_param(v: Vehicle, name: str) -> Result:
    """PX4's answer to a read or set of a parameter it does not have: no PARAM_VALUE, a
    STATUSTEXT "[pm] unknown param: NAME" (here at most one a second: reads may come
    unsigned, and a flood must not become one)."""
    return NOTHING().say(v.announce("param_unknown", f"[pm] unknown param: {name[:16]}"))


def _param_set(v: Vehicle, link: Link, msg) -> Result:
    t = v.params
    name = _param_name(msg.param_id)
    if name not in t:
        v.counters.note("param_unknown", f"set {name!r}")
        return _unknown_param(v, name)
    out = Result()
    reason = t.set(name, float(msg.param_value))
    if reason is not None:
        v.counters.note("param_set_rejected", reason)
        out.say([("WARNING", f"Param refused: {reason}")])
    elif name in MSGID_BY_STREAM_PARAM:
        v.streams["gcs"].set_rate(MSGID_BY_STREAM_PARAM[name], t[name], v.now())
    return out.reply(_param(v, t.index(name)))


# ---------------------------------------------------------------------- the rest
def _ftp(v: Vehicle, link: Link, msg) -> Result:
    v.counters.count("ftp_nak")
    return Result([ftp_nak(msg)])


def _ping(v: Vehicle, link: Link, msg) -> Result:
    if msg.target_system != 0:
        return NOTHING()
    return Result([mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                msg.get_srcComponent())])


TABLE: dict[str, Handler] = {
    "COMMAND_LONG": _command,
    "COMMAND_INT": _command,
    "PARAM_REQUEST_LIST": _param_list,
    "PARAM_REQUEST_READ": _param_read,
    "PARAM_SET": _param_set,
    "FILE_TRANSFER_PROTOCOL": _ftp,
    "PING": _ping,
}
"""The base handlers: message type -> handler."""
