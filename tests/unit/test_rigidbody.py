"""Rigid-body plant: hover, free fall, conservation laws, ground contact, mixer, signs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadsto_sitl import frames
from quadsto_sitl.params import Airframe
from quadsto_sitl.rigidbody import RigidBodyPlant, mix, pack_params, wrench_from_rotors

AF = Airframe()


def run(plant: RigidBodyPlant, seconds: float, dt: float = 0.004, sub: int = 4, dist=None):
    for _ in range(int(round(seconds / dt))):
        plant.advance(dt, sub, dist)


def test_hover_keeps_position():
    p = RigidBodyPlant(AF)
    p.reset(position_m=(1.0, -2.0, 5.0), yaw_rad=0.3)
    applied = p.set_command(AF.hover_thrust_n, (0.0, 0.0, 0.0))
    assert applied[0] == pytest.approx(AF.hover_thrust_n)
    run(p, 2.0)
    m = p.measurement()
    np.testing.assert_allclose(m.position_m, [1.0, -2.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(m.velocity_mps, 0.0, atol=1e-9)
    assert m.euler_rad[2] == pytest.approx(0.3, abs=1e-12)
    assert p.time_s == pytest.approx(2.0)


def test_free_fall_until_ground():
    p = RigidBodyPlant(AF)
    p.reset(position_m=(0.0, 0.0, 20.0))
    p.set_command(0.0, (0.0, 0.0, 0.0))
    t = 0.0
    for _ in range(250):  # 1 s
        p.advance(0.004, 4)
        t += 0.004
    assert p.x[2] == pytest.approx(20.0 - 0.5 * AF.gravity_mps2 * t * t, abs=1e-9)
    assert p.x[5] == pytest.approx(-AF.gravity_mps2 * t, abs=1e-9)
    run(p, 2.0)  # reaches the ground (~2.02 s total) and stays there
    assert p.x[2] == 0.0 and p.on_ground
    np.testing.assert_array_equal(p.x[3:6], 0.0)


def test_ground_rest_no_sinking_no_sliding():
    p = RigidBodyPlant(AF)
    p.reset()
    # Tilting torque and sub-hover thrust on the ground: it must not sink, tip or slide.
    p.set_command(0.8 * AF.hover_thrust_n, (0.5, -0.3, 0.1))
    for _ in range(500):
        p.advance(0.004, 4)
        assert p.x[2] == 0.0
    np.testing.assert_array_equal(p.x[0:6], 0.0)
    np.testing.assert_allclose(p.measurement().euler_rad[:2], 0.0, atol=1e-15)
    assert p.on_ground


def test_lift_off_and_land():
    p = RigidBodyPlant(AF)
    p.reset()
    p.set_command(1.2 * AF.hover_thrust_n, (0.0, 0.0, 0.0))
    run(p, 1.0)
    assert p.x[2] == pytest.approx(0.5 * 0.2 * AF.gravity_mps2 * 1.0, rel=1e-6)
    assert not p.on_ground
    p.set_command(0.5 * AF.hover_thrust_n, (0.0, 0.0, 0.0))
    run(p, 3.0)
    assert p.on_ground and p.x[2] == 0.0 and p.x[5] == 0.0


def test_torque_free_spin_conserves_energy_and_momentum():
    af = dataclasses.replace(AF, ixx_kgm2=0.01, iyy_kgm2=0.02, izz_kgm2=0.03)
    p = RigidBodyPlant(af)
    p.reset(position_m=(0.0, 0.0, 1e6))  # far above the ground
    p.x[10:13] = (1.0, 0.2, -0.7)  # near the intermediate axis: strongly non-trivial motion
    j = np.array([af.ixx_kgm2, af.iyy_kgm2, af.izz_kgm2])

    def invariants():  # kinetic energy; angular momentum in the world frame
        w = p.x[10:13]
        r = frames.rotation_zyx(*p.measurement().euler_rad)
        return 0.5 * np.sum(j * w * w), r @ (j * w)

    e0, h0 = invariants()
    p.set_command(0.0, (0.0, 0.0, 0.0))
    run(p, 5.0, dt=0.004, sub=4)
    e1, h1 = invariants()
    assert e1 == pytest.approx(e0, rel=1e-7)
    np.testing.assert_allclose(h1, h0, rtol=0, atol=1e-7 * np.linalg.norm(h0))
    # The body rates did change (gyroscopic coupling is active).
    assert abs(p.x[10] - 1.0) > 1e-2
    assert np.linalg.norm(p.x[6:10]) == pytest.approx(1.0, abs=1e-12)


def test_rotor_gyroscopic_term_changes_spin():
    af = dataclasses.replace(AF, rotor_inertia_kgm2=1e-4)
    a, b = RigidBodyPlant(af), RigidBodyPlant(AF)
    for p in (a, b):
        p.reset(position_m=(0.0, 0.0, 100.0))
        p.x[10] = 0.5  # rolling; unequal rotor speeds (yaw torque) give a net rotor momentum
        p.set_command(AF.hover_thrust_n, (0.0, 0.0, 0.2))
        run(p, 0.2)
    assert abs(a.x[11] - b.x[11]) > 1e-4  # pitch rate coupled in through w x h_rotor


def test_mixer_round_trip_and_layout():
    prm = pack_params(AF)
    f = np.zeros(4)
    w = np.zeros(4)
    n = mix(14.0, 0.3, -0.2, 0.05, prm, f, w)
    assert n == 0
    np.testing.assert_allclose(w, [14.0, 0.3, -0.2, 0.05], atol=1e-12)
    # Layout: tau_x = l(f2 - f4), tau_y = l(f3 - f1), tau_z = c(f1 + f3 - f2 - f4).
    el, c = AF.arm_length_m, AF.yaw_moment_per_thrust_m
    assert w[1] == pytest.approx(el * (f[1] - f[3]))
    assert w[2] == pytest.approx(el * (f[2] - f[0]))
    assert w[3] == pytest.approx(c * (f[0] + f[2] - f[1] - f[3]))
    g = np.array([1.0, 2.0, 3.0, 4.0])
    wrench_from_rotors(g, prm, w)
    mix(w[0], w[1], w[2], w[3], prm, f, w)
    np.testing.assert_allclose(f, g, atol=1e-12)


def test_mixer_clamps_and_reports_applied():
    prm = pack_params(AF)
    f = np.zeros(4)
    w = np.zeros(4)
    assert mix(100.0, 0.0, 0.0, 0.0, prm, f, w) == 4
    np.testing.assert_array_equal(f, AF.max_rotor_thrust_n)
    assert w[0] == pytest.approx(AF.max_thrust_n)
    assert mix(-5.0, 0.0, 0.0, 0.0, prm, f, w) == 4
    np.testing.assert_array_equal(f, 0.0)
    # Large roll torque at hover thrust: rotor 4 floors at 0, rotor 2 gets less torque than asked.
    n = mix(AF.hover_thrust_n, 20.0, 0.0, 0.0, prm, f, w)
    assert n == 2 and f[3] == 0.0 and f[1] == AF.max_rotor_thrust_n
    assert w[1] == pytest.approx(AF.arm_length_m * AF.max_rotor_thrust_n)
    assert mix(float("nan"), 0.0, 0.0, 0.0, prm, f, w) == 4 and np.all(f == 0.0)


def test_signs_roll_pitch_yaw_torque():
    for axis, idx in ((0, 0), (1, 1), (2, 2)):
        p = RigidBodyPlant(AF)
        p.reset(position_m=(0.0, 0.0, 50.0))
        tau = [0.0, 0.0, 0.0]
        tau[axis] = 0.01
        p.set_command(AF.hover_thrust_n, tau)
        run(p, 0.2)
        e = p.measurement().euler_rad
        assert e[idx] > 1e-3, (axis, e)
        assert all(abs(e[j]) < 1e-9 for j in range(3) if j != idx)
    # Positive roll (right wing down) with thrust drifts to -y paper (west negative) = east.
    p = RigidBodyPlant(AF)
    p.reset(position_m=(0.0, 0.0, 50.0))
    p.set_command(AF.hover_thrust_n, (0.01, 0.0, 0.0))
    run(p, 1.0)
    assert p.x[1] < -1e-3
    ned = frames.vec_ned_from_paper(p.x[0:3])
    assert ned[1] > 1e-3  # east
    # Positive paper pitch (about +y = left: nose DOWN) with thrust drifts north (+x);
    # in NED that is a negative pitch, as MAVLink shows a nose-down attitude.
    p.reset(position_m=(0.0, 0.0, 50.0))
    p.set_command(AF.hover_thrust_n, (0.0, 0.01, 0.0))
    run(p, 1.0)
    assert p.x[0] > 1e-3
    assert frames.euler_ned_from_paper(*p.measurement().euler_rad)[1] < 0.0


def test_disturbance_inputs():
    p = RigidBodyPlant(AF)
    d = np.zeros(12)
    d[5] = 1.0  # +1 m/s^2 world z acceleration
    d[6] = AF.mass_kg * 2.0  # 2 m/s^2 along +x via a world force
    d[9] = AF.ixx_kgm2 * 3.0  # body torque giving 3 rad/s^2 roll
    d[1] = 4.0  # 4 rad/s^2 pitch acceleration
    p.reset(position_m=(0.0, 0.0, 100.0))
    p.set_command(AF.hover_thrust_n, (0.0, 0.0, 0.0))
    p.advance(0.01, 10, d)
    assert p.x[5] == pytest.approx(0.01, rel=1e-6)
    assert p.x[3] == pytest.approx(0.02, rel=1e-3)
    assert p.x[10] == pytest.approx(0.03, rel=1e-3)
    assert p.x[11] == pytest.approx(0.04, rel=1e-3)
    # Callable and per-sub-step rows are evaluated at each sub-step start time.
    seen = []
    p.advance(0.004, 4, lambda t, out: seen.append(round(t, 9)))
    assert seen == [0.01, 0.011, 0.012, 0.013]
    with pytest.raises(ValueError):
        p.advance(0.004, 4, np.zeros(5))


def test_motor_lag_first_order():
    af = dataclasses.replace(AF, motor_time_constant_s=0.05)
    p = RigidBodyPlant(af)
    p.reset(position_m=(0.0, 0.0, 10.0))
    p.set_command(AF.hover_thrust_n, (0.0, 0.0, 0.0))
    p.advance(0.05, 50)
    expected = AF.hover_thrust_n / 4 * (1 - math.exp(-1.0))
    np.testing.assert_allclose(p.rotor_thrusts_n, expected, rtol=1e-6)


def test_measurement_matches_frames_module():
    p = RigidBodyPlant(AF)
    phi, theta, psi = 0.3, -0.2, 2.5
    p.x[6:10] = frames.quaternion_from_euler(phi, theta, psi)
    p.x[10:13] = (0.1, -0.4, 0.7)
    m = p.measurement()
    np.testing.assert_allclose(m.euler_rad, (phi, theta, psi), atol=1e-12)
    np.testing.assert_allclose(
        m.euler_rates_radps, frames.euler_rates_from_body_rates(phi, theta, 0.1, -0.4, 0.7),
        atol=1e-12)


def test_disturbance_table_from_the_schema_module():
    from quadsto_sitl.disturbances import case3_set
    table = case3_set(amplitudes=(0.0, 0.0, 0.0, 0.0, 0.0, 0.5)).table  # 0.5 sin(t) on z
    a, b = RigidBodyPlant(AF), RigidBodyPlant(AF)
    for p in (a, b):
        p.reset(position_m=(0.0, 0.0, 10.0))
        p.set_command(AF.hover_thrust_n, (0.0, 0.0, 0.0))
    for k in range(500):  # 2 s, control 4 ms, 4 sub-steps
        a.advance(0.004, 4, t0_s=k * 0.004, table=table)
        b.advance(0.004, 4, t0_s=k * 0.004,
                  disturbance=lambda t, out: (out.fill(0.0), out.__setitem__(5, 0.5 * math.sin(t))))
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
    # z'' = 0.5 sin t from rest: vz = 0.5 (1 - cos t), up to the zero-order hold of the
    # disturbance over each 1 ms sub-step (a lag of h/2: 0.5 sin(2) h/2 ~ 2.3e-4).
    assert a.x[5] == pytest.approx(0.5 * (1 - math.cos(2.0)) - 0.5 * math.sin(2.0) * 5e-4,
                                   abs=2e-6)
