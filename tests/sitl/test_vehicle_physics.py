"""The vehicle process's physics and clock as a controller sees them over MAVLink."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.params import Airframe  # noqa: E402
from vehicle.core import CoreConfig, VehicleCore  # noqa: E402
from vehicle.launch import Peer, drive_lockstep, launch_vehicle, setpoint_message  # noqa: E402
from vehicle.params_table import ParamTable, default_specs  # noqa: E402

pytestmark = pytest.mark.sitl
AF = Airframe()
HOVER = AF.hover_thrust_n / AF.max_thrust_n
G = AF.gravity_mps2


def arm(peer, v):
    peer.send_to(v.offboard_addr, mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0,
                                                                       0, 0, 0))
    ack = peer.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 400)
    assert ack is not None and ack.result == 0


@pytest.fixture
def peers():
    with Peer() as gcs, Peer() as ctl:
        yield gcs, ctl


def test_thrust_above_hover_climbs(peers):
    gcs, ctl = peers
    with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
        arm(ctl, v)
        steps = drive_lockstep(ctl, v.offboard_addr, 251, (0.0, 0.0, 0.0, 1.2 * HOVER))
        z = [lpn.z for _, lpn in steps]
        assert z[0] == 0.0
        assert all(b <= a for a, b in zip(z, z[1:]))  # monotonically more negative
        t = 1.0  # 250 steps of 4 ms
        assert z[-1] == pytest.approx(-0.5 * 0.2 * G * t * t, rel=1e-4)
        assert steps[-1][1].vz == pytest.approx(-0.2 * G * t, rel=1e-4)
        assert steps[-1][1].time_boot_ms == 1000


def test_positive_roll_torque_rolls_right_and_drifts_east(peers):
    gcs, ctl = peers
    with launch_vehicle("--initial-altitude-m", "20", gcs_target=gcs.port,
                        offboard_target=ctl.port) as v:
        arm(ctl, v)

        def law(k, att, lpn):  # a short positive roll torque, then hold thrust
            roll_cmd = 0.002 if k < 25 else 0.0
            return (roll_cmd, 0.0, 0.0, HOVER / max(math.cos(att.roll), 0.5))
        steps = drive_lockstep(ctl, v.offboard_addr, 300, law)
        att, lpn = steps[-1]
        assert steps[30][0].roll > 0.0 and att.roll > 0.0  # right wing down
        assert att.rollspeed > 0.0
        assert lpn.y > 0.01 and lpn.vy > 0.0  # east in NED
        assert abs(lpn.x) < 1e-6 and abs(att.pitch) < 1e-6 and abs(att.yaw) < 1e-6


def test_free_fall_when_disarmed_in_the_air_then_ground(peers):
    gcs, ctl = peers
    with launch_vehicle("--initial-altitude-m", "5", gcs_target=gcs.port,
                        offboard_target=ctl.port) as v:
        # Never armed: setpoints only tick the lockstep clock, the rotors stay off.
        steps = drive_lockstep(ctl, v.offboard_addr, 400, (0.0, 0.0, 0.0, 1.0))
        z = np.array([lpn.z for _, lpn in steps])
        t = np.arange(400) * 0.004
        fall = t < math.sqrt(2 * 5.0 / G) - 0.01
        np.testing.assert_allclose(z[fall], -5.0 + 0.5 * G * t[fall] ** 2, atol=1e-5)
        assert z[-1] == 0.0 and steps[-1][1].vz == 0.0  # on the ground, not below it
        assert z.max() <= 0.0
        ext = gcs.recv("EXTENDED_SYS_STATE", 3.0,
                       cond=lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
        assert ext is not None


def test_ground_holds_a_vehicle_below_hover_thrust(peers):
    gcs, ctl = peers
    with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
        arm(ctl, v)
        steps = drive_lockstep(ctl, v.offboard_addr, 200, (0.05, -0.05, 0.1, 0.9 * HOVER))
        for att, lpn in steps:
            assert (lpn.x, lpn.y, lpn.z, lpn.vz) == (0.0, 0.0, 0.0, 0.0)
            assert (att.roll, att.pitch) == (0.0, 0.0)
        act = gcs.recv("ACTUATOR_CONTROL_TARGET", 3.0, cond=lambda m: m.controls[3] > 0)
        assert act.controls[3] == pytest.approx(0.9 * HOVER, rel=1e-5)


@pytest.mark.parametrize("action", ["land", "disarm"])
def test_failsafe_on_setpoint_loss_lockstep(peers, action):
    gcs, ctl = peers
    with launch_vehicle("--initial-altitude-m", "2", "--setpoint-timeout-s", "0.2",
                        "--failsafe", action, gcs_target=gcs.port,
                        offboard_target=ctl.port) as v:
        arm(ctl, v)
        drive_lockstep(ctl, v.offboard_addr, 20, (0.0, 0.0, 0.0, HOVER))
        # The controller goes bad: its replies tick the clock but are rejected (NaN).
        steps = drive_lockstep(ctl, v.offboard_addr, 250, (0.0, 0.0, 0.0, math.nan))
        st = gcs.seen_or_recv("STATUSTEXT", 3.0, cond=lambda m: "Failsafe" in m.text)
        assert st is not None and st.severity == mavlink.MAV_SEVERITY_CRITICAL
        hb = gcs.recv("HEARTBEAT", 3.0)
        assert hb.system_status == mavlink.MAV_STATE_CRITICAL
        if action == "land":
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert hb.custom_mode == (4 << 16) | (6 << 24)  # PX4 AUTO.LAND
            vz = steps[-1][1].vz
            assert 0.2 < vz < 1.5  # descending (NED down) under the built-in lander
        else:
            assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # Valid setpoints are ignored until an explicit re-arm.
        before = drive_lockstep(ctl, v.offboard_addr, 30, (0.0, 0.0, 0.0, 1.0))
        # Full thrust ignored: still descending (land) / fallen and resting (disarm).
        assert before[-1][1].vz > 0.0 if action == "land" else \
            (before[-1][1].z, before[-1][1].vz) == (0.0, 0.0)
        arm(ctl, v)
        after = drive_lockstep(ctl, v.offboard_addr, 60, (0.0, 0.0, 0.0, 1.0))
        assert after[-1][1].vz < 0.0  # climbing now
        hb = gcs.recv("HEARTBEAT", 3.0, cond=lambda m: m.system_status == 4)
        assert hb is not None


def test_failsafe_realtime_by_simulated_time(peers):
    gcs, ctl = peers
    with launch_vehicle("--clock", "realtime", "--speed-factor", "4", "--initial-altitude-m",
                        "1", "--setpoint-timeout-s", "1.0", gcs_target=gcs.port,
                        offboard_target=ctl.port) as v:
        arm(ctl, v)
        # One setpoint puts it under external control (OFFBOARD), then the controller is gone.
        ctl.send_to(v.offboard_addr, setpoint_message(0, (0.0, 0.0, 0.0, HOVER)))
        st = gcs.seen_or_recv("STATUSTEXT", 5.0, cond=lambda m: "Failsafe" in m.text)
        assert st is not None  # 1 s of sim time at 4x: ~0.25 s of wall time
        ctl.drain()
        att = ctl.recv("ATTITUDE", 2.0)
        assert att.time_boot_ms >= 1000


def test_realtime_mode_runs_without_a_controller(peers):
    gcs, ctl = peers
    with launch_vehicle("--clock", "realtime", "--speed-factor", "2", gcs_target=gcs.port,
                        offboard_target=ctl.port) as v:
        ctl.drain()
        t0 = time.monotonic()
        msgs = ctl.collect(1.0, "ATTITUDE")
        wall = time.monotonic() - t0
        # 4 ms steps at 2x: ~500 ATTITUDE/s; sim time advances ~2x the wall time. Generous
        # bounds (a loaded machine drops late steps rather than bursting): not a timing test.
        assert 100 <= len(msgs) <= 700, len(msgs)
        sim = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0
        assert 0.5 * wall <= sim <= 3.0 * wall, (sim, wall)
        steps = sorted({m.time_boot_ms for m in msgs})
        assert all(s % 4 == 0 for s in steps)


def _flight(seed: int):
    """A lockstep flight with noise and a telemetry-dependent controller; returns raw payloads."""
    def law(k, att, lpn):
        return (-0.01 * att.roll, 0.0, 0.001, HOVER * (1.0 + 0.5 * (-1.0 - lpn.z) - 0.2 * lpn.vz))
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle("--seed", str(seed), "--noise-attitude-rad", "0.002",
                            "--noise-position-m", "0.01", "--noise-velocity-mps", "0.01",
                            gcs_target=gcs.port, offboard_target=ctl.port) as v:
            arm(ctl, v)
            steps = drive_lockstep(ctl, v.offboard_addr, 400, law)
    return [(wire_payload(a), wire_payload(b)) for a, b in steps], law


def wire_payload(msg) -> bytes:
    """The MAVLink 2 payload bytes as sent (frame minus 10-byte header and CRC, unsigned)."""
    buf = bytes(msg.get_msgbuf())
    return buf[10:10 + buf[1]]


def test_lockstep_is_deterministic_and_mirrored_offline():
    run1, law = _flight(7)
    run2, _ = _flight(7)
    assert run1 == run2  # identical telemetry bytes, step for step
    run3, _ = _flight(8)
    assert run3 != run1
    # The same steps driven through VehicleCore in-process give the same numbers.
    cfg = CoreConfig(noise_seed=7, noise_attitude_rad=0.002, noise_position_m=0.01,
                     noise_velocity_mps=0.01)
    core = VehicleCore(AF, cfg, ParamTable(default_specs(AF, 1, 4, 1000)))
    core.arm()
    for k, (att_b, lpn_b) in enumerate(run1):
        t = core.telemetry()
        att = mavlink.MAVLink_attitude_message(t.time_boot_ms, *t.attitude)
        lpn = mavlink.MAVLink_local_position_ned_message(t.time_boot_ms, *t.local_ned)
        att.pack(mavlink.MAVLink(None, 1, 1))
        lpn.pack(mavlink.MAVLink(None, 1, 1))
        assert (wire_payload(att), wire_payload(lpn)) == (att_b, lpn_b), k
        c = np.array(law(k, att, lpn), dtype=np.float32)  # float32 as the setpoint carries it
        core.submit_setpoint([float(x) for x in c])
        core.step()


def test_setpoint_with_wrong_stamp_does_not_advance(peers):
    gcs, ctl = peers
    with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
        drive_lockstep(ctl, v.offboard_addr, 10)
        for stamp in (0, 4000, 123, 80_000):  # stale, stale, odd, future
            ctl.send_to(v.offboard_addr, setpoint_message(stamp, (0, 0, 0, 0)))
        ctl.drain()
        # the waiting step (40 ms) twice: its publication may still have been on the way at the
        # drain, the second is a re-send (every 0.25 s), made after the four were handled
        first = ctl.recv("ATTITUDE", 2.0)
        resent = ctl.recv("ATTITUDE", 2.0)
        assert first.time_boot_ms == resent.time_boot_ms == 40
        stats = v.stop()
        assert stats["counters"]["setpoint_stale"] == 4 and stats["steps"] == 10
