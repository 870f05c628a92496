"""`quadsto-sitl offboard`: the STO + BSMC cascade flying a vehicle over MAVLink (PX4 offboard style).

A thin shell around OffboardCore: a raw UDP socket, pymavlink's parser (with a fast path for
the per-step telemetry, quadsto_sitl.mavwire.fastpath), a phase machine
(heartbeat -> parameters -> pre-arm setpoint stream -> arm -> trajectory -> hold/land -> exit)
and the outputs (DEBUG_FLOAT_ARRAY "sto" estimates, a CSV run log written as it goes, a JSON
summary). Every
setpoint answers one telemetry sample and carries its time (time_usec = time_boot_ms * 1000),
which is what the vehicle's lockstep waits for. No telemetry, no setpoints: a gap stops the
stream (the vehicle's failsafe acts) and the stream resumes with the telemetry.

A vehicle that restarts in flight (its time_boot_ms goes back by more than RESTART_BACK_MS on
RESTART_CONFIRM samples in a row) or is disarmed in flight by something else than the daemon
(a HEARTBEAT without SAFETY_ARMED, not in failsafe, after an armed one) no longer obeys: the
daemon logs it, then either re-arms it (parameters read again, pre-arm stream, ARM, a fresh
OffboardCore flying the trajectory from the new arming; `--on-vehicle-restart rearm`, the
default) or exits with status 3 (`exit`). The summary's metrics are the last segment's; the
telemetry counters are totals over every segment.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .actuation import ActuationScales
from .cascade import CONTROLLERS, DIFFERENTIATORS, ESTIMATORS, config_from_mapping
from .mavwire.address import parse_address, parse_endpoint
from .mavwire.dialect import mavlink
from .mavwire.fastpath import ID_ATTITUDE, ID_LPOS, decode_telemetry
from .mavwire.parser import new_parser, parse_datagram
from .mavwire.signing import SigningKeyError, parse_signing_key
from .observer import KINDS as OBSERVER_KINDS
from .offboard_core import END_MODES, OffboardCore
from .params import Airframe, ConfigError, from_mapping, load_airframe, load_toml
from .trajectories import KINDS as TRAJECTORY_KINDS, by_name as build_trajectory

EXIT_OK, EXIT_VEHICLE = 0, 3
SCALE_PARAMS = ("QS_THR_MAX_N", "QS_TRQ_R_MAX", "QS_TRQ_P_MAX", "QS_TRQ_Y_MAX")
PERIOD_PARAM = "QS_CTRL_MS"
CMD_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
LAND_LIMIT_S = 120.0  # simulated time allowed for --land-at-end to touch down
RESTART_BACK_MS = 1000  # time_boot_ms this far below the last accepted one: a new vehicle clock
RESTART_CONFIRM = 3     # ... on this many samples in a row (one stray packet is not a reboot)
REORDER_MS = 50        # a sample older than this is no reordering on the link: a new clock
ON_RESTART = ("rearm", "exit")
_TOTAL_KEYS = ("telemetry_received", "telemetry_accepted", "telemetry_rejected", "telemetry_lost",
               "resyncs", "duplicates")
LOG_FLUSH_ROWS = 1000   # the CSV log is flushed at least this often (and at exit)


class VehicleError(RuntimeError):
    """The vehicle did not answer as needed (no heartbeat, no parameters, arming refused)."""


@dataclass
class VehicleEvent:
    """The vehicle stopped obeying in flight: restarted (clock went back) or disarmed."""

    kind: str          # "restarted" or "disarmed"
    detail: str
    old_ms: int | None  # last time_boot_ms the flight used


def add_offboard_parser(subparsers) -> None:
    """Register `offboard` on the `quadsto-sitl` sub-command parser."""
    p = subparsers.add_parser("offboard", help="fly a vehicle over MAVLink with the STO + BSMC cascade")
    p.add_argument("--connect", default="udpin:0.0.0.0:14540",
                   help="udpin:HOST:PORT (listen, PX4 offboard style) or udpout:HOST:PORT")
    p.add_argument("--estimator", choices=ESTIMATORS, default=None, help="sto (default) or measured")
    p.add_argument("--controller", choices=tuple(CONTROLLERS), default=None, help="bsmc (default) or stc")
    p.add_argument("--observer", choices=tuple(OBSERVER_KINDS), default=None,
                   help="STO discretisation: implicit (default) or explicit (the paper's)")
    p.add_argument("--differentiator", choices=tuple(DIFFERENTIATORS), default=None,
                   help="attitude-command derivatives: filter (default) or std")
    p.add_argument("--trajectory", choices=tuple(TRAJECTORY_KINDS), default="helix")
    p.add_argument("--duration-s", type=float, default=15.0, help="trajectory length (s)")
    p.add_argument("--config", metavar="FILE", help="TOML with [airframe] and [cascade] tables")
    p.add_argument("--end", choices=END_MODES, default="hold", help="after the trajectory")
    p.add_argument("--land-at-end", dest="end", action="store_const", const="land")
    p.add_argument("--hold-s", type=float, default=0.0, help="hold time after the trajectory (s)")
    p.add_argument("--disarm-at-exit", action="store_true", help="disarm before exiting")
    p.add_argument("--control-rate-hz", type=float, default=None,
                   help="nominal control rate (default: from the vehicle's QS_CTRL_MS)")
    p.add_argument("--heartbeat-timeout-s", type=float, default=30.0)
    p.add_argument("--param-timeout-s", type=float, default=5.0)
    p.add_argument("--arm-timeout-s", type=float, default=5.0)
    p.add_argument("--telemetry-timeout-s", type=float, default=0.5,
                   help="wall time without telemetry counted as a gap")
    p.add_argument("--prearm-setpoints", type=int, default=20,
                   help="setpoints streamed before arming")
    p.add_argument("--target-system", type=int, default=0, help="vehicle sysid (0: first heard)")
    p.add_argument("--source-system", type=int, default=245)
    p.add_argument("--source-component", type=int, default=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
    p.add_argument("--signing-key", metavar="KEY",
                   help="MAVLink 2 signing: 64 hex digits or a passphrase (SHA-256)")
    p.add_argument("--estimates-rate-hz", type=float, default=50.0,
                   help="DEBUG_FLOAT_ARRAY 'sto' rate in simulated time (0: off)")
    p.add_argument("--estimates-to", metavar="HOST:PORT",
                   help="also send the estimates to this UDP address (e.g. a GCS)")
    p.add_argument("--on-vehicle-restart", choices=ON_RESTART, default="rearm",
                   help="vehicle restarted or disarmed in flight: re-arm and fly again (default) "
                        "or exit with status 3")
    p.add_argument("--max-vehicle-restarts", type=int, default=10,
                   help="with rearm: give up (status 3) after this many")
    p.add_argument("--log", metavar="FILE.csv", help="write the run log (every control step)")
    p.add_argument("--json", action="store_true", help="print one JSON object on exit")
    p.set_defaults(func=run_offboard)


def signing_key(text: str) -> bytes:
    """The daemon's --signing-key (see quadsto_sitl.mavwire.signing), as a configuration error if bad."""
    try:
        return parse_signing_key(text)
    except SigningKeyError as exc:
        raise ConfigError(str(exc)) from None


def load_config(args) -> tuple[Airframe, object]:
    """Airframe and CascadeConfig from --config plus the command-line choices."""
    data = load_toml(args.config) if args.config else {}
    unknown = sorted(set(data) - {"airframe", "cascade"})
    if unknown:
        raise ConfigError(f"{args.config}: unknown table(s) {', '.join(unknown)}; known: airframe, cascade")
    airframe = (from_mapping(Airframe, data["airframe"], f"{args.config} [airframe]")
                if "airframe" in data else load_airframe(None))
    cfg = config_from_mapping(data.get("cascade", {}), f"{args.config or 'defaults'} [cascade]",
                              controller=args.controller, estimator=args.estimator,
                              observer=args.observer, differentiator=args.differentiator)
    return airframe, cfg


@dataclass
class Stats:
    setpoints_sent: int = 0
    estimates_sent: int = 0
    bad_packets: int = 0
    foreign_messages: int = 0
    telemetry_gaps: int = 0
    samples_before_params: int = 0  # answered with idle setpoints while no core flew (before
    #                                  the parameters, or after the vehicle stopped obeying)
    vehicle_restarts: int = 0       # in flight: time_boot_ms started again
    vehicle_disarmed: int = 0       # in flight: disarmed by someone else, same clock
    statustext: list = field(default_factory=list)


class OffboardDaemon:
    """The phase machine around one OffboardCore and one UDP socket."""

    def __init__(self, args, airframe: Airframe, cfg) -> None:
        self.args = args
        self.airframe = airframe
        self.cfg = cfg
        self.stats = Stats()
        mode, host, port = parse_endpoint(args.connect)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            if mode == "udpin":
                self.sock.bind((host, port))
                self.peer = None
            else:
                self.sock.bind(("0.0.0.0", 0))
                self.peer = (socket.gethostbyname(host), port)
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"--connect {args.connect}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        h, p = self.sock.getsockname()[:2]
        log(f"listening on {h}:{p}")  # port 0 in --connect: the one the system chose
        # With a key the vehicle signs everything it sends: unsigned or forged frames (spoofed
        # telemetry, parameters, acks) are refused and counted in bad_packets.
        self.mav = new_parser(args.source_system, args.source_component,
                              signing_key(args.signing_key) if args.signing_key else None)
        self._fast = not args.signing_key  # signed frames need pymavlink's verification
        self.est_peer = None
        if args.estimates_to:
            self.est_peer = parse_address(args.estimates_to, what="--estimates-to")
        self.target = args.target_system
        self.armed = False
        self.vehicle_failsafe = False
        self.failsafe_seen = False
        self.failsafe_in_flight = False
        self.params: dict[str, float] = {}
        self.acks: dict[int, int] = {}
        self.core: OffboardCore | None = None
        self.stop_reason: str | None = None
        self._att: dict[int, tuple] = {}
        self._lpos: dict[int, tuple] = {}
        self._last_sample_wall = None
        self._last_hb_sent = 0.0
        self._est_every = 0
        self._log = None           # the CSV run log, open while rows are written
        self._log_rows = 0
        self._log_flushed = 0.0
        # Restart / disarm-in-flight detection (see the module docstring).
        self._in_flight = False    # armed by the daemon and flying, not disarmed by it
        self._armed_hb_seen = False  # an armed HEARTBEAT since the daemon armed
        self._back_count = 0
        self._last_idle_ms = 0
        self._back_ms: int | None = None  # a sample older than the last used one, in flight
        self.vehicle_event: VehicleEvent | None = None
        self._done_totals = dict.fromkeys(_TOTAL_KEYS, 0)
        self._done_rejected: dict[str, int] = {}
        self.segments: list[dict] = []

    # -- wire -------------------------------------------------------------------------------
    def send(self, msg, to=None) -> None:
        dest = to or self.peer
        if dest is None:
            return
        try:
            self.sock.sendto(msg.pack(self.mav), dest)
        except OSError:
            pass  # e.g. ECONNREFUSED from a previous send: UDP, try again next time

    def poll(self, timeout_s: float) -> None:
        """Receive and dispatch everything readable, waiting at most timeout_s for the first."""
        r, _, _ = select.select([self.sock], [], [], max(timeout_s, 0.0))
        if not r:
            return
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self._fast:
                frames = decode_telemetry(data)
                if frames is not None:
                    for mid, src, _comp, ms, v in frames:
                        self._telemetry(mid, src, ms, v, addr)
                    continue
            try:
                msgs, left = parse_datagram(self.mav, data)
            except Exception:  # noqa: BLE001 - a packet that does not parse is counted, not fatal
                self.stats.bad_packets += 1
                continue
            if left > 0:
                self.stats.bad_packets += 1  # a truncated frame
            for msg in msgs:
                self._dispatch(msg, addr)

    def _dispatch(self, m, addr) -> None:
        mid = m.get_msgId()  # not m.id: STATUSTEXT has a field named id
        if mid < 0:  # MAVLink_bad_data
            self.stats.bad_packets += 1
            return
        src = m._header.srcSystem
        if self.target == 0:
            if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT and m._header.srcComponent == 1 \
                    and m.type != mavlink.MAV_TYPE_GCS:
                self.target = src
            else:
                return
        if src != self.target:
            self.stats.foreign_messages += 1
            return
        if self.peer is None or self.peer != addr:
            self.peer = addr
        if mid == ID_ATTITUDE:
            self._pair_attitude(m.time_boot_ms, (m.roll, m.pitch, m.yaw, m.rollspeed,
                                                 m.pitchspeed, m.yawspeed))
        elif mid == ID_LPOS:
            self._pair_position(m.time_boot_ms, (m.x, m.y, m.z, m.vx, m.vy, m.vz))
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if m._header.srcComponent != 1:
                return
            self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            critical = m.system_status == mavlink.MAV_STATE_CRITICAL
            if self._in_flight:
                if self.armed:
                    self._armed_hb_seen = True
                elif self._armed_hb_seen and not critical and self.vehicle_event is None:
                    # Not its failsafe (CRITICAL, handled by the vehicle), not the daemon's doing.
                    self._vehicle_stopped_obeying("disarmed", "HEARTBEAT without SAFETY_ARMED")
            if critical and not self.vehicle_failsafe:
                log("vehicle reports failsafe (system_status CRITICAL): it ignores setpoints "
                    "until re-armed")
            self.vehicle_failsafe = critical
            self.failsafe_seen = self.failsafe_seen or critical
            # A failsafe while flying a vehicle this daemon armed: what followed was not obeyed.
            self.failsafe_in_flight = self.failsafe_in_flight or (
                critical and self._in_flight and self._armed_hb_seen)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_VALUE:
            if m.param_id in SCALE_PARAMS or m.param_id == PERIOD_PARAM:  # only what it asks for
                self.params[m.param_id] = float(m.param_value)
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
            if m.command == CMD_ARM:  # the only command it sends; a flood cannot grow the dict
                self.acks[m.command] = m.result
        elif mid == mavlink.MAVLINK_MSG_ID_STATUSTEXT:
            self.stats.statustext.append(m.text)
            if len(self.stats.statustext) > 200:
                del self.stats.statustext[:100]

    def _telemetry(self, mid: int, src: int, ms: int, v: tuple, addr) -> None:
        """A fast-path ATTITUDE / LOCAL_POSITION_NED (see mavwire.fastpath)."""
        if src != self.target or self.target == 0:
            if self.target != 0:
                self.stats.foreign_messages += 1
            return
        if self.peer != addr:
            self.peer = addr
        if mid == ID_ATTITUDE:
            self._pair_attitude(ms, v)
        else:
            self._pair_position(ms, v)

    def _pair_attitude(self, ms: int, v: tuple) -> None:
        lp = self._lpos.pop(ms, None)
        if lp is None:
            self._att = {ms: v}
        else:
            self._sample(ms, v, lp)

    def _pair_position(self, ms: int, v: tuple) -> None:
        at = self._att.pop(ms, None)
        if at is None:
            self._lpos = {ms: v}
        else:
            self._sample(ms, at, v)

    # -- per sample -------------------------------------------------------------------------
    def _sample(self, ms: int, att: tuple, lpos: tuple) -> None:
        now = time.monotonic()
        if self._last_sample_wall is not None and now - self._last_sample_wall > self.args.telemetry_timeout_s:
            self.stats.telemetry_gaps += 1
            log(f"telemetry back after {now - self._last_sample_wall:.2f} s: resynchronising")
        self._last_sample_wall = now
        core = self.core
        if core is not None and self._in_flight and self.vehicle_event is None:
            last = core.last_accepted_ms
            if last is not None and ms + REORDER_MS < last:
                self._back_ms = ms  # a clock going back at all: with a disarm, a reboot
            if last is not None and ms + RESTART_BACK_MS < last:
                self._back_count += 1
                if self._back_count >= RESTART_CONFIRM:
                    self._vehicle_stopped_obeying(
                        "restarted", f"time_boot_ms went back from {last} to {ms}")
            else:
                self._back_count = 0
        if core is None or self.vehicle_event is not None:
            # No core yet (parameters not read) or the vehicle stopped obeying: idle setpoints
            # keep its lockstep moving.
            self._send_controls(ms, (0.0,) * 8)
            self.stats.samples_before_params += 1
            self._last_idle_ms = ms
            return
        controls = core.process(ms, att, lpos)
        if controls is None:
            controls = core.controls  # sample skipped: the last setpoint is repeated
        self._send_controls(ms, controls)
        if core.flying and core.last_accepted_ms == ms:
            self._publish(ms, core)

    def _vehicle_stopped_obeying(self, kind: str, detail: str) -> None:
        core = self.core
        self.vehicle_event = VehicleEvent(kind, detail, core.last_accepted_ms if core else None)
        t = core.t_s if core is not None else float("nan")
        log(f"vehicle {kind} in flight ({detail}) at t = {t:.3f} s of the trajectory: "
            "it no longer obeys the setpoints")

    def _send_controls(self, ms: int, controls) -> None:
        msg = self.mav.set_actuator_control_target_encode(ms * 1000, 0, self.target, 1, controls)
        self.send(msg)
        self.stats.setpoints_sent += 1

    def _publish(self, ms: int, core: OffboardCore) -> None:
        if self.args.log:
            self._write_log_row(ms, core)
        if self._est_every <= 0:
            return
        if core.counters.accepted % self._est_every:
            return
        data = np.zeros(58, dtype=np.float32)  # beyond float32 (a diverged estimate): inf,
        with np.errstate(over="ignore"):        # which packs; a finite 1e39 crashed the daemon
            data[0:6] = core.velocity_estimate
            data[6:12] = core.position_estimate
            data[12:18] = core.reference
            data[18:24] = core.y
        msg = self.mav.debug_float_array_encode(ms * 1000, b"sto", 1, data.tolist())
        self.send(msg)
        if self.est_peer:
            self.send(msg, self.est_peer)
        self.stats.estimates_sent += 1

    # -- run log ----------------------------------------------------------------------------
    def _write_log_row(self, ms: int, core: OffboardCore) -> None:
        """One CSV row per control step, written (buffered) as it goes: nothing kept in memory."""
        f = self._log
        if f is None:
            if self._log_rows:  # closed at exit: a late sample is not appended
                return
            try:
                f = self._log = open(self.args.log, "w", buffering=1 << 16)
            except OSError as exc:
                log(f"--log {self.args.log}: {exc.strerror or exc}; run log disabled")
                self.args.log = None
                return
            f.write(LOG_HEADER + "\n")
        vals = (core.t_s, ms, *core.y, *core.velocity_estimate, *core.position_estimate,
                *core.reference, *core.controls[0:3])
        f.write(",".join(["%.9g" % v for v in vals]) + "\n")  # = np.savetxt(fmt="%.9g")
        self._log_rows += 1
        if self._log_rows % LOG_FLUSH_ROWS == 0:
            now = time.monotonic()
            if now - self._log_flushed >= 1.0:
                self._log_flushed = now
                f.flush()

    def _close_log(self) -> None:
        f, self._log = self._log, None
        if f is not None:
            try:
                f.close()
            except OSError as exc:
                log(f"--log {self.args.log}: {exc.strerror or exc}")

    # -- phases -----------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_hb_sent >= 1.0:
            self._last_hb_sent = now
            self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                mavlink.MAV_STATE_ACTIVE))

    def _wait(self, what: str, cond, timeout_s: float, every_s: float = 0.0, action=None) -> None:
        """Poll until cond() holds; run action() every every_s; VehicleError after timeout_s."""
        t_end = time.monotonic() + timeout_s
        next_action = 0.0
        while not cond():
            if self.stop_reason:
                raise KeyboardInterrupt(self.stop_reason)
            now = time.monotonic()
            if now > t_end:
                raise VehicleError(f"{what}: no answer within {timeout_s:g} s")
            if action is not None and now >= next_action:
                action()
                next_action = now + every_s
            self._heartbeat()
            self.poll(min(0.05, max(t_end - now, 0.0)))

    def read_parameters(self) -> tuple[ActuationScales, float | None]:
        names = SCALE_PARAMS + (PERIOD_PARAM,)

        def ask():
            for n in names:
                if n not in self.params:
                    self.send(self.mav.param_request_read_encode(self.target, 1, n.encode(), -1))

        self._wait("parameters " + ", ".join(names), lambda: all(n in self.params for n in SCALE_PARAMS),
                   self.args.param_timeout_s, 0.5, ask)
        # QS_CTRL_MS is optional: give it a short grace period.
        t_end = time.monotonic() + 0.3
        while PERIOD_PARAM not in self.params and time.monotonic() < t_end:
            self.poll(0.02)
        p = self.params
        try:
            scales = ActuationScales(p[SCALE_PARAMS[0]], tuple(p[n] for n in SCALE_PARAMS[1:]))
        except ConfigError as exc:
            raise VehicleError(f"vehicle parameters unusable: {exc}") from None
        period_ms = p.get(PERIOD_PARAM)
        return scales, (period_ms * 1e-3 if period_ms and period_ms > 0 else None)

    def command(self, cmd: int, p1: float, what: str, timeout_s: float) -> None:
        self.acks.pop(cmd, None)

        def ask():
            self.send(self.mav.command_long_encode(self.target, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0))

        self._wait(what, lambda: cmd in self.acks, timeout_s, 0.5, ask)
        if self.acks[cmd] != mavlink.MAV_RESULT_ACCEPTED:
            name = mavlink.enums["MAV_RESULT"][self.acks[cmd]].name if self.acks[cmd] in \
                mavlink.enums["MAV_RESULT"] else str(self.acks[cmd])
            raise VehicleError(f"{what}: refused by the vehicle ({name})")

    def run(self) -> dict:
        a = self.args
        log(f"waiting for a vehicle heartbeat on {a.connect}")
        self._wait("vehicle heartbeat", lambda: self.target != 0 and self.peer is not None,
                   a.heartbeat_timeout_s)
        log(f"vehicle sysid {self.target} at {self.peer[0]}:{self.peer[1]}")
        while True:
            core = self._segment()
            if self.vehicle_event is None:
                break
            self._vehicle_event_handled()
        self._in_flight = False  # what follows is the daemon's own doing
        if a.disarm_at_exit or (a.end == "land" and core.landed):
            reason, self.stop_reason = self.stop_reason, None
            try:
                self.command(CMD_ARM, 0.0, "disarm", 1.0 if reason else a.arm_timeout_s)
                log("disarmed")
            except (VehicleError, KeyboardInterrupt) as exc:
                log(f"disarm: {exc}")
            finally:
                self.stop_reason = self.stop_reason or reason
        return self.summary()

    def _segment(self) -> OffboardCore:
        """Parameters, a fresh core, the pre-arm stream, ARM, then fly until done or the vehicle
        stops obeying (self.vehicle_event set)."""
        a = self.args
        scales, vehicle_period = self.read_parameters()
        period = 1.0 / a.control_rate_hz if a.control_rate_hz else (vehicle_period or 0.001)
        log(f"scales: thrust {scales.max_thrust_n:g} N, torque {scales.max_torque_nm}; "
            f"control period {period * 1e3:g} ms")
        self.core = core = OffboardCore(self.airframe, build_trajectory(a.trajectory), self.cfg,
                                        scales, a.duration_s, period, a.end)
        if a.estimates_rate_hz > 0:
            self._est_every = max(1, int(round(1.0 / (a.estimates_rate_hz * period))))
        # Pre-arm stream (PX4 offboard needs it), with the velocity check for --estimator measured.
        self._wait("pre-arm telemetry", lambda: core.counters.received >= a.prearm_setpoints,
                   a.heartbeat_timeout_s)
        if core.measured and core.counters.accepted == 0:
            raise VehicleError("--estimator measured needs the telemetry velocities, but the vehicle "
                               "sends NaN (is it running with --sensors partial?); use --estimator sto "
                               "or start the vehicle with --sensors full")
        self.command(CMD_ARM, 1.0, "arm", a.arm_timeout_s)
        core.start()
        self._armed_hb_seen = False
        self._back_count = 0
        self._back_ms = None
        self._in_flight = True
        log("armed: flying the trajectory" if not self.segments else
            f"re-armed: flying the trajectory again (segment {len(self.segments) + 1})")
        self._fly(core)
        return core

    def _vehicle_event_handled(self) -> None:
        """Close the segment the vehicle stopped obeying; exit (VehicleError) or get ready to
        re-arm: parameters read again, no core until then (idle setpoints)."""
        a = self.args
        ev, core = self.vehicle_event, self.core
        self._in_flight = False
        if ev.kind == "disarmed":
            # Whether it rebooted shows in its clock: look at its next sample (bounded wait).
            self.core = None
            n0 = self.stats.samples_before_params
            t_end = time.monotonic() + 2.0 + a.telemetry_timeout_s
            while self.stats.samples_before_params == n0 and time.monotonic() < t_end \
                    and not self.stop_reason:
                self._heartbeat()
                self.poll(0.05)
            ms = self._last_idle_ms if self.stats.samples_before_params > n0 else None
            if ms is not None and ev.old_ms is not None and ms + REORDER_MS < ev.old_ms:
                self._back_ms = ms
            if self._back_ms is not None:
                ev.kind, ev.detail = "restarted", f"{ev.detail}; time_boot_ms went back from " \
                    f"{ev.old_ms} to {self._back_ms}"
        if ev.kind == "restarted":
            self.stats.vehicle_restarts += 1
        else:
            self.stats.vehicle_disarmed += 1
        m = core.metrics()
        self.segments.append({"ended_by": f"vehicle {ev.kind}", "detail": ev.detail,
                              "start_ms": m["start_ms"], "last_ms": ev.old_ms, "t_s": core.t_s,
                              "steps": m["steps"], "position_rms_m": m["position_rms_m"]})
        for k in _TOTAL_KEYS:
            self._done_totals[k] += m[k]
        for k, v in m["rejected"].items():
            self._done_rejected[k] = self._done_rejected.get(k, 0) + v
        self.core = None
        if a.on_vehicle_restart == "exit":
            raise VehicleError(f"vehicle restarted/disarmed in flight ({ev.kind}: {ev.detail})")
        n = self.stats.vehicle_restarts + self.stats.vehicle_disarmed
        if n > a.max_vehicle_restarts:
            raise VehicleError(f"vehicle restarted/disarmed in flight {n} times "
                               f"(--max-vehicle-restarts {a.max_vehicle_restarts})")
        log(f"vehicle {ev.kind} ({ev.detail}): reading its parameters again, then re-arming")
        self.params.clear()
        self.armed = False
        self.vehicle_event = None

    def _fly(self, core: OffboardCore) -> None:
        a = self.args
        end_s = a.duration_s + max(a.hold_s, 0.0)
        self._fly_wall = [time.perf_counter(), None, time.process_time(), None]
        try:
            self._fly_loop(core, end_s)
        finally:
            self._fly_wall[1] = time.perf_counter()
            self._fly_wall[3] = time.process_time()

    def _fly_loop(self, core: OffboardCore, end_s: float) -> None:
        a = self.args
        while not self.stop_reason and self.vehicle_event is None:
            if core.flying and core.t_s >= end_s and (a.end != "land" or core.landed):
                break
            if core.flying and core.t_s >= end_s + LAND_LIMIT_S:
                raise VehicleError(f"not landed {LAND_LIMIT_S:g} s after the trajectory")
            self.poll(a.telemetry_timeout_s)
            self._heartbeat()
            if self._last_sample_wall is not None and \
                    time.monotonic() - self._last_sample_wall > 10 * a.telemetry_timeout_s + 30:
                raise VehicleError("telemetry lost for good")

    def summary(self) -> dict:
        a = self.args
        m = self.core.metrics() if self.core else {}
        s = self.stats
        if m:
            for k in _TOTAL_KEYS:  # totals over every segment; the metrics are the last one's
                m[k] += self._done_totals[k]
            for k, v in self._done_rejected.items():
                m["rejected"][k] += v
        elif self.segments:
            m = {**self._done_totals, "rejected": dict(self._done_rejected)}
        if m:
            m["telemetry_received"] += s.samples_before_params
        doc = {**m, "setpoints_sent": s.setpoints_sent, "estimates_sent": s.estimates_sent,
               "bad_packets": s.bad_packets, "foreign_messages": s.foreign_messages,
               "telemetry_gaps": s.telemetry_gaps, "estimator": self.cfg.estimator,
               "controller": self.cfg.controller, "observer": self.cfg.observer,
               "trajectory": a.trajectory, "duration_s": a.duration_s,
               "stopped_by": self.stop_reason, "vehicle_failsafe_seen": self.failsafe_seen,
               "vehicle_failsafe_in_flight": self.failsafe_in_flight,
               "vehicle_restarts": s.vehicle_restarts, "vehicle_disarmed_in_flight": s.vehicle_disarmed,
               "segments": self.segments}
        fw = getattr(self, "_fly_wall", None)
        if fw and fw[1] is not None and self.core and self.core.t_s == self.core.t_s:
            wall = fw[1] - fw[0]
            doc["flight_wall_s"] = wall
            doc["flight_cpu_s"] = fw[3] - fw[2]
            doc["flight_sim_s"] = self.core.t_s
            doc["real_time_factor"] = self.core.t_s / wall if wall > 0 else None
        if a.log and self._log_rows:
            self._close_log()
            doc["log"] = str(Path(a.log))
            doc["log_rows"] = self._log_rows
        return doc

    def close(self) -> None:
        self._close_log()
        self.sock.close()


_N = ("phi", "theta", "psi", "x", "y", "z")
LOG_HEADER = ("t_s,time_boot_ms," + ",".join(f"y_{n}" for n in _N) + ","
              + ",".join(f"vhat_{n}" for n in _N) + "," + ",".join(f"zhat_{n}" for n in _N)
              + "," + ",".join(f"ref_{n}" for n in _N) + ",ctl_roll,ctl_pitch,ctl_yaw")


def log(text: str) -> None:
    print(f"offboard: {text}", file=sys.stderr, flush=True)


def warm_up(airframe: Airframe, cfg, trajectory: str) -> None:
    """Load/compile the kernels before talking to the vehicle (no first-step stall)."""
    core = OffboardCore(airframe, build_trajectory(trajectory), cfg,
                        ActuationScales.from_airframe(airframe), 1.0)
    core.start()
    core.process(0, (0.0,) * 6, (0.0,) * 6)
    core.process(1, (0.0,) * 6, (0.0,) * 6)


def run_offboard(args) -> int:
    """Entry point of `quadsto-sitl offboard`; returns the exit code."""
    if not (args.duration_s > 0 and math.isfinite(args.duration_s)):
        raise ConfigError("--duration-s must be a finite number > 0")
    if args.control_rate_hz is not None and not args.control_rate_hz > 0:
        raise ConfigError("--control-rate-hz must be > 0")
    if args.max_vehicle_restarts < 0:
        raise ConfigError("--max-vehicle-restarts must be >= 0")
    airframe, cfg = load_config(args)
    warm_up(airframe, cfg, args.trajectory)
    daemon = OffboardDaemon(args, airframe, cfg)

    def on_signal(signum, _frame):
        daemon.stop_reason = signal.Signals(signum).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = EXIT_OK
    try:
        try:
            doc = daemon.run()
        except KeyboardInterrupt:
            doc = daemon.summary()
        except VehicleError as exc:
            log(f"error: {exc}")
            doc = {**daemon.summary(), "error": str(exc)}
            code = EXIT_VEHICLE
        if code == EXIT_OK and daemon.failsafe_in_flight:
            # Never report success for a flight the vehicle stopped obeying.
            msg = "the vehicle entered failsafe in flight and ignored the setpoints after it"
            log(f"error: {msg}")
            doc = {**doc, "error": msg}
            code = EXIT_VEHICLE
        if args.json:
            print(json.dumps(doc), flush=True)
        else:
            _print_summary(doc)
    finally:
        daemon.close()
        for s, h in old.items():
            signal.signal(s, h)
    return code


def _print_summary(doc: dict) -> None:
    if doc.get("vehicle_restarts") or doc.get("vehicle_disarmed_in_flight"):
        print(f"vehicle restarted {doc['vehicle_restarts']} and disarmed "
              f"{doc['vehicle_disarmed_in_flight']} time(s) in flight; metrics of the last segment")
    if "position_rms_m" in doc:
        print(f"position RMS over [5 s, end]: {doc['position_rms_m'] * 100:.3f} cm")
        for k in ("ise", "iae", "rms"):
            print(f"{k.upper():4s} " + "  ".join(f"{n} {v:.6f}" for n, v in doc[k].items()))
    print(f"setpoints sent {doc['setpoints_sent']}, telemetry received {doc.get('telemetry_received', 0)}, "
          f"rejected {doc.get('telemetry_rejected', 0)}, lost {doc.get('telemetry_lost', 0)}")
    if doc.get("error"):
        print(f"error: {doc['error']}")
