"""The vehicle's built-in failsafe lander: level the attitude, descend at a set rate.

Used only after setpoint loss with the "land" action. It reads the true (noise-free) state, as
an autopilot's estimator would after convergence. Paper frame (z up, body FLU).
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
    p, q, r = meas[6], meas[7], meas[8]
    vz = meas[14]
    az = K_VZ * (-descent_mps - vz)
    tilt = max(math.cos(phi) * math.cos(theta), MIN_TILT_COS)
    thrust = airframe.mass_kg * (airframe.gravity_mps2 + az) / tilt
    torque = np.array([
        airframe.ixx_kgm2 * (-KP_ATT * phi - KD_ATT * p),
        airframe.iyy_kgm2 * (-KP_ATT * theta - KD_ATT * q),
        airframe.izz_kgm2 * (-KD_ATT * r),
    ])
    return thrust, torque
