"""Vehicle command-line options: instance numbering, sensors, airframe, home, config defaults."""

from __future__ import annotations

import math
import os

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.params import ConfigError  # noqa: E402
from vehicle.cli import build_parser, config_from_args  # noqa: E402
from quadsto_sitl.mavwire.address import parse_address  # noqa: E402
from vehicle.config import VehicleConfig  # noqa: E402
from vehicle.launch import Peer, drive_lockstep, launch_vehicle  # noqa: E402


def test_instance_defaults_follow_px4_sitl():
    cfg = config_from_args(build_parser().parse_args(["--instance", "2"]))
    assert cfg.sysid == 3
    assert cfg.resolved() == (("127.0.0.1", 18572), ("127.0.0.1", 14550),
                              ("127.0.0.1", 14582), ("127.0.0.1", 14542))
    cfg = config_from_args(build_parser().parse_args(
        ["--gcs-bind", "0.0.0.0:0", "--offboard-target", "10.0.0.5:15000", "--home",
         "10,20,30", "--failsafe", "disarm"]))
    assert cfg.resolved()[0] == ("0.0.0.0", 0) and cfg.resolved()[3] == ("10.0.0.5", 15000)
    assert (cfg.home.lat_deg, cfg.home.lon_deg, cfg.home.alt_m) == (10.0, 20.0, 30.0)
    assert parse_address("14550") == ("127.0.0.1", 14550)
    for bad in ("host:99999", "host:x"):
        with pytest.raises(ConfigError):
            parse_address(bad)
    with pytest.raises(ConfigError):
        VehicleConfig(speed_factor=0.0)
    with pytest.raises(ConfigError):
        config_from_args(build_parser().parse_args(["--home", "100,0,0"]))


@pytest.mark.sitl
def test_instance_sets_sysid_and_partial_sensors_send_nan():
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle("--instance", "3", "--sensors", "partial", gcs_target=gcs.port,
                            offboard_target=ctl.port) as v:
            assert v.ready["sysid"] == 4
            hb = gcs.recv("HEARTBEAT", 3.0)
            assert hb.get_srcSystem() == 4 and hb.get_srcComponent() == 1
            steps = drive_lockstep(ctl, v.offboard_addr, 5, target_system=4)
            att, lpn = steps[-1]
            assert all(math.isnan(x) for x in (att.rollspeed, att.pitchspeed, att.yawspeed,
                                               lpn.vx, lpn.vy, lpn.vz))
            assert (att.roll, lpn.z) == (0.0, 0.0)
            ss = gcs.recv("SYS_STATUS", 3.0)
            assert not ss.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            gpi = gcs.recv("GLOBAL_POSITION_INT", 3.0)
            assert (gpi.vx, gpi.vy, gpi.vz) == (0, 0, 0)
            # Commands for sysid 1 are not for this vehicle.
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_command_long_message(
                1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            assert gcs.recv("COMMAND_ACK", 1.0) is None
            stats = v.stop()
    assert stats["counters"]["other_target"] == 1


@pytest.mark.sitl
def test_airframe_toml_and_home(tmp_path):
    toml = tmp_path / "heavy.toml"
    toml.write_text("[airframe]\nmass_kg = 2.0\nmax_rotor_thrust_n = 10.0\n")
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle("--airframe", str(toml), "--home=-33.5,151.25,100",
                            "--initial-altitude-m", "7", gcs_target=gcs.port,
                            offboard_target=ctl.port) as v:
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_request_read_message(
                1, 1, b"QS_MASS_KG", -1))
            assert gcs.recv("PARAM_VALUE", 3.0).param_value == 2.0
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_request_read_message(
                1, 1, b"QS_THR_MAX_N", -1))
            assert gcs.recv("PARAM_VALUE", 3.0).param_value == 40.0
            gcs.drain()
            gpi = gcs.recv("GLOBAL_POSITION_INT", 3.0)
            assert gpi.lat == -335000000 and gpi.lon == 1512500000
            assert gpi.alt == 107000 and gpi.relative_alt == 7000
            home = gcs.recv("HOME_POSITION", 5.0)
            assert home.latitude == -335000000 and home.altitude == 100000
            # Hover of the heavier airframe: 2.0 * 9.81 / 40 N holds altitude when armed.
            ctl.send_to(v.offboard_addr, mavlink.MAVLink_command_long_message(
                1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            ctl.recv("COMMAND_ACK", 3.0)
            steps = drive_lockstep(ctl, v.offboard_addr, 100, (0, 0, 0, 2.0 * 9.81 / 40.0))
            assert steps[-1][1].z == pytest.approx(-7.0, abs=1e-5)
            gcs.drain()
            act = gcs.recv("ACTUATOR_CONTROL_TARGET", 3.0)
            # Stamped with the setpoint it came from: a whole step, before the current step.
            assert act.time_usec % 4000 == 0 and act.controls[3] == pytest.approx(0.4905)
