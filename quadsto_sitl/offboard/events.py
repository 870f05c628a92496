"""What goes into the daemon's supervisor (events, decoded from MAVLink by the shell) and what
comes out (actions, encoded and sent or written by the shell). Immutable values, no I/O:
NamedTuples, which cost a fraction of a frozen dataclass to build (several per control step)."""

from __future__ import annotations

from typing import NamedTuple, Optional

Address = Optional[tuple]  # (host, port) of the datagram's sender


# -- events ---------------------------------------------------------------------------------
class Telemetry(NamedTuple):
    """One ATTITUDE (`attitude` True: roll pitch yaw and their rates) or LOCAL_POSITION_NED
    (x y z vx vy vz); the supervisor pairs the two of one time_boot_ms into a sample."""

    sysid: int
    attitude: bool
    time_boot_ms: int
    values: tuple
    addr: Address = None


class TelemetryPair(NamedTuple):
    """ATTITUDE and LOCAL_POSITION_NED of one time_boot_ms from one system in one datagram (the
    vehicle's step): handled exactly as the two Telemetry events in that order, in one call."""

    sysid: int
    time_boot_ms: int
    attitude: tuple
    position: tuple
    addr: Address = None


class Sample(NamedTuple):
    """One telemetry sample: ATTITUDE and LOCAL_POSITION_NED of one time_boot_ms."""

    time_boot_ms: int
    attitude: tuple
    position: tuple


class Heartbeat(NamedTuple):
    sysid: int
    compid: int
    mav_type: int
    base_mode: int
    system_status: int
    addr: Address = None


class Parameter(NamedTuple):
    sysid: int
    name: str
    value: float
    addr: Address = None


class Ack(NamedTuple):
    sysid: int
    command: int
    result: int
    addr: Address = None


class StatusText(NamedTuple):
    sysid: int
    text: str
    addr: Address = None


class OtherMessage(NamedTuple):
    """Any other message that parsed (it still tells who talks, and from where)."""

    sysid: int
    addr: Address = None


class BadPacket(NamedTuple):
    """A datagram or frame that did not parse, or failed the signature check."""


class Tick(NamedTuple):
    """Time passed (timeouts, retries, the daemon's own heartbeat)."""


class Stop(NamedTuple):
    """SIGINT / SIGTERM: finish cleanly."""

    reason: str


# -- actions --------------------------------------------------------------------------------
class Setpoint(NamedTuple):
    """SET_ACTUATOR_CONTROL_TARGET group 0 answering the sample of `time_boot_ms`."""

    time_boot_ms: int
    controls: tuple


class Estimates(NamedTuple):
    """DEBUG_FLOAT_ARRAY "sto" (58 float32-representable values)."""

    time_boot_ms: int
    data: list


class LogRow(NamedTuple):
    """One --log CSV row (see runlog.LOG_HEADER)."""

    values: tuple


class Command(NamedTuple):
    """COMMAND_LONG to the vehicle's autopilot."""

    command: int
    param1: float
    param2: float = 0.0
    param3: float = 0.0


class ParamRequest(NamedTuple):
    name: str


class SendHeartbeat(NamedTuple):
    """The daemon's own HEARTBEAT (an onboard controller)."""


class Note(NamedTuple):
    """A line for the operator (stderr)."""

    text: str
