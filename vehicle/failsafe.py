"""The vehicle's built-in stabiliser: the failsafe lander and SET_ATTITUDE_TARGET's attitude loop.

``land_command`` levels the attitude and descends at a set rate (after setpoint loss with the
"land" action); ``attitude_command`` holds an attitude (or body rates) with a collective thrust
(OFFBOARD attitude setpoints). Both read the true (noise-free) state, as an autopilot's
estimator would after convergence. Paper frame (z up, body FLU).
"""

from __future__ import annotations

import math

import numpy as np

from quadsto_sitl.params import Airframe

KP_ATT = 25.0   # 1/s^2  (attitude loop: w_n = 5 rad/s, critically damped)
KD_ATT = 10.0   # 1/s
K_VZ = 2.0      # 1/s    (vertical-speed loop)
MIN_TILT_COS = 0.5


def land_command(meas: np.ndarray, airframe: Airframe, descent_mps: float
                 ) -> tuple[float, np.ndarray]:
    """(thrust_n, torque_flu_nm) from a 15-value paper measurement (see rigidbody.measure)."""
    phi, theta = meas[0], meas[1]
    vz = meas[14]
    az = K_VZ * (-descent_mps - vz)
    tilt = max(math.cos(phi) * math.cos(theta), MIN_TILT_COS)
    thrust = airframe.mass_kg * (airframe.gravity_mps2 + az) / tilt
    return attitude_command(meas, airframe, thrust, (0.0, 0.0, meas[2]))  # level, yaw held


def attitude_command(meas: np.ndarray, airframe: Airframe, thrust_n: float,
                     attitude_rad=None, rates_flu=None) -> tuple[float, np.ndarray]:
    """(thrust_n, torque_flu_nm) tracking attitude (phi, theta, psi; paper) or body rates."""
    i = np.array([airframe.ixx_kgm2, airframe.iyy_kgm2, airframe.izz_kgm2])
    rates = np.asarray(meas[6:9], dtype=np.float64)
    if attitude_rad is not None:
        err = np.array([attitude_rad[0] - meas[0], attitude_rad[1] - meas[1],
                        math.remainder(attitude_rad[2] - meas[2], 2 * math.pi)])
        torque = i * (KP_ATT * err - KD_ATT * rates)
    else:
        torque = i * (KD_ATT * (np.asarray(rates_flu, dtype=np.float64) - rates))
    return float(thrust_n), torque
