"""Frames: the paper's z-up world and body, and MAVLink's NED world and FRD body.

This is the only module that converts between them.

Paper frame (what every numeric module uses): world x north, y west, z up (NWU); body x
forward, y left, z up (FLU); Euler angles ZYX, R = Rz(psi) Ry(theta) Rx(phi). Its thrust
direction R e3 = [ux, uy, cos(theta)cos(phi)] is exactly the paper's eq. 19.

MAVLink frame: world NED, body FRD, ZYX Euler. The two are related by D = diag(1, -1, -1)
on both sides (R_ned = D R_paper D), so

    x, y, z        ->  x, -y, -z            (positions, velocities, forces)
    phi, theta, psi -> phi, -theta, -psi    (roll right-wing-down is positive in both)
    p, q, r         ->  p, -q, -r           (body rates, torques)

Physical checks (tests/unit/test_frames.py): positive roll torque raises ATTITUDE.roll and drifts the
vehicle east (+y NED); climbing makes NED z more negative; NED yaw is clockwise from above.
"""

from __future__ import annotations

import math

import numpy as np

_D = np.array([1.0, -1.0, -1.0])


def vec_ned_from_paper(v) -> np.ndarray:
    """World vector (position, velocity, force) NWU -> NED."""
    return np.asarray(v, dtype=np.float64) * _D


def vec_paper_from_ned(v) -> np.ndarray:
    """World vector NED -> NWU (the map is its own inverse)."""
    return np.asarray(v, dtype=np.float64) * _D


# Body vectors (rates, torques) use the same sign map FLU <-> FRD.
body_frd_from_flu = vec_ned_from_paper
body_flu_from_frd = vec_paper_from_ned


def euler_ned_from_paper(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) for MAVLink from the paper's (phi, theta, psi); yaw wrapped to [-pi, pi)."""
    return phi, -theta, wrap_pi(-psi)


def euler_paper_from_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return roll, -pitch, -yaw


def wrap_pi(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def unwrap_near(a: float, ref: float) -> float:
    """The angle equal to `a` modulo 2 pi that is nearest to `ref` (keeps yaw continuous)."""
    return ref + wrap_pi(a - ref)


def rotation_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-world rotation R = Rz(psi) Ry(theta) Rx(phi) (valid in either frame pair)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ])


def euler_from_rotation(r: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (phi, theta, psi) of a rotation matrix."""
    theta = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    phi = math.atan2(r[2, 1], r[2, 2])
    psi = math.atan2(r[1, 0], r[0, 0])
    return phi, theta, psi


def quaternion_from_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of the ZYX Euler angles, MAVLink's order and convention."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def body_rates_from_euler_rates(phi: float, theta: float, dphi: float, dtheta: float,
                                dpsi: float) -> tuple[float, float, float]:
    """Body angular rates (p, q, r) from ZYX Euler-angle rates (same frame convention)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return (dphi - st * dpsi,
            cf * dtheta + sf * ct * dpsi,
            -sf * dtheta + cf * ct * dpsi)


def euler_rates_from_body_rates(phi: float, theta: float, p: float, q: float,
                                r: float) -> tuple[float, float, float]:
    """ZYX Euler-angle rates from body rates; singular at theta = +-pi/2 (gimbal lock)."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return (p + sf * tt * q + cf * tt * r,
            cf * q - sf * r,
            (sf * q + cf * r) / ct)
