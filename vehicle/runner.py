"""The vehicle process's loop: two MAVLink links, the core, the clock, the disturbance hook.

One thread waiting on both sockets (lockstep: a registered ``poll``; real time: ``select``,
whose timeout is exact to the microsecond). Lockstep: publish step k (ATTITUDE +
LOCAL_POSITION_NED on the offboard link), handle input until a handler's Result says the step
may advance (the setpoint stamped k), step, publish k+1 at once; re-send step k every
``resend_s`` while waiting. The common lockstep step (armed in OFFBOARD on actuator
setpoints) is vehicle.lockstep_fast's: one compiled call, the same bytes and state.
Real time: step when the clock says so, with the latest setpoint. Both: HEARTBEAT and the other
streams by wall clock from each link's StreamScheduler; STATUSTEXT on both links.
(About 470 lines: the process shell's lifecycle, loop pass and Result application stay
together; the decisions live in core, modes, handlers, mission and the clocks.)

Why one module, still: the loop, the message builders and the warm-up are the stream table issue
21 derives from one place (ids, builders, warm-up, stream parameters); splitting before that
would move the same code twice.
"""

from __future__ import annotations

import math
import os
import select
import signal
import sys
import time
from typing import TextIO

from quadsto_sitl.jsonout import dumps
from quadsto_sitl.mavwire.rotating_tlog import RotatingTlogWriter
from quadsto_sitl.params import Airframe
from quadsto_sitl.safe_output import check_target, write_text

from . import telemetry as tm
from .clock import LockstepClock, RealtimeClock
from .config import VehicleConfig
from .core import VehicleCore
from .counters import Counters
from quadsto_sitl.battery import Battery

from . import commands, handlers, mission_handlers
from .autopilot import Onboard
from .handlers import Dispatcher, Result, merge
from .modes import GoTo, Mode
from .link import Link
from .lockstep_fast import FastStep, HeldStep
from .params_table import DEFAULT_GCS_RATES_HZ, FS_BY_NAME, STREAM_PARAMS, ParamTable, default_specs
from .mission_handlers import MissionService
from .streams import (ACTUATOR_CONTROL_TARGET, API_RATES_HZ, ATTITUDE, ATTITUDE_QUATERNION,
                      AUTOPILOT_VERSION, BATTERY_STATUS, EXTENDED_SYS_STATE, GLOBAL_POSITION_INT,
                      GPS_RAW_INT, HEARTBEAT, HOME_POSITION, LOCAL_POSITION_NED, MISSION_CURRENT,
                      SYS_STATUS, VFR_HUD, StreamScheduler)

MAX_POLL_S = 0.05
REJECT_COUNTERS = ("malformed", "mavlink1", "other_target", "bad_signature",
                   "unsigned_rejected", "replayed", "setpoint_nonfinite")
# Signing rejections are also announced by STATUSTEXT, at most once per second (what arrived
# since the last announcement), so a flood of forgeries costs one message per second.
SECURITY_COUNTERS = ("unsigned_rejected", "bad_signature", "replayed")


class VehicleProcess:
    """Owns the sockets, the core and the loop. ``run()`` returns when stopped."""

    def __init__(self, cfg: VehicleConfig, airframe: Airframe, out: TextIO = sys.stdout,
                 err: TextIO = sys.stderr, fast_step: bool = True) -> None:
        self.cfg = cfg
        self.airframe = airframe
        self.out = out
        self.counters = Counters(err)
        action = FS_BY_NAME[cfg.failsafe_action]
        self.params = ParamTable(default_specs(airframe, cfg.sysid, cfg.core.control_ms,
                                               cfg.core.physics_hz, cfg.setpoint_timeout_s,
                                               action))
        self.core = VehicleCore(airframe, cfg.core, self.params)
        # The outputs are checked before the ready line (safe_output.OutputError: an input, a
        # folder, or an existing file without --force); the stats file is then ours to rewrite.
        inputs = [p for p in (cfg.airframe_path, cfg.disturbance_bounds_path, cfg.zenoh_config)
                  if p]
        if cfg.stats_file:
            check_target(cfg.stats_file, inputs=[p for p in (*inputs, cfg.tlog_path) if p],
                         force=cfg.force_outputs, what="--stats-file")
        self.tlog = RotatingTlogWriter(
            cfg.tlog_path, None if cfg.tlog_max_mb is None else int(cfg.tlog_max_mb * 1e6),
            cfg.tlog_keep, force=cfg.force_outputs,
            inputs=[p for p in (*inputs, cfg.stats_file) if p]) if cfg.tlog_path else None
        gb, gt, ob, ot = cfg.resolved()
        self.gcs = Link("gcs", gb, gt, cfg.sysid, 1, self.counters, self.tlog, cfg.signing_key, 0)
        self.offboard = Link("offboard", ob, ot, cfg.sysid, 1, self.counters, self.tlog,
                             cfg.signing_key, 1)
        self.links = (self.gcs, self.offboard)
        now = self.now()
        gcs_rates = {HEARTBEAT: 1.0, MISSION_CURRENT: 1.0}
        gcs_rates.update({STREAM_PARAMS[n]: r for n, r in DEFAULT_GCS_RATES_HZ.items()})
        self.streams = {"gcs": StreamScheduler(gcs_rates, now),
                        "offboard": StreamScheduler(API_RATES_HZ, now)}
        self.battery = Battery()
        self._control_s = cfg.core.control_ms / 1000.0  # the battery's step

        self.lockstep = LockstepClock(cfg.resend_s) if cfg.clock == "lockstep" else None
        self.realtime = None if self.lockstep else RealtimeClock(cfg.core.control_ms / 1000.0,
                                                                 cfg.speed_factor)
        self.channel = None
        self.onboard = Onboard(airframe, self.core)
        self.mission = MissionService([link.name for link in self.links], cfg.home)
        self.onboard.attach_mission(self.mission.store, cfg.home)
        # Handler tables: add a module's TABLE (message type -> handler) / COMMANDS (command
        # id -> handler) here; a type or command claimed twice is refused at start.
        self.dispatch = Dispatcher(handlers.TABLE, commands.TABLE, mission_handlers.TABLE)
        self.capabilities = tm.capabilities(self.dispatch.table)
        self.commands = merge(handlers.COMMANDS, commands.COMMANDS, mission_handlers.COMMANDS)
        self._builders = self._message_builders()
        self._link_streams = [(link, self.streams[link.name]) for link in self.links]
        self._announced: dict[str, float] = {}
        self._waiting_said_s = now
        self._last_step_s = now
        self._warm_up(airframe, cfg)
        self._chunk_id = 0
        self._stop = False
        self._started_s = now
        self._last_stats_s = now
        self._security_seen = (0, 0, 0)
        self._landed_sent = self.landed_state()  # what EXTENDED_SYS_STATE said last
        self._fast = FastStep(self) if self.lockstep is not None and fast_step else None

    @staticmethod
    def _warm_up(airframe: Airframe, cfg: VehicleConfig) -> None:
        """Load every compiled kernel and message path once, on a scratch core, so the first
        real step is not late (numba's cache loads lazily, ~0.3 s in all)."""
        from quadsto_sitl.disturbances import case3_set
        scratch = VehicleCore(airframe, cfg.core, ParamTable(default_specs(
            airframe, cfg.sysid, cfg.core.control_ms, cfg.core.physics_hz)))
        scratch.arm()
        scratch.submit_setpoint([0.0, 0.0, 0.0, 0.5])
        scratch.step(case3_set().table)
        scratch.step(None)
        if cfg.clock == "lockstep":
            HeldStep(scratch, cfg.sysid, 1)  # the compiled lockstep step (lockstep_fast)
        pilot = Onboard(airframe, scratch)  # the onboard cascade and its reference planner
        pilot.autopilot.fly(GoTo((0.0, 0.0, -1.0)), scratch.telemetry())
        pilot.autopilot.step(scratch.telemetry())
        mav = tm.mavlink.MAVLink(None, cfg.sysid, 1)
        for m in (tm.heartbeat(scratch), tm.attitude(scratch), tm.local_position_ned(scratch),
                  tm.attitude_quaternion(scratch), tm.global_position_int(scratch, cfg.home),
                  tm.home_position(scratch, cfg.home), tm.sys_status(scratch, 0),
                  tm.extended_sys_state(scratch), tm.actuator_control_target(scratch),
                  tm.gps_raw_int(scratch, cfg.home), tm.vfr_hud(scratch, cfg.home),
                  tm.battery_status(Battery()), tm.sys_status(scratch, 0, Battery())):
            m.pack(mav)

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def now() -> float:
        return time.monotonic()

    def stop(self, *_args) -> None:
        self._stop = True

    def build(self, msgid: int):
        """The message `msgid` as the vehicle would send it now, or None if it has none."""
        b = self._builders.get(msgid)
        return None if b is None else b()

    def _message_builders(self) -> dict:
        """msgid -> a function building that message from the state at the call (made once:
        the streams build ~250 messages a second)."""
        home = self.cfg.home
        return {
            HEARTBEAT: lambda: tm.heartbeat(self.core, self.onboard.custom_mode),
            SYS_STATUS: lambda: tm.sys_status(self.core, self.errors_comm(), self.battery),
            ATTITUDE: lambda: tm.attitude(self.core),
            ATTITUDE_QUATERNION: lambda: tm.attitude_quaternion(self.core),
            LOCAL_POSITION_NED: lambda: tm.local_position_ned(self.core),
            GLOBAL_POSITION_INT: lambda: tm.global_position_int(self.core, home),
            ACTUATOR_CONTROL_TARGET: lambda: tm.actuator_control_target(self.core),
            HOME_POSITION: lambda: tm.home_position(self.core, home, self.onboard.modes.home_ned),
            EXTENDED_SYS_STATE: lambda: tm.extended_sys_state(self.core, self.landed_state()),
            AUTOPILOT_VERSION: lambda: tm.autopilot_version(self.cfg.sysid, self.capabilities),
            GPS_RAW_INT: lambda: tm.gps_raw_int(self.core, home),
            VFR_HUD: lambda: tm.vfr_hud(self.core, home),
            BATTERY_STATUS: lambda: tm.battery_status(self.battery),
            MISSION_CURRENT: lambda: self.mission.store.mission_current(),
        }

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE's landed state from the flight mode (and mission) phase."""
        modes = self.onboard.modes
        mode = modes.mode
        if mode is not Mode.MISSION or modes.mission is None:  # (every pass: one enum lookup)
            return tm.landed_state(self.core, mode.name, modes.phase)
        ex = modes.mission
        items = ex.store.items
        cmd = items[ex.seq].command if 0 <= ex.seq < len(items) else None
        return tm.landed_state(self.core, "MISSION", ex.phase, cmd)

    def send_landed_change(self) -> None:
        """EXTENDED_SYS_STATE at once when the landed state changes, on each link that streams
        it (besides its rate): a ground station sees every phase, also a LANDING or TAKEOFF
        shorter than the 1 Hz stream period (the land detector's transitions, not only samples)."""
        landed = self.landed_state()
        if landed == self._landed_sent:
            return
        self._landed_sent = landed
        msg = tm.extended_sys_state(self.core, landed)
        for link in self.links:
            if EXTENDED_SYS_STATE in self.streams[link.name].rates_hz:
                link.send(msg)

    def rotor_thrust_n(self):
        """The rotor forces of the step just flown (the lagged state if the motors lag)."""
        plant = self.core.plant
        return plant.x[13:17] if self.airframe.motor_time_constant_s > 0 else plant.rotor_cmd_n

    def errors_comm(self) -> int:
        return sum(self.counters.counts.get(n, 0) for n in REJECT_COUNTERS)

    def statustext(self, events) -> None:
        for severity, text in events:
            self._chunk_id = self._chunk_id % 65535 + 1
            for m in tm.statustexts(severity, text, self._chunk_id):
                for link in self.links:
                    link.send(m)

    def announce(self, key: str, text: str, interval_s: float = 1.0) -> list:
        """[("WARNING", text)] at most once per interval_s (wall clock) per key, else []."""
        now = self.now()
        if now - self._announced.get(key, -math.inf) < interval_s:
            return []
        self._announced[key] = now
        return [("WARNING", text)]

    def announce_security(self) -> None:
        """STATUSTEXT WARNING with the signing rejections since the last call (if any)."""
        counts = tuple(self.counters.counts.get(n, 0) for n in SECURITY_COUNTERS)
        new = [a - b for a, b in zip(counts, self._security_seen)]
        if any(new):
            self._security_seen = counts
            self.statustext([("WARNING", f"Signing: rejected {new[0]} unsigned, {new[1]} bad "
                              f"signature, {new[2]} replayed")])

    def publish_step(self) -> None:
        t = self.core.telemetry()
        self.offboard.send_step(t.time_boot_ms, t.attitude, t.local_ned)

    def advance(self) -> None:
        """Step k -> k+1 (the disturbance channel polled first), then publish k+1 in lockstep."""
        events = []
        table = None
        if self.channel is not None:
            events += self.channel.poll(self.core.time_us / 1e6)
            table = self.channel.table
        onboard, core = self.onboard, self.core
        onboard.before_step()
        events += core.step(table)
        self.battery.step(self.rotor_thrust_n(), self._control_s)
        events += onboard.after_step()
        if events:
            self.statustext(events)
        now = self.now()
        if self.lockstep is not None:
            self.publish_step()
            self.lockstep.published(core.k, now)
        self.counters.counts["steps"] += 1
        self._last_step_s = now

    # ---------------------------------------------------------------- lifecycle
    def start_channel(self) -> None:
        cfg = self.cfg
        if not cfg.zenoh:
            return
        try:
            from .zenoh_channel import DisturbanceChannel
        except ImportError as exc:
            self.counters.note("zenoh_unavailable", str(exc))
            return
        from quadsto_sitl.disturbances import load_bounds
        self.channel = DisturbanceChannel(cfg.zenoh_name, endpoint=self._zenoh_endpoint(),
                                          config_path=cfg.zenoh_config,
                                          bounds=load_bounds(cfg.disturbance_bounds_path))
        self.channel.start()

    def _zenoh_endpoint(self) -> str | None:
        """--zenoh-endpoint, else tcp/127.0.0.1:(7447 + instance) unless a config file rules."""
        return self.cfg.zenoh_listen_endpoint()

    def ready_info(self) -> dict:
        gb, gt, ob, ot = self.cfg.resolved()
        return {"event": "ready", "pid": os.getpid(), "sysid": self.cfg.sysid,
                "instance": self.cfg.instance, "clock": self.cfg.clock,
                "control_ms": self.cfg.core.control_ms, "physics_hz": self.cfg.core.physics_hz,
                "gcs": {"bind": list(self.gcs.local_address), "target": list(gt)},
                "offboard": {"bind": list(self.offboard.local_address), "target": list(ot)},
                "zenoh": None if self.channel is None else {
                    "vehicle": self.channel.vehicle_name, "endpoint": self._zenoh_endpoint()},
                "signing": self.cfg.signing_key is not None, "cpu": self.cfg.cpu,
                "tlog": self.cfg.tlog_path}

    def stats(self) -> dict:
        d = {"event": "stats", "instance": self.cfg.instance, "steps": self.core.k, "sim_time_s": self.core.time_us / 1e6,
             "wall_s": self.now() - self._started_s, "armed": self.core.armed,
             "failsafe": self.core.failsafe, "counters": self.counters.as_dict(),
             "kernel_drops": {link.name: link.kernel_drops() for link in self.links}}
        if self.realtime is not None:
            d["realtime"] = self.realtime.jitter_stats()
        if self.channel is not None:
            d["zenoh"] = dict(self.channel.stats)
        d["mission"] = self.mission.stats()
        b = self.battery
        d["battery"] = {"remaining_pct": b.remaining_pct, "voltage_v": round(b.voltage_v, 4),
                        "consumed_mah": round(b.consumed_mah, 4)}
        if self.tlog is not None:
            d["tlog"] = dict(self.tlog.stats)
        return d

    def write_stats_file(self) -> None:
        """Replace the stats file whole (a reader never sees half of it); checked at start."""
        if self.cfg.stats_file:
            try:
                write_text(self.cfg.stats_file, dumps(self.stats()), force=True,
                           what="--stats-file")
            except (OSError, ValueError) as exc:  # its folder went away: say so, fly on
                self.counters.note("stats_file_error", str(exc))

    def run(self) -> int:
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)
        try:
            self.start_channel()
            print(dumps(self.ready_info()), file=self.out, flush=True)
            self._loop()
        finally:
            self.close()
        return 0

    def close(self) -> None:
        if self.tlog is not None:
            self.tlog.flush()  # so the stats count the tlog's last bytes
        try:
            print(dumps(self.stats()), file=self.out, flush=True)
        except (OSError, ValueError):
            pass
        try:
            self.write_stats_file()
        except OSError:
            pass
        if self.channel is not None:
            self.channel.close()
        for link in self.links:
            link.close()
        if self.tlog is not None:
            self.tlog.close()

    # ---------------------------------------------------------------- the loop
    # One pass of the loop is loop_pass (what is due now -> the next deadline) and on_readable
    # (a socket has input), so that one event loop can drive one vehicle (_loop) or several in
    # one process (vehicle.host).
    def begin_loop(self, now_s: float) -> None:
        """The loop starts now: wall-clock origin of the stats and of the real-time clock."""
        self._started_s = now_s
        if self.realtime is not None:
            self.realtime.restart(now_s)

    def link_by_fd(self) -> dict:
        """{socket file descriptor: Link} of the sockets the loop waits on."""
        return {link.sock.fileno(): link for link in self.links}

    def loop_pass(self, now: float) -> float | None:
        """Do what is due at `now` (step, publish, streams, mission, stats); the next deadline
        (monotonic s), or None when --max-steps / --max-wall-s says the vehicle is done."""
        cfg = self.cfg
        ls = self.lockstep
        if ls is not None:
            k = self.core.k
            if ls.must_publish(k, now):
                if ls.published(k, now):
                    self.counters.count("resends")
                self.publish_step()
            deadline = ls.next_deadline()
            if now - self._last_step_s >= 1.0:  # (_say_waiting's own test, first: every pass)
                self._say_waiting(now)
        else:
            if self.realtime.due(now):
                self.advance()
                self.realtime.stepped(now)
                self.publish_step()
            deadline = self.realtime.next_deadline()
        self.send_landed_change()
        for link, sched in self._link_streams:
            if now >= sched.first_s:  # (due()'s own test, here: every pass)
                for mid in sched.due(now):
                    try:
                        link.send(self.build(mid))
                    except Exception as exc:  # a stream must never stop the vehicle
                        self.counters.note("telemetry_error", f"message {mid}: {exc}")
            if sched.first_s < deadline:
                deadline = sched.first_s
        polled = self.mission.poll(self.counters, now)  # None: no transfer, no broadcast
        if polled is not None:
            self._mission_apply(*polled)
        if now - self._last_stats_s >= 1.0:
            self._last_stats_s = now
            self.announce_security()
            self.write_stats_file()
            if self.tlog is not None:
                self.tlog.flush()
        if (cfg.max_steps is not None and self.core.k >= cfg.max_steps) or \
                (cfg.max_wall_s is not None and now - self._started_s >= cfg.max_wall_s):
            return None
        return deadline

    def on_readable(self, link: Link) -> None:
        """Handle the datagrams waiting on `link`. A setpoint that steps the vehicle ends the
        read (its step is published at once); one that does not (stale, refused) reads on, so
        what was already waiting is handled before the loop's timers (re-sends) run."""
        first = None
        fast = self._fast
        if fast is not None and fast.ready(link):  # the common lockstep step, compiled
            first = fast.receive(link)
            if first is None:
                return  # stepped (and published), or nothing was waiting
        for _ in range(link.rx_budget):  # bounded: each round reads at least one datagram
            k = self.core.k
            msgs, first = link.receive(first), None
            for msg in msgs:
                try:
                    result = self.dispatch(self, link, msg)
                except Exception as exc:  # bad input must never stop the vehicle
                    self.counters.note("handler_error",
                                       f"{msg.get_type()}: {type(exc).__name__}: {exc}")
                    continue
                self.apply(link, result)
            if not link.stopped_at_setpoint or self.core.k != k:
                return

    def _loop(self) -> None:
        poller = select.poll()  # registered once: cheaper per pass than select's lists
        for link in self.links:
            poller.register(link.sock, select.POLLIN)
        socks = [link.sock for link in self.links]
        by_fd = self.link_by_fd()
        self.begin_loop(self.now())
        while not self._stop:
            deadline = self.loop_pass(self.now())
            if deadline is None:
                break
            timeout = min(max(0.0, deadline - self.now()), MAX_POLL_S)
            try:
                if self.realtime is not None and timeout > 0.0:
                    # poll() rounds its timeout up to whole milliseconds: a step due in
                    # 0.3 ms would start 0.7 ms late; select waits to the microsecond
                    ready = [(s.fileno(), 0) for s in select.select(socks, [], [], timeout)[0]]
                else:
                    ready = poller.poll(timeout * 1000.0)  # lockstep: a datagram wakes it
            except InterruptedError:
                continue
            for fd, _ in ready:
                self.on_readable(by_fd[fd])

    def _say_waiting(self, now: float) -> None:
        """Lockstep: once a second without a step, say what the vehicle waits for."""
        if now - max(self._waiting_said_s, self._last_step_s) >= 1.0:
            self._waiting_said_s = now
            self.statustext([("INFO", f"Lockstep: waiting for SET_ACTUATOR_CONTROL_TARGET "
                              f"time_usec {self.core.time_us} on the offboard link")])

    def _mission_apply(self, per_link: dict, broadcasts: list) -> None:
        """Retries/timeouts of each link's mission transfer; the mission's broadcasts."""
        for link in self.links:
            self.apply(link, per_link[link.name])
            for m in broadcasts:
                link.send(m)

    def apply(self, link: Link, result: Result) -> None:
        """Carry out a handler's Result: statustexts (every link), replies, then the step."""
        if result.statustexts:
            self.statustext(result.statustexts)
        for m in result.replies:
            link.send(m)
        if result.advance and self.lockstep is not None:
            self.advance()
