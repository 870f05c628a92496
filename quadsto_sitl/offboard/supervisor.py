"""The daemon's decisions, free of sockets: MAVLink events in, actions out.

`OffboardSupervisor.handle(event, now_s)` takes one event (quadsto_sitl.offboard.events: a
telemetry message or sample, heartbeat, parameter, ack, STATUSTEXT, a tick of time, a stop
signal) and returns the actions it calls for (setpoint, estimates, log row, command, parameter
request, the daemon's heartbeat, a note for the operator). The process shell (shell.py) only
decodes datagrams into events and carries the actions out.

Phases (`Phase`): heartbeat -> parameters -> pre-arm setpoint stream -> arm -> trajectory ->
hold/land -> (disarm) -> done. A vehicle already armed when the daemon meets it (taken off by
a ground station) is taken over: after the ARM (a no-op) DO_SET_MODE OFFBOARD, and the
trajectory is flown relative to the position where it took over; when the daemon stops, the
vehicle's COM_OBL_RC_ACT (hold) takes it. Every setpoint answers one sample and carries its time
(time_usec = time_boot_ms * 1000), which is what the vehicle's lockstep waits for; no telemetry,
no setpoints (the vehicle's failsafe then acts), and the stream resumes with the telemetry.

A vehicle that restarts in flight (its time_boot_ms goes back by more than RESTART_BACK_MS on
RESTART_CONFIRM samples in a row) or is disarmed in flight by something else than the daemon
(a HEARTBEAT without SAFETY_ARMED, not in failsafe, after an armed one) no longer obeys. A
disarm is a reboot if the vehicle's next sample is more than REORDER_MS older than the last one
flown. The supervisor closes the segment (`segments`), then re-arms (parameters read again,
pre-arm stream, ARM, a fresh OffboardCore flying the trajectory from the new arming;
on_vehicle_restart "rearm") or ends with status 3 ("exit"). The summary's metrics are the last
segment's; the telemetry counters are totals over every segment.

(About 590 lines: one phase machine, each transition next to what triggers it, and the
flying phase's per-step fast decision (`step_datagram`); the counters, segments and summary
live in record.py, the events and actions in events.py, the compiled step in lane.py.)

Why one module, still: its phases (start, arm, fly, end, resync) share the supervisor's state;
issue 21 gives each per-step component its own state buffer and the lane its eligibility from
them, which is where this class splits; splitting first would move the same code twice.
"""

from __future__ import annotations

import enum
from dataclasses import replace

from ..actuation import ActuationScales, controls_from_wrench
from ..cascade import CascadeConfig
from ..mavwire.dialect import mavlink
from ..params import Airframe, ConfigError
from ..trajectories import by_name
from . import events as ev
from .config import DaemonConfig
from ..offboard_core import OffboardCore
from .lane import GENERAL, NON_FINITE, LockstepLane
from .record import FlightRecord, VehicleEvent, estimates_payload

EXIT_OK, EXIT_VEHICLE = 0, 3
SCALE_PARAMS = ("QS_THR_MAX_N", "QS_TRQ_R_MAX", "QS_TRQ_P_MAX", "QS_TRQ_Y_MAX")
PERIOD_PARAM = "QS_CTRL_MS"
PERIOD_GRACE_S = 0.3    # QS_CTRL_MS is optional: waited for this long after the scales,
GRACE_RETRY_S = 0.1     # ... asked again this often (a lost reply would mean a 1 ms period)
RETRY_S = 0.5           # parameter requests and commands are repeated this often
HEARTBEAT_S = 1.0       # the daemon's own HEARTBEAT period
CMD_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
CMD_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
PX4_OFFBOARD = (1.0, 6.0, 0.0)  # DO_SET_MODE: CUSTOM_MODE_ENABLED, PX4 main mode OFFBOARD
FORCE_DISARM = 21196.0  # PX4's magic param2: disarm even in the air
LAND_LIMIT_S = 120.0    # simulated time allowed for --end land to touch down
RESTART_BACK_MS = 1000  # time_boot_ms this far below the last accepted one: a new vehicle clock
RESTART_CONFIRM = 3     # ... on this many samples in a row (one stray packet is not a reboot)
REORDER_MS = 50         # a sample older than this is no reordering on the link: a new clock
DISARM_CHECK_S = 2.0    # after a disarm, wait this long (+ the telemetry timeout) for a sample
STATUSTEXT_KEPT = 200   # STATUSTEXT store bound (the oldest half dropped beyond)
IDLE = (0.0,) * 8


class Phase(enum.Enum):
    HEARTBEAT = "waiting for the vehicle's heartbeat"
    PARAMETERS = "reading the thrust and torque scales"
    PREARM = "streaming setpoints before arming"
    ARMING = "arming"
    OFFBOARD = "switching a vehicle already flying to OFFBOARD"
    TRAJECTORY = "flying the trajectory"
    END = "holding or landing after the trajectory"
    VEHICLE_STOPPED = "vehicle disarmed in flight: looking at its clock"
    DISARMING = "disarming before exit"
    DONE = "done"


FLYING = (Phase.TRAJECTORY, Phase.END)


class OffboardSupervisor:
    """The daemon's phase machine around one OffboardCore per flight segment (see module doc)."""

    def __init__(self, config: DaemonConfig, airframe: Airframe, cascade: CascadeConfig,
                 peer: tuple | None = None) -> None:
        self.cfg = config
        self.airframe = airframe
        self.cascade = cascade
        self.phase = Phase.HEARTBEAT
        self.target = config.target_system
        self.peer = peer           # where the vehicle is (udpout: given; udpin: first heard)
        self.record = FlightRecord()
        self.stats = self.record.stats
        self.params: dict[str, float] = {}
        self.acks: dict[int, int] = {}
        self.core: OffboardCore | None = None
        self.armed = self.vehicle_failsafe = self.failsafe_seen = False
        self.failsafe_in_flight = False
        self.takeover = False      # the vehicle was armed (flying) before this daemon came
        self.stop_reason: str | None = None
        self.error: str | None = None
        self._out: list = []
        self._deadline = self._next_ask = self._grace_end = None
        self._last_hb_s = -1e18
        self._last_sample_s: float | None = None
        self._att: dict[int, tuple] = {}
        self._lpos: dict[int, tuple] = {}
        self._est_every = 0
        self._in_flight = False     # armed by the daemon and flying, not disarmed by it
        self._armed_hb_seen = False
        self._back_count = 0
        self._back_ms: int | None = None
        self._last_idle_ms = 0
        self._event: VehicleEvent | None = None
        self._stopped_core: OffboardCore | None = None
        self._check_n0 = 0
        # The flying phase's plain step in one compiled call (lane.py; step_datagram)
        self.lane = LockstepLane(config.source_system, config.source_component)
        self._publishing = False

    # -- the interface ----------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def begin(self, now_s: float) -> list:
        """The first actions (call once, before any event)."""
        self._note(f"waiting for a vehicle heartbeat on {self.cfg.connect}")
        self._deadline = now_s + self.cfg.heartbeat_timeout_s
        return self._flush()

    def handle(self, event, now_s: float) -> list:
        """Process one event at monotonic time now_s; return the actions it calls for."""
        if self.phase is Phase.DONE:
            return []
        kind = type(event)
        if kind is ev.TelemetryPair:  # the per-step event first
            ms = event.time_boot_ms
            if ms in self._lpos:  # a lone position of this time waits: pair as two halves
                return self.handle(ev.Telemetry(event.sysid, True, ms, event.attitude, event.addr),
                                   now_s) + self.handle(ev.Telemetry(
                                       event.sysid, False, ms, event.position, event.addr), now_s)
            if not self._from_target(event.sysid, event.addr):
                self._from_target(event.sysid, event.addr)  # the second half counts too
                return self._flush()
            self._att = {}  # what the attitude half stored and the position half took
            self._sample(ms, event.attitude, event.position, now_s)
        elif kind is ev.Telemetry:
            if not self._telemetry(event, now_s):
                return self._flush()  # half a sample: nothing to decide yet
        elif kind is ev.Sample:
            self._sample(event.time_boot_ms, event.attitude, event.position, now_s)
        elif kind is ev.Heartbeat:
            self._heartbeat(event)
        elif kind is ev.Parameter:
            if self._from_target(event.sysid, event.addr) and \
                    (event.name in SCALE_PARAMS or event.name == PERIOD_PARAM):
                self.params[event.name] = float(event.value)  # only what it asks for
        elif kind is ev.Ack:
            if self._from_target(event.sysid, event.addr) and \
                    event.command in (CMD_ARM, CMD_SET_MODE):  # the only commands it sends
                self.acks[event.command] = event.result
        elif kind is ev.StatusText:
            if self._from_target(event.sysid, event.addr):
                self.stats.statustext.append(event.text)
                if len(self.stats.statustext) > STATUSTEXT_KEPT:
                    del self.stats.statustext[:STATUSTEXT_KEPT // 2]
        elif kind is ev.OtherMessage:
            self._from_target(event.sysid, event.addr)
        elif kind is ev.BadPacket:
            self.stats.bad_packets += 1
        elif kind is ev.Stop:
            self._stop(event.reason, now_s)
        self._advance(now_s)
        return self._flush()

    def step_datagram(self, n: int, addr, now_s: float, seq: int) -> bool:
        """The vehicle's step datagram, in `self.lane.rx[:n]`, handled in the lockstep lane if
        it is a plain flying step (lane.py): True when the setpoint frame answering it is in
        `self.lane.tx` (sequence `seq`), with any other actions in `pending()`. False: nothing
        changed, handle its events (the general path).

        The lane runs only while nothing else could be decided at this sample: flying the
        trajectory with no vehicle event, the sender the known peer, no half sample waiting,
        no telemetry gap and the daemon's heartbeat not due (the timers `_advance` runs)."""
        if self.phase is not Phase.TRAJECTORY or self._event is not None or addr != self.peer \
                or self._att or self._lpos:
            return False
        last_s = self._last_sample_s
        if last_s is None or now_s - last_s > self.cfg.telemetry_timeout_s \
                or now_s - self._last_hb_s >= HEARTBEAT_S:
            return False
        lane, core = self.lane, self.core
        if lane.core is not core and not lane.load(core, self.target):
            return False
        ms = lane.step(n, seq)
        if ms == GENERAL:
            return False
        self._last_sample_s = now_s  # what _sample does for a sample flown, no more
        self._back_count = 0
        if ms == NON_FINITE:  # the core's own error, raised where process() raises it
            w = core.ctrl.wrench.tolist()
            controls_from_wrench(w[0], tuple(w[1:4]), core.scales)
        stats = self.stats
        stats.setpoints_sent += 1
        stats.lane_steps += 1
        if self._publishing:
            self._publish(ms, core)
        return True

    def pending(self) -> bool:
        """Whether actions wait for `take_actions()` (after a lane step)."""
        return bool(self._out)

    def take_actions(self) -> list:
        return self._flush()

    def store_sizes(self) -> dict[str, int]:
        """Entries in every store input can grow (for the resource-bound tests)."""
        return {"params": len(self.params), "acks": len(self.acks),
                "statustext": len(self.stats.statustext),
                "pending_samples": len(self._att) + len(self._lpos)}

    # -- inputs -----------------------------------------------------------------------------
    def _from_target(self, sysid: int, addr) -> bool:
        """Whether a message is the vehicle's (counting others'); it moves the peer address."""
        if self.target == 0:
            return False
        if sysid != self.target:
            self.stats.foreign_messages += 1
            return False
        if addr is not None and self.peer != addr:
            self.peer = addr
        return True

    def _telemetry(self, t: ev.Telemetry, now_s: float) -> bool:
        """Pair the two halves of a sample; whether this one completed (and ran) a sample."""
        if not self._from_target(t.sysid, t.addr):
            return False
        ms = t.time_boot_ms
        if t.attitude:
            other = self._lpos.pop(ms, None)
            if other is None:
                self._att = {ms: t.values}
                return False
            self._sample(ms, t.values, other, now_s)
        else:
            other = self._att.pop(ms, None)
            if other is None:
                self._lpos = {ms: t.values}
                return False
            self._sample(ms, other, t.values, now_s)
        return True

    def _heartbeat(self, h: ev.Heartbeat) -> None:
        if self.target == 0 and h.compid == 1 and h.mav_type != mavlink.MAV_TYPE_GCS:
            self.target = h.sysid
        if not self._from_target(h.sysid, h.addr) or h.compid != 1:
            return
        self.armed = bool(h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.armed and not self.record.segments and self.phase in (
                Phase.HEARTBEAT, Phase.PARAMETERS, Phase.PREARM):
            self.takeover = True  # armed by someone else: take over in OFFBOARD, from there
        critical = h.system_status == mavlink.MAV_STATE_CRITICAL
        if self._in_flight:
            if self.armed:
                self._armed_hb_seen = True
            elif self._armed_hb_seen and not critical and self._event is None:
                # Not its failsafe (CRITICAL, handled by the vehicle), not the daemon's doing.
                self._stopped_obeying("disarmed", "HEARTBEAT without SAFETY_ARMED")
        if critical and not self.vehicle_failsafe:
            self._note("vehicle reports failsafe (system_status CRITICAL): it ignores setpoints "
                       "until re-armed")
        self.vehicle_failsafe = critical
        self.failsafe_seen = self.failsafe_seen or critical
        # A failsafe while flying a vehicle this daemon armed: what followed was not obeyed.
        self.failsafe_in_flight = self.failsafe_in_flight or (
            critical and self._in_flight and self._armed_hb_seen)

    def _sample(self, ms: int, att: tuple, lpos: tuple, now_s: float) -> None:
        if self.lane.core is not None:
            self.lane.unload()  # the general path may change what the lane keeps of the core
        last_s = self._last_sample_s
        if last_s is not None and now_s - last_s > self.cfg.telemetry_timeout_s:
            self.stats.telemetry_gaps += 1
            self._note(f"telemetry back after {now_s - last_s:.2f} s: resynchronising")
        self._last_sample_s = now_s
        core = self.core
        if core is not None and self._in_flight and self._event is None:
            last = core.last_accepted_ms
            if last is not None and ms + REORDER_MS < last:
                self._back_ms = ms  # a clock going back at all: with a disarm, a reboot
            if last is not None and ms + RESTART_BACK_MS < last:
                self._back_count += 1
                if self._back_count >= RESTART_CONFIRM:
                    self._stopped_obeying("restarted", f"time_boot_ms went back from {last} to {ms}")
            else:
                self._back_count = 0
        if core is None or self._event is not None:
            # No core yet (parameters not read) or the vehicle stopped obeying: idle setpoints
            # keep its lockstep moving.
            self._setpoint(ms, IDLE)
            self.stats.samples_before_params += 1
            self._last_idle_ms = ms
            return
        controls = core.process(ms, att, lpos)
        if controls is None:  # skipped (a re-sent step, a bad sample): the last answer again,
            self._setpoint(ms, core.controls)  # but no second log row or estimate
            return
        self._setpoint(ms, controls)
        if core.flying:
            self._publish(ms, core)

    def _setpoint(self, ms: int, controls) -> None:
        self._out.append(ev.Setpoint(ms, controls if type(controls) is tuple
                                     else tuple(controls.tolist())))
        self.stats.setpoints_sent += 1

    def _publish(self, ms: int, core: OffboardCore) -> None:
        if self.cfg.log_path:
            self._out.append(ev.LogRow((core.t_s, ms, *core.y, *core.velocity_estimate,
                                        *core.position_estimate, *core.reference,
                                        *core.controls[0:3])))
        if self._est_every > 0 and core.counters.accepted % self._est_every == 0:
            self._out.append(ev.Estimates(ms, estimates_payload(core)))
            self.stats.estimates_sent += 1

    def _stopped_obeying(self, kind: str, detail: str) -> None:
        core = self.core
        self._event = VehicleEvent(kind, detail, core.last_accepted_ms if core else None)
        t = core.t_s if core is not None else float("nan")
        self._note(f"vehicle {kind} in flight ({detail}) at t = {t:.3f} s of the trajectory: "
                   "it no longer obeys the setpoints")

    def _stop(self, reason: str, now_s: float) -> None:
        self.stop_reason = self.stop_reason or reason
        if self.phase in FLYING:
            self._finish_flight(now_s)
        elif self.phase is Phase.DISARMING:  # a second signal: give up the disarm
            self.stop_reason = reason
            self._note(f"disarm: {reason}")
            self.phase = Phase.DONE
        elif self.phase is Phase.VEHICLE_STOPPED:
            self._close_segment(now_s)
        else:
            self.phase = Phase.DONE  # nothing flies yet: stop where it is

    # -- phases -----------------------------------------------------------------------------
    def _advance(self, now_s: float) -> None:
        """Timers, retries and phase changes after each event."""
        if self.phase is Phase.DONE:
            return
        if now_s - self._last_hb_s >= HEARTBEAT_S:
            self._last_hb_s = now_s
            self._out.append(ev.SendHeartbeat())
        p = self.phase
        if p is Phase.TRAJECTORY or p is Phase.END:  # the per-sample case first
            self._flying(now_s)
        elif p is Phase.HEARTBEAT:
            if self.target != 0 and self.peer is not None:
                self._note(f"vehicle sysid {self.target} at {self.peer[0]}:{self.peer[1]}")
                self._enter_parameters(now_s)
            elif now_s > self._deadline:
                self._fail(f"vehicle heartbeat: no answer within {self.cfg.heartbeat_timeout_s:g} s")
        elif p is Phase.PARAMETERS:
            self._parameters(now_s)
        elif p is Phase.PREARM:
            core = self.core
            if core.counters.received >= self.cfg.prearm_setpoints:
                if core.measured and core.counters.accepted == 0:
                    self._fail("--estimator measured needs the telemetry velocities, but the "
                               "vehicle sends NaN (is it running with --sensors partial?); use "
                               "--estimator sto or start the vehicle with --sensors full")
                else:
                    self._enter_command(Phase.ARMING, (1.0,), self.cfg.arm_timeout_s, now_s)
            elif now_s > self._deadline:
                self._fail(f"pre-arm telemetry: no answer within {self.cfg.heartbeat_timeout_s:g} s")
        elif p in (Phase.ARMING, Phase.OFFBOARD, Phase.DISARMING):
            self._command(now_s)
        elif p is Phase.VEHICLE_STOPPED:
            if self.stats.samples_before_params > self._check_n0 or now_s > self._deadline:
                self._close_segment(now_s)

    def _enter_parameters(self, now_s: float) -> None:
        self.phase = Phase.PARAMETERS
        self._deadline = now_s + self.cfg.param_timeout_s
        self._next_ask = now_s
        self._grace_end = None
        self._parameters(now_s)

    def _parameters(self, now_s: float) -> None:
        p = self.params
        if all(n in p for n in SCALE_PARAMS):
            if self._grace_end is None:
                self._grace_end = now_s + PERIOD_GRACE_S
                self._next_ask = now_s + GRACE_RETRY_S
            if PERIOD_PARAM in p or now_s >= self._grace_end:
                self._start_segment(now_s)
            elif now_s >= self._next_ask:
                self._next_ask = now_s + GRACE_RETRY_S
                self._out.append(ev.ParamRequest(PERIOD_PARAM))
            return
        if now_s > self._deadline:
            names = ", ".join(SCALE_PARAMS + (PERIOD_PARAM,))
            self._fail(f"parameters {names}: no answer within {self.cfg.param_timeout_s:g} s")
        elif now_s >= self._next_ask:
            self._next_ask = now_s + RETRY_S
            self._out += [ev.ParamRequest(n) for n in SCALE_PARAMS + (PERIOD_PARAM,) if n not in p]

    def _start_segment(self, now_s: float) -> None:
        """Scales read: a fresh core, then the pre-arm stream."""
        p, cfg = self.params, self.cfg
        try:
            scales = ActuationScales(p[SCALE_PARAMS[0]], tuple(p[n] for n in SCALE_PARAMS[1:]))
        except ConfigError as exc:
            self._fail(f"vehicle parameters unusable: {exc}")
            return
        period_ms = p.get(PERIOD_PARAM)
        vehicle_period = period_ms * 1e-3 if period_ms and period_ms > 0 else None
        period = 1.0 / cfg.control_rate_hz if cfg.control_rate_hz else (vehicle_period or 0.001)
        self._note(f"scales: thrust {scales.max_thrust_n:g} N, torque {scales.max_torque_nm}; "
                   f"control period {period * 1e3:g} ms")
        self.core = OffboardCore(self.airframe, by_name(cfg.trajectory), self.cascade, scales,
                                 cfg.duration_s, period, cfg.end)
        if cfg.estimates_rate_hz > 0:
            self._est_every = max(1, int(round(1.0 / (cfg.estimates_rate_hz * period))))
        self._publishing = bool(cfg.log_path) or self._est_every > 0
        self.phase = Phase.PREARM
        self._deadline = now_s + cfg.heartbeat_timeout_s

    def _enter_command(self, phase: Phase, params: tuple, timeout_s: float, now_s: float) -> None:
        self.phase = phase
        command = CMD_SET_MODE if phase is Phase.OFFBOARD else CMD_ARM
        self.acks.pop(command, None)
        if phase is Phase.DISARMING:
            # Forced: the user asked for it, and PX4 denies a plain in-air disarm.
            params = (params[0], FORCE_DISARM)
        self._cmd = (command, params, timeout_s)
        self._deadline = now_s + timeout_s
        self._next_ask = now_s
        self._command(now_s)

    def _command(self, now_s: float) -> None:
        """ARM, OFFBOARD or disarm: repeat until acknowledged or timed out."""
        command, params, timeout_s = self._cmd
        what = {Phase.ARMING: "arm", Phase.OFFBOARD: "OFFBOARD"}.get(self.phase, "disarm")
        result = self.acks.get(command)
        if result is None:
            if now_s > self._deadline:
                self._command_failed(f"{what}: no answer within {timeout_s:g} s")
            elif now_s >= self._next_ask:
                self._next_ask = now_s + RETRY_S
                self._out.append(ev.Command(command, *params))
        elif result != mavlink.MAV_RESULT_ACCEPTED:
            names = mavlink.enums["MAV_RESULT"]
            name = names[result].name if result in names else str(result)
            self._command_failed(f"{what}: refused by the vehicle ({name})")
        elif self.phase is Phase.ARMING and self.takeover:
            self._enter_command(Phase.OFFBOARD, PX4_OFFBOARD, self.cfg.arm_timeout_s, now_s)
        elif self.phase in (Phase.ARMING, Phase.OFFBOARD):
            self._armed(now_s)
        else:
            self._note("disarmed")
            self.phase = Phase.DONE

    def _command_failed(self, msg: str) -> None:
        if self.phase is not Phase.DISARMING:
            self._fail(msg)
        else:  # a failed disarm at exit is reported, not an error of the flight
            self._note(f"disarm: {msg}")
            self.phase = Phase.DONE

    def _armed(self, now_s: float) -> None:
        if self.takeover:  # fly the trajectory relative to where the vehicle is now
            traj = self.core.trajectory
            here = self.core.y[3:6]
            self.core.set_trajectory(replace(traj, center_m=tuple(
                float(c + p) for c, p in zip(traj.center_m, here))))
            self._note(f"took over in OFFBOARD at ({here[0]:.2f}, {here[1]:.2f}, {here[2]:.2f}) "
                       "m (paper frame): the trajectory is flown from there")
        self.core.start()
        self._armed_hb_seen = False
        self._back_count = 0
        self._back_ms = None
        self._in_flight = True
        self.phase = Phase.TRAJECTORY
        n = len(self.record.segments)
        self._note("armed: flying the trajectory" if not n else
                   f"re-armed: flying the trajectory again (segment {n + 1})")

    def _flying(self, now_s: float) -> None:
        if self._event is not None:
            self._vehicle_stopped(now_s)
            return
        core, cfg = self.core, self.cfg
        t_s = core.t_s  # NaN until the first flown sample: every comparison below is False
        if t_s >= cfg.duration_s:
            self.phase = Phase.END
            end_s = cfg.end_s
            if t_s >= end_s and (cfg.end != "land" or core.landed):
                self._finish_flight(now_s)
                return
            if t_s >= end_s + LAND_LIMIT_S:
                self._fail(f"not landed {LAND_LIMIT_S:g} s after the trajectory")
                return
        if self._last_sample_s is not None and \
                now_s - self._last_sample_s > 10 * cfg.telemetry_timeout_s + 30:
            self._fail("telemetry lost for good")

    def _finish_flight(self, now_s: float) -> None:
        self._in_flight = False  # what follows is the daemon's own doing
        cfg = self.cfg
        if cfg.disarm_at_exit or (cfg.end == "land" and self.core.landed):
            self._enter_command(Phase.DISARMING, (0.0,),
                                1.0 if self.stop_reason else cfg.arm_timeout_s, now_s)
        else:
            self.phase = Phase.DONE

    def _vehicle_stopped(self, now_s: float) -> None:
        """The vehicle stopped obeying: a restart closes the segment now; after a disarm, its
        next sample shows whether it rebooted (bounded wait)."""
        self._in_flight = False
        self._stopped_core, self.core = self.core, None
        if self._event.kind == "disarmed":
            self.phase = Phase.VEHICLE_STOPPED
            self._check_n0 = self.stats.samples_before_params
            self._deadline = now_s + DISARM_CHECK_S + self.cfg.telemetry_timeout_s
        else:
            self._close_segment(now_s)

    def _close_segment(self, now_s: float) -> None:
        """Count the event, keep the segment's totals; exit or get ready to re-arm."""
        e, core, cfg = self._event, self._stopped_core, self.cfg
        if e.kind == "disarmed":
            ms = self._last_idle_ms if self.stats.samples_before_params > self._check_n0 else None
            if ms is not None and e.old_ms is not None and ms + REORDER_MS < e.old_ms:
                self._back_ms = ms
            if self._back_ms is not None:
                e.kind = "restarted"
                e.detail += f"; time_boot_ms went back from {e.old_ms} to {self._back_ms}"
        self.record.close_segment(core, e.kind, e.detail, e.old_ms)
        self._stopped_core = None
        n = self.record.events
        if cfg.on_vehicle_restart == "exit":
            self._fail(f"vehicle restarted/disarmed in flight ({e.kind}: {e.detail})")
        elif n > cfg.max_vehicle_restarts:
            self._fail(f"vehicle restarted/disarmed in flight {n} times "
                       f"(--max-vehicle-restarts {cfg.max_vehicle_restarts})")
        else:
            self._note(f"vehicle {e.kind} ({e.detail}): reading its parameters again, then re-arming")
            self.params.clear()
            self.armed = False
            self._event = None
            if self.stop_reason:
                self.phase = Phase.DONE
            else:
                self._enter_parameters(now_s)

    def _fail(self, msg: str) -> None:
        self.error = msg
        self.phase = Phase.DONE

    def _note(self, text: str) -> None:
        self._out.append(ev.Note(text))

    def _flush(self) -> list:
        out, self._out = self._out, []
        return out

    # -- the result -------------------------------------------------------------------------
    def outcome(self) -> tuple[int, dict]:
        """(exit code, summary): status 3 for a vehicle error or a failsafe in flight."""
        doc = self.summary()
        if self.error is not None:
            return EXIT_VEHICLE, {**doc, "error": self.error}
        if self.failsafe_in_flight:  # never report success for a flight the vehicle stopped obeying
            msg = "the vehicle entered failsafe in flight and ignored the setpoints after it"
            return EXIT_VEHICLE, {**doc, "error": msg}
        return EXIT_OK, doc

    def summary(self) -> dict:
        """Metrics (the last segment's), counters (totals) and what happened."""
        c = self.cascade
        return self.record.summary(self.core, {
            "estimator": c.estimator, "controller": c.controller, "observer": c.observer,
            "trajectory": self.cfg.trajectory, "duration_s": self.cfg.duration_s,
            "stopped_by": self.stop_reason, "vehicle_failsafe_seen": self.failsafe_seen,
            "vehicle_failsafe_in_flight": self.failsafe_in_flight})
