"""The lockstep vehicle's control step as one compiled call: setpoint datagram in, frames out.

`lockstep_step` takes the bytes of one datagram and, when it is the common lockstep case, does
in one call what the vehicle does in Python through fastpack.decode_setpoint,
actuation.wrench_floats, VehicleCore.step and Link.send_step: the frame checked as
decode_setpoint checks it (one unsigned MAVLink 2 SET_ACTUATOR_CONTROL_TARGET, CRC with the
same CRC_EXTRA, a truncated payload zero-padded), the setpoint decoded into the wrench
(vehicle_step.held_step's numerics), the step integrated and measured, and the next step's
ATTITUDE + LOCAL_POSITION_NED frames packed as fastpack.FramePacker packs them (the sender's
sequence number, payload trailing zeros stripped, CRC). It returns the length of those
frames, or 0 without changing anything when the datagram is not that case: not such a frame,
another target, group != 0, a stamp other than the awaited one, a non-finite or out-of-range
control. The caller then hands the datagram to the general path, which decides and counts.

Argument arrays (slots below): ``iargs`` int64 in and out, ``fargs`` float64 in and out.
"""

from __future__ import annotations

import numpy as np

from ..kernel_cache import njit
from ..vehicle_step import battery_step, held_step
from .fastpack import ATTITUDE, LOCAL_POSITION_NED, SET_ACTUATOR_CONTROL_TARGET

# iargs: in (I_BATTERY: step the battery in ``bat``, vehicle_step.B_* slots, from the rotor
# forces: the lagged state x[13:17] when I_LAG, else the command)
I_TIME_US, I_RX_SYSID, I_RX_COMPID, I_SEQ, I_TX_SYSID, I_TX_COMPID, I_BOOT_MS, I_PARTIAL = range(8)
I_BATTERY, I_LAG = 8, 9
# iargs: out
I_CLAMPED, I_ON_GROUND = 10, 11
N_IARGS = 12
# fargs: in (scales, sub-step, step start), out (thrust)
F_THRUST_MAX, F_TORQUE_MAX_R, F_TORQUE_MAX_P, F_TORQUE_MAX_Y, F_H, F_T0 = range(6)
F_THRUST = 6
N_FARGS = 7
TX_SIZE = 2 * (12 + 28)  # two frames, whole payloads

_STX = 0xFD
_SP_ID, _SP_EXTRA = SET_ACTUATOR_CONTROL_TARGET.id, SET_ACTUATOR_CONTROL_TARGET.crc_extra
_SP_SIZE = SET_ACTUATOR_CONTROL_TARGET.unpacker.size  # 43: <Q8fBBB
_ATT_ID, _ATT_EXTRA = ATTITUDE.id, ATTITUDE.crc_extra
_LPOS_ID, _LPOS_EXTRA = LOCAL_POSITION_NED.id, LOCAL_POSITION_NED.crc_extra


@njit(cache=True)
def _crc_step(crc, b):
    tmp = (b ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@njit(cache=True)
def crc16(buf, start, end, extra):
    """MAVLink's CRC-16/MCRF4XX of buf[start:end] followed by the byte `extra`."""
    crc = 0xFFFF
    for i in range(start, end):
        crc = _crc_step(crc, np.int64(buf[i]))
    return _crc_step(crc, np.int64(extra))


@njit(cache=True)
def _payload_byte(rx, plen, j):
    """Byte j of the payload, zero past its (truncated) end."""
    return np.int64(rx[10 + j]) if j < plen else np.int64(0)


@njit(cache=True)
def _u32(rx, plen, j):
    return (_payload_byte(rx, plen, j) | (_payload_byte(rx, plen, j + 1) << 8)
            | (_payload_byte(rx, plen, j + 2) << 16) | (_payload_byte(rx, plen, j + 3) << 24))


@njit(cache=True)
def _frame(tx, at, msgid, extra, seq, sysid, compid, boot_ms, words, first):
    """A MAVLink 2 frame of a <Iffffff payload (time, words[first:first+6]) at tx[at:];
    returns its length."""
    p = at + 10
    for b in range(4):
        tx[p + b] = (boot_ms >> (8 * b)) & 0xFF
    for i in range(6):
        w = np.int64(words[first + i])
        for b in range(4):
            tx[p + 4 + 4 * i + b] = (w >> (8 * b)) & 0xFF
    plen = 28
    while plen > 1 and tx[p + plen - 1] == 0:  # MAVLink 2: trailing zeros stripped, >= 1 byte
        plen -= 1
    tx[at] = _STX
    tx[at + 1] = plen
    tx[at + 2] = 0
    tx[at + 3] = 0
    tx[at + 4] = seq
    tx[at + 5] = sysid
    tx[at + 6] = compid
    tx[at + 7] = msgid & 0xFF
    tx[at + 8] = (msgid >> 8) & 0xFF
    tx[at + 9] = msgid >> 16
    crc = crc16(tx, at + 1, p + plen, extra)
    tx[p + plen] = crc & 0xFF
    tx[p + plen + 1] = crc >> 8
    return plen + 12


@njit(cache=True)
def lockstep_check(rx, n, iargs, words):
    """Whether lockstep_step would take the datagram rx[:n] (nothing changed either way):
    for a caller with work between the decision and the step (the disturbance channel's poll).
    ``words`` (uint32, 16) receives the controls' float32 bits."""
    return _accepts(rx, n, iargs, words)


@njit(cache=True)
def _accepts(rx, n, iargs, words):
    if n < 13 or rx[0] != _STX or rx[2] != 0 or rx[3] != 0:
        return False
    plen = np.int64(rx[1])
    if n != plen + 12 or plen > _SP_SIZE or plen == 0:
        return False
    if np.int64(rx[7]) | (np.int64(rx[8]) << 8) | (np.int64(rx[9]) << 16) != _SP_ID:
        return False
    if crc16(rx, 1, 10 + plen, _SP_EXTRA) != np.int64(rx[10 + plen]) | (
            np.int64(rx[11 + plen]) << 8):
        return False
    ts = _payload_byte(rx, plen, 41)
    tc = _payload_byte(rx, plen, 42)
    sysid, compid = iargs[I_RX_SYSID], iargs[I_RX_COMPID]
    if (ts != 0 and ts != sysid) or (ts == sysid and tc != 0 and tc != compid):
        return False  # another target: the general path notes it
    if _payload_byte(rx, plen, 40) != 0:  # group_mlx
        return False
    if _payload_byte(rx, plen, 7) >= 128:  # beyond int64: never the awaited stamp
        return False
    t_us = _u32(rx, plen, 0) | (_u32(rx, plen, 4) << 32)
    if t_us != iargs[I_TIME_US]:
        return False
    for i in range(8):
        words[i] = _u32(rx, plen, 8 + 4 * i)
    c = words.view(np.float32)
    for i in range(8):
        if not np.isfinite(c[i]):
            return False
    r, p, y, u = np.float64(c[0]), np.float64(c[1]), np.float64(c[2]), np.float64(c[3])
    # out of range (clamped): counted and logged by the general path
    return -1.0 <= r <= 1.0 and -1.0 <= p <= 1.0 and -1.0 <= y <= 1.0 and 0.0 <= u <= 1.0


@njit(cache=True)
def lockstep_step(rx, n, iargs, fargs, torque, x, rotor_cmd, applied, prm, work, meas, rows,
                  extra, table, tx, words, bat):
    """See the module docstring. ``torque``: the core's held torque (written), ``words``: a
    uint32 scratch of 16 (the controls, then the measurement's float32 bits)."""
    if not _accepts(rx, n, iargs, words):
        return 0
    c = words.view(np.float32)
    r, p, y, u = np.float64(c[0]), np.float64(c[1]), np.float64(c[2]), np.float64(c[3])
    # actuation.wrench_floats (FRD -> FLU) and VehicleCore.submit_setpoint's hold
    thrust = u * fargs[F_THRUST_MAX]
    torque[0] = r * fargs[F_TORQUE_MAX_R]
    torque[1] = -(p * fargs[F_TORQUE_MAX_P])
    torque[2] = -(y * fargs[F_TORQUE_MAX_Y])
    fargs[F_THRUST] = thrust
    n_clamped, on_ground = held_step(thrust, torque[0], torque[1], torque[2], x, rotor_cmd,
                                     applied, prm, fargs[F_H], fargs[F_T0], rows, extra, table,
                                     work, meas, iargs[I_PARTIAL] != 0, c)
    iargs[I_CLAMPED] = n_clamped
    iargs[I_ON_GROUND] = 1 if on_ground else 0
    if iargs[I_BATTERY] != 0:
        battery_step(bat, x[13:17] if iargs[I_LAG] != 0 else rotor_cmd)
    seq, boot = iargs[I_SEQ], iargs[I_BOOT_MS]
    txs, txc = iargs[I_TX_SYSID], iargs[I_TX_COMPID]
    a = _frame(tx, 0, _ATT_ID, _ATT_EXTRA, seq, txs, txc, boot, words, 0)
    return a + _frame(tx, a, _LPOS_ID, _LPOS_EXTRA, (seq + 1) % 256, txs, txc, boot, words, 6)
