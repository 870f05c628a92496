"""The daemon's lockstep lane: one compiled call from the vehicle's step datagram to the setpoint.

In the flying phase every control step is the same: the vehicle's 80-byte datagram (ATTITUDE +
LOCAL_POSITION_NED of one time_boot_ms, unsigned MAVLink 2, whole payloads) comes in and one
SET_ACTUATOR_CONTROL_TARGET goes out. `lane_step` does, in one numba call on buffers bound once,
what the general path does for such a datagram in ~100 Python calls: the fast decode's checks
and CRCs (mavwire.fastpath), OffboardCore.process's checks, frame conversion and yaw
unwrapping, the cascade step (`cascade.cascade_step`, the compiled code every other path runs),
controls_from_wrench, and the frame FramePacker would pack (float32 fields, the sender's
sequence, CRC_EXTRA). Its bits are the general path's (tests/unit/test_offboard_lane.py compares
the two flight by flight, frame by frame, anomalies included).

It only takes the plain case. Anything else (another length or message, a bad CRC, a foreign
system, a sample that is not finite, absurd, stale, a duplicate, after a gap or a lost step, the
first after arming, velocities appearing or vanishing, the end of the trajectory) returns
GENERAL before anything changed, and the caller runs the general path on the same bytes. The
decisions around it (which phase, which timers are due) stay in the supervisor
(`OffboardSupervisor.step_datagram`), the socket in the shell.
"""

from __future__ import annotations

import math

import numpy as np

from ..cascade import CB, CP, N_AP, N_TRAJ_P, ST, cascade_step
from ..kernel_cache import njit
from ..kernel_util import clamp, euler_rates_from_body_rates, packed_layout, wrap_pi
from ..mavwire.dialect import mavlink
from ..mavwire.step_kernel import crc16  # MAVLink's CRC, compiled (the vehicle's lane's too)
from ..offboard_core import HALF_PI_TOL, PI_TOL

GENERAL, NON_FINITE = -1, -2  # lane_step's answers besides a time_boot_ms
STEP_BYTES = 80               # the vehicle's step datagram: two 40-byte frames
SP_BYTES = 55                 # SET_ACTUATOR_CONTROL_TARGET, target_component 1 ends it: no trim
RX_BYTES = 65535              # what the shell receives into (its recvfrom(65535))
TX = 65536                    # the setpoint frame's offset in the lane's byte buffer

_ID_ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE
_ID_LPOS = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_ID_SP = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
_X_ATT = mavlink.MAVLink_attitude_message.crc_extra
_X_LPOS = mavlink.MAVLink_local_position_ned_message.crc_extra
_X_SP = mavlink.MAVLink_set_actuator_control_target_message.crc_extra

# The lane's scalars (float64; integers exact below 2**53), loaded from the core by LockstepLane.
K = packed_layout("K", (
    "target", "src_sys", "src_comp", "last_ms", "start_ms", "yaw", "vnan", "measured",
    "period_s", "duration_s", "max_gap_s", "max_pos", "max_vel", "max_rate",
    "thrust_max", ("torque_max", 3), ("controls", 8)))
_K_LAST_MS, _K_YAW = K.last_ms, K.yaw


@njit(cache=True)
def _frame_ok(wb, i, mid, extra, target):
    """One 40-byte frame at i: unsigned v2, whole 28-byte payload, this message, this system,
    a good CRC."""
    if wb[i] != 0xFD or wb[i + 1] != 28 or wb[i + 2] != 0 or wb[i + 5] != target:
        return False
    if (wb[i + 7] | (wb[i + 8] << 8) | (wb[i + 9] << 16)) != mid:
        return False
    return crc16(wb, i + 1, i + 38, extra) == (wb[i + 38] | (wb[i + 39] << 8))


@njit(cache=True)
def lane_step(wb, n, seq, cb, k):
    """The plain flying step (module doc): the setpoint frame into wb[TX:TX + SP_BYTES].

    wb : uint8, the received datagram in wb[:n], the frame written at TX.
    seq : the frame's MAVLink sequence number. cb : the CascadeController's buffer (CB).
    k : the lane's scalars (K). Returns time_boot_ms, GENERAL (nothing changed: take the
    general path) or NON_FINITE (the step ran, its wrench is not finite: no frame).
    """
    target = int(k[K.target])
    if n != STEP_BYTES or not _frame_ok(wb, 0, _ID_ATT, _X_ATT, target) \
            or not _frame_ok(wb, 40, _ID_LPOS, _X_LPOS, target):
        return GENERAL
    ms = np.int64(wb[10:14].view(np.uint32)[0])
    if wb[50:54].view(np.uint32)[0] != ms:
        return GENERAL
    a = wb[14:38].view(np.float32)
    q = wb[54:78].view(np.float32)
    f64 = np.float64  # widened as pymavlink does (numba's float() would keep float32)
    r, p, w, dr, dp, dw = f64(a[0]), f64(a[1]), f64(a[2]), f64(a[3]), f64(a[4]), f64(a[5])
    x, y, z, vx, vy, vz = f64(q[0]), f64(q[1]), f64(q[2]), f64(q[3]), f64(q[4]), f64(q[5])
    # OffboardCore._valid, the same tests
    isfinite, isinf = math.isfinite, math.isinf
    if not (isfinite(r) and isfinite(p) and isfinite(w) and isfinite(x) and isfinite(y)
            and isfinite(z)) or isinf(dr) or isinf(dp) or isinf(dw) or isinf(vx) \
            or isinf(vy) or isinf(vz):
        return GENERAL
    pos_m, rate, vel = k[K.max_pos], k[K.max_rate], k[K.max_vel]
    if (abs(r) > PI_TOL or abs(p) > HALF_PI_TOL or abs(w) > PI_TOL
            or abs(x) > pos_m or abs(y) > pos_m or abs(z) > pos_m
            or abs(dr) > rate or abs(dp) > rate or abs(dw) > rate
            or abs(vx) > vel or abs(vy) > vel or abs(vz) > vel):
        return GENERAL
    last = int(k[K.last_ms])
    if ms <= last:  # a duplicate or an older sample
        return GENERAL
    vel_ok = isfinite(vx) and isfinite(vy) and isfinite(vz) and isfinite(dr) and isfinite(dp) \
        and isfinite(dw)
    if vel_ok == (k[K.vnan] > 0.5) or (k[K.measured] > 0.5 and not vel_ok):
        return GENERAL  # velocities appear or vanish (the core rewrites vmeas), or are needed
    gap = (ms - last) * 1e-3
    if gap > k[K.max_gap_s] or not gap / k[K.period_s] < 1.5:  # a resync, or a step lost
        return GENERAL
    t = (ms - int(k[K.start_ms])) * 1e-3
    if t >= k[K.duration_s]:  # the end phase starts: metrics frozen, hold or land
        return GENERAL
    # OffboardCore.process from here: euler_paper_from_ned, unwrap_near, NED -> paper
    phi, theta, psi = r, -p, -w
    prev = k[K.yaw]
    yaw = prev + wrap_pi(psi - prev)  # frames.unwrap_near
    k[K.yaw] = yaw
    k[K.last_ms] = ms
    yv = cb[CB.y:CB.y + 6]
    yv[0], yv[1], yv[2], yv[3], yv[4], yv[5] = phi, theta, yaw, x, -y, -z
    vm = cb[CB.vmeas:CB.vmeas + 6]
    if vel_ok:
        vm[0], vm[1], vm[2] = euler_rates_from_body_rates(phi, theta, dr, -dp, -dw)
        vm[3], vm[4], vm[5] = vx, -vy, -vz
    wr = cb[CB.wrench:CB.wrench + 4]
    cascade_step(cb[CB.cp:CB.cp + CP.size], cb[CB.gains:CB.gains + 18].reshape(6, 3),
                 cb[CB.lam:CB.lam + 6], cb[CB.alpha:CB.alpha + 6], cb[CB.ap:CB.ap + N_AP],
                 int(cb[CB.traj_kind]), cb[CB.traj_p:CB.traj_p + N_TRAJ_P],
                 cb[CB.st:CB.st + ST.size], yv, vm, t, gap, False,
                 cb[CB.r:CB.r + 6], cb[CB.vhat:CB.vhat + 6], wr)
    thrust, t0, t1, t2 = wr[0], wr[1], wr[2], wr[3]
    if not (isfinite(thrust) and isfinite(t0) and isfinite(t1) and isfinite(t2)):
        return NON_FINITE
    # actuation.controls_from_wrench (FLU -> FRD), then the frame
    c = k[K.controls:K.controls + 8]
    c[0] = clamp(t0 / k[K.torque_max], -1.0, 1.0)
    c[1] = clamp(-t1 / k[K.torque_max + 1], -1.0, 1.0)
    c[2] = clamp(-t2 / k[K.torque_max + 2], -1.0, 1.0)
    c[3] = clamp(thrust / k[K.thrust_max], 0.0, 1.0)
    c[4:] = 0.0
    f = wb[TX:TX + SP_BYTES]
    f[0], f[1], f[2], f[3], f[4] = 0xFD, SP_BYTES - 12, 0, 0, seq
    f[5], f[6] = int(k[K.src_sys]), int(k[K.src_comp])
    f[7], f[8], f[9] = _ID_SP & 0xFF, (_ID_SP >> 8) & 0xFF, _ID_SP >> 16
    f[10:18].view(np.uint64)[0] = np.uint64(ms) * np.uint64(1000)  # time_usec
    fc = f[18:50].view(np.float32)
    for j in range(8):
        fc[j] = np.float32(c[j])
    f[50], f[51], f[52] = 0, target, 1  # group_mlx, target_system, target_component
    crc = crc16(f, 1, 53, _X_SP)
    f[53], f[54] = crc & 0xFF, crc >> 8
    return ms


class LockstepLane:
    """The buffers lane_step runs on for one OffboardCore, and what it keeps of the core.

    `load(core)` binds the core (its per-sample scalars copied in, its controls a view of the
    lane's); True if the core is in the state the lane can continue. Every general-path sample
    may change that state, so the supervisor calls `unload()` then and `load` before the next
    lane step.
    """

    def __init__(self, src_sys: int, src_comp: int) -> None:
        self.wb = np.zeros(TX + SP_BYTES, dtype=np.uint8)
        self.rx = memoryview(self.wb)[:RX_BYTES]       # the shell receives into this
        self.tx = memoryview(self.wb)[TX:TX + SP_BYTES]  # and sends this
        self.k = np.zeros(K.size)
        self.k[K.src_sys], self.k[K.src_comp] = src_sys, src_comp
        self.controls = self.k[K.controls:K.controls + 8]
        self.core = None
        self.loaded = False

    def load(self, core, target: int) -> bool:
        """Bind `core` (flying for system `target`) if the lane can run its next sample (module doc), else leave it."""
        ctrl = core.ctrl
        if core.start_ms is None or core._start_pending or not ctrl.started or core._in_end \
                or core._last_ms is None or core._yaw is None:
            return False
        k = self.k
        b = core.bounds
        k[K.target] = target
        k[K.last_ms], k[K.start_ms], k[K.yaw] = core._last_ms, core.start_ms, core._yaw
        k[K.vnan], k[K.measured] = float(core._vmeas_nan), float(core.measured)
        k[K.period_s], k[K.duration_s], k[K.max_gap_s] = core.period_s, core.duration_s, b.max_gap_s
        k[K.max_pos], k[K.max_vel], k[K.max_rate] = (b.max_abs_position_m, b.max_abs_velocity_mps,
                                                    b.max_abs_rate_radps)
        k[K.thrust_max] = core.scales.max_thrust_n
        k[K.torque_max:K.torque_max + 3] = core.scales.max_torque_nm
        self.controls[:] = core.controls
        core.controls = self.controls  # the last answer, as lane_step updates it
        self.core, self.loaded = core, True
        return True

    def unload(self) -> None:
        self.core, self.loaded = None, False

    def step(self, n: int, seq: int) -> int:
        """lane_step on the bound core (its scalars updated after a step); see lane_step."""
        core = self.core
        k = self.k
        got = lane_step(self.wb, n, seq, core.ctrl.buf, k)
        if got != GENERAL:  # a step flown (NON_FINITE too): what process() sets, set
            core._last_ms = ms = got if got >= 0 else int(k[_K_LAST_MS])
            core._yaw = k.item(_K_YAW)
            core.t_s = (ms - core.start_ms) * 1e-3
            c = core.counters
            c.received += 1
            c.accepted += 1
        return got


def warm_up() -> None:
    """Load (or compile) lane_step before the flight: one call that the lane declines."""
    lane_step(np.zeros(TX + SP_BYTES, dtype=np.uint8), 0, 0, np.zeros(CB.size), np.zeros(K.size))
