"""Frames: paper z-up <-> MAVLink NED/FRD, with physical sign checks."""

import math

import numpy as np
import pytest

from quadsto_sitl import frames
from quadsto_sitl.model import reduced_rhs
from quadsto_sitl.params import load_airframe

AP = load_airframe().as_array()


def _integrate(u, t_end=0.5, dt=1e-3):
    x = np.zeros(12)
    dx = np.empty(12)
    for _ in range(int(t_end / dt)):
        uu = u.copy()
        # physical thrust direction from the current attitude
        phi, theta, psi = x[0], x[2], x[4]
        uu[4] = math.sin(psi) * math.sin(phi) + math.cos(psi) * math.sin(theta) * math.cos(phi)
        uu[5] = -math.cos(psi) * math.sin(phi) + math.sin(psi) * math.sin(theta) * math.cos(phi)
        reduced_rhs(x, uu, np.zeros(6), AP, dx)
        x += dt * dx
    return x


def test_positive_roll_torque_rolls_right_and_drifts_east():
    hover = AP[0] * AP[1]
    x = _integrate(np.array([hover, 1e-3, 0, 0, 0, 0]))
    roll, pitch, yaw = frames.euler_ned_from_paper(x[0], x[2], x[4])
    pos_ned = frames.vec_ned_from_paper([x[6], x[8], x[10]])
    assert roll > 0.01
    assert pos_ned[1] > 1e-4  # east


def test_climbing_makes_ned_z_negative():
    x = _integrate(np.array([AP[0] * AP[1] * 1.2, 0, 0, 0, 0, 0]))
    assert x[10] > 0
    assert frames.vec_ned_from_paper([x[6], x[8], x[10]])[2] < 0


def test_positive_paper_yaw_is_counterclockwise_so_ned_yaw_negative():
    x = _integrate(np.array([AP[0] * AP[1], 0, 0, 1e-3, 0, 0]))
    assert x[4] > 0
    assert frames.euler_ned_from_paper(x[0], x[2], x[4])[2] < 0


def test_positive_pitch_torque_in_frd_noses_up_and_flies_backwards():
    # FRD pitch-up torque = negative paper (FLU) pitch torque.
    tau_flu = frames.body_flu_from_frd([0.0, 1e-3, 0.0])
    x = _integrate(np.array([AP[0] * AP[1], 0, tau_flu[1], 0, 0, 0]))
    _, pitch, _ = frames.euler_ned_from_paper(x[0], x[2], x[4])
    assert pitch > 0.01
    assert frames.vec_ned_from_paper([x[6], x[8], x[10]])[0] < 0  # north component negative


@pytest.mark.parametrize("angles", [(0.1, 0.2, 0.3), (-0.4, 0.3, -2.5), (0.0, 0.0, 3.0)])
def test_rotation_conjugation_matches_euler_map(angles):
    d = np.diag([1.0, -1.0, -1.0])
    r_paper = frames.rotation_zyx(*angles)
    r_ned = frames.rotation_zyx(*frames.euler_ned_from_paper(*angles))
    np.testing.assert_allclose(r_ned, d @ r_paper @ d, atol=1e-12)
    np.testing.assert_allclose(frames.euler_from_rotation(r_paper), angles, atol=1e-12)


def test_round_trips_and_quaternion():
    v = np.array([1.0, 2.0, -3.0])
    np.testing.assert_allclose(frames.vec_paper_from_ned(frames.vec_ned_from_paper(v)), v)
    e = frames.euler_paper_from_ned(*frames.euler_ned_from_paper(0.1, -0.2, 0.3))
    np.testing.assert_allclose(e, (0.1, -0.2, 0.3), atol=1e-15)
    w, x, y, z = frames.quaternion_from_euler(0.1, 0.2, 0.3)
    assert abs(w * w + x * x + y * y + z * z - 1) < 1e-12
    # quaternion -> matrix equals the Euler matrix
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(r, frames.rotation_zyx(0.1, 0.2, 0.3), atol=1e-12)


def test_euler_and_body_rates_are_inverse_and_wrap():
    p = frames.body_rates_from_euler_rates(0.2, -0.3, *frames.euler_rates_from_body_rates(0.2, -0.3, 0.5, -1.0, 2.0))
    np.testing.assert_allclose(p, (0.5, -1.0, 2.0), atol=1e-12)
    assert frames.wrap_pi(math.pi) == pytest.approx(-math.pi)
    assert frames.wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert frames.unwrap_near(-3.1, 3.1) == pytest.approx(2 * math.pi - 3.1)
