"""The lockstep vehicle's common control step in one compiled call (the loop's hot path).

Every lockstep step of an offboard flight is the same: one SET_ACTUATOR_CONTROL_TARGET
datagram stamped t_k arrives, is obeyed as it is (armed, OFFBOARD on actuator setpoints),
steps the plant and the battery, and step k+1's ATTITUDE + LOCAL_POSITION_NED go out. Through
the general path (Link.receive -> Dispatcher -> commands._actuator -> Onboard -> VehicleCore ->
VehicleProcess.advance -> publish_step -> Link.send_step) that is ~180 Python calls; here it is
one receive into a reused buffer, one call of quadsto_sitl.mavwire.step_kernel.lockstep_step
(decode, wrench, mixer, RK4 sub-steps, measurement, the two frames), and the state and
counters the general path would leave, set directly.

`HeldStep` (no sockets) is the core's part: the kernel's argument arrays, the battery's
state, VehicleCore.held_step_done. `FastStep` is the process's: `ready(link)` says when a
datagram on `link` may take this path (the decisions are the socket-free classes',
VehicleCore.held_step_ready and FlightModes.quiet, plus what the process has: lockstep, no
tlog, unsigned links, the stock handler), `receive(link)` reads and steps. With a disturbance
channel the kernel is asked first (lockstep_check) and the channel polled before the step, as
VehicleProcess.advance does; its texts, if any, go out before the step's frames, which are
then packed again by publish_step. The kernel refuses what is not the common case (another
message, target or stamp, a non-finite or out-of-range control) before changing anything;
that datagram then goes to the general path as the first read of Link.receive, so what is
decided, counted and said is the general path's (tests/unit/test_lockstep_fast.py compares
the core's state, the battery and the frames on random states;
tests/sitl/test_lockstep_fast_flight.py flies both paths, a disturbance channel included, and
compares every byte sent and all the state).
"""

from __future__ import annotations

import numpy as np

from quadsto_sitl import vehicle_step as vs
from quadsto_sitl.battery import CELL_OCV_V, SOC_POINTS, Battery, _power_constants
from quadsto_sitl.disturbance_table import NCOL
from quadsto_sitl.mavwire import step_kernel as sk

from . import commands
from .core import VehicleCore

_BOOT_MS_MAX = 0xFFFFFFFF  # ATTITUDE.time_boot_ms is a uint32
_HANDLER = "SET_ACTUATOR_CONTROL_TARGET"


class HeldStep:
    """One core's compiled held step: `run` a datagram, frames of step k+1 in `frames`."""

    def __init__(self, core: VehicleCore, tx_sysid: int, tx_compid: int,
                 rotor_lag: bool = False) -> None:
        self.core = core
        plant = core.plant
        n_sub = core.cfg.n_substeps
        h = core._control_s / n_sub  # RigidBodyPlant.advance's sub-step, the same division
        self.rx = bytearray(65535)  # a UDP datagram's largest payload fits
        self._rx_np = np.frombuffer(self.rx, dtype=np.uint8)
        self._tx = bytearray(sk.TX_SIZE)
        self.frames = memoryview(self._tx)  # [:size] after a run that stepped
        self._tx_np = np.frombuffer(self._tx, dtype=np.uint8)
        self._words = np.zeros(16, dtype=np.uint32)
        self._extra = np.zeros((n_sub, 12))
        self._no_table = np.zeros((0, NCOL))
        self._rows = plant.disturbance_rows(n_sub, h, 0.0, None)  # the plant's zero rows
        self._iargs = ia = np.zeros(sk.N_IARGS, dtype=np.int64)
        self._fargs = fa = np.zeros(sk.N_FARGS)
        ia[sk.I_TX_SYSID], ia[sk.I_TX_COMPID] = tx_sysid, tx_compid
        ia[sk.I_PARTIAL] = core.cfg.sensors == "partial"
        ia[sk.I_LAG] = rotor_lag  # the battery's rotor forces: the lagged state, else the command
        fa[sk.F_H] = h
        self._scales = None
        n = SOC_POINTS.shape[0]
        self._bat = np.zeros(vs.B_CURVE + 2 * n)
        self._bat[vs.B_N_POINTS] = n
        self._bat[vs.B_CURVE:] = np.concatenate([SOC_POINTS, CELL_OCV_V])
        self._bat_params = None
        self._call(0, self._no_table)  # load the kernels now (an empty datagram: refused)
        sk.lockstep_check(self._rx_np, 0, ia, self._words)

    def _call(self, n: int, table) -> int:
        core = self.core
        plant = core.plant
        return sk.lockstep_step(self._rx_np, n, self._iargs, self._fargs, core.command_torque_nm,
                                plant.x, plant.rotor_cmd_n, plant.applied, plant.prm,
                                plant._work, plant._meas, self._rows, self._extra, table,
                                self._tx_np, self._words, self._bat)

    def _battery_in(self, battery: Battery, dt_s: float) -> tuple:
        """The battery's state and constants into the kernel's array; its constants (what
        Battery.step caches in _constants)."""
        b, p = self._bat, battery.params
        k = battery._constants
        if k is None or k[0] is not p:
            k = (p, *_power_constants(p))
        if self._bat_params is not k:
            self._bat_params = k
            b[vs.B_CAPACITY_MAH], b[vs.B_CELLS] = p.capacity_mah, p.cells
            b[vs.B_RESISTANCE_OHM] = p.internal_resistance_ohm
            b[vs.B_ROOT_W], b[vs.B_EFFICIENCY], b[vs.B_AVIONICS_W] = k[1:4]
        b[vs.B_DT_S] = dt_s
        b[vs.B_CONSUMED_MAH], b[vs.B_ENERGY_J] = battery.consumed_mah, battery.energy_j
        return k

    def _stamp(self, rx_sysid: int, rx_compid: int) -> int:
        ia = self._iargs
        t_us = self.core.k * self.core._control_us
        ia[sk.I_TIME_US] = t_us
        ia[sk.I_RX_SYSID], ia[sk.I_RX_COMPID] = rx_sysid, rx_compid
        return t_us

    def accepts(self, n: int, rx_sysid: int, rx_compid: int) -> bool:
        """Whether `run` would step with the datagram in rx[:n] (nothing changes)."""
        self._stamp(rx_sysid, rx_compid)
        return sk.lockstep_check(self._rx_np, n, self._iargs, self._words)

    def run(self, n: int, rx_sysid: int, rx_compid: int, seq: int, table=None,
            battery: Battery | None = None, dt_s: float = 0.0) -> int:
        """The datagram in rx[:n], taken by a link of (rx_sysid, rx_compid), when the core's
        held_step_ready(): the length of step k+1's two frames (sequence numbers seq, seq + 1)
        once the core has stepped (and `battery` with Battery.step(rotor forces, dt_s)), or 0
        when the datagram is not the common case (nothing changed). ``table``: the
        disturbance table of the step (None: none)."""
        core = self.core
        ia, fa = self._iargs, self._fargs
        constants = None if battery is None else self._battery_in(battery, dt_s)
        ia[sk.I_BATTERY] = battery is not None
        if self._scales is not core._scales:
            s = self._scales = core._scales
            fa[sk.F_THRUST_MAX] = s.max_thrust_n
            fa[sk.F_TORQUE_MAX_R:sk.F_TORQUE_MAX_Y + 1] = s.max_torque_nm
        k = core.k
        t_us = self._stamp(rx_sysid, rx_compid)
        ia[sk.I_SEQ] = seq
        ia[sk.I_BOOT_MS] = (k + 1) * core._control_ms
        fa[sk.F_T0] = t_us / 1e6
        if table is None or table.shape[0] == 0:
            table = self._no_table
        elif not table.flags.c_contiguous:  # (one compiled signature)
            table = np.ascontiguousarray(table)
        size = self._call(n, table)
        if size > 0:
            out = ia.tolist()
            core.held_step_done(float(fa[sk.F_THRUST]), out[sk.I_CLAMPED],
                                out[sk.I_ON_GROUND] != 0)
            if battery is not None:
                battery._constants = constants
                (battery.consumed_mah, battery.energy_j, battery.current_a, battery.power_w,
                 battery.voltage_v) = self._bat[:5].tolist()
        return size


class FastStep:
    """A lockstep VehicleProcess's fast step (see the module docstring)."""

    def __init__(self, vehicle) -> None:
        self.v = vehicle
        off = vehicle.offboard.mav
        self.held = HeldStep(vehicle.core, off.srcSystem, off.srcComponent,
                             vehicle.airframe.motor_time_constant_s > 0)  # as rotor_thrust_n
        self._rx_view = memoryview(self.held.rx)
        self._signing = off.signing  # (pymavlink's, made once with the link)

    def ready(self, link) -> bool:
        """A datagram now on `link` may take the fast path (the kernel still checks it)."""
        v = self.v
        core = v.core
        return (core.held_step_ready() and v.onboard.modes.quiet(True) and v.tlog is None
                and not link.signed and not self._signing.sign_outgoing
                and v.dispatch.table.get(_HANDLER) is commands._actuator
                and (core.k + 1) * core._control_ms <= _BOOT_MS_MAX)

    def receive(self, link):
        """Read one datagram of `link`: None when it stepped the vehicle (published) or nothing
        was waiting; else what Link.receive takes as its first read, (data, addr) or
        (None, None) for a read that failed."""
        v = self.v
        held = self.held
        link.stopped_at_setpoint = False
        try:
            n, addr = link.sock.recvfrom_into(held.rx)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. ECONNREFUSED reported for an earlier send
            return None, None
        counts = v.counters.counts
        counts[link._rx_datagrams] += 1
        link._rate_check()
        core = v.core
        t_s = core.time_us / 1e6
        off = v.offboard
        channel, events = v.channel, None
        if channel is None:
            size = held.run(n, link.sysid, link.compid, off.mav.seq, None, v.battery,
                            v._control_s)
        elif held.accepts(n, link.sysid, link.compid):  # VehicleProcess.advance's poll first
            events = channel.poll(t_s)
            size = held.run(n, link.sysid, link.compid, off.mav.seq, channel.table, v.battery,
                            v._control_s)
        else:
            size = 0
        if size <= 0:
            return bytes(self._rx_view[:n]), addr
        # what Link._parse and commands._actuator did besides the core's step
        if addr != link.last_sender:
            link.last_sender = (addr[0], addr[1])
        counts[link._rx_messages] += 1
        link.stopped_at_setpoint = True
        v.onboard.modes.actuator_as_is(t_s, True)
        counts["setpoint_accepted"] += 1
        # VehicleProcess.advance (the battery stepped in the kernel): step k+1 published
        if events:  # the channel's texts go first: the frames are packed again after them
            v.statustext(events)
            now = v.now()
            v.publish_step()
        else:
            now = v.now()
            off.mav.seq = (off.mav.seq + 2) % 256
            off.send_datagram(held.frames[:size])
        v.lockstep.published(core.k, now)
        counts["steps"] += 1
        v._last_step_s = now
        return None
