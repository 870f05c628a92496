"""vehicle.field_ranges is the one table, and what the vehicle answers when a field is out of
it: the handlers run on a real VehicleProcess (sockets on free loopback ports, never run),
flights in simulated time by stepping it as the loop does. Also issue 20's items 5 (the speed
flown) and 9 (the options) exactly as reproduced there."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from quadsto_sitl.errors import ConfigError
from quadsto_sitl.offboard.config import DaemonConfig
from vehicle import field_ranges as fr
from vehicle.handlers import Result
from vehicle.telemetry import Home, mavlink

from test_vehicle_handlers import proc  # noqa: F401  (the fixture: a VehicleProcess, not run)

HOME = Home()
R_EARTH = 6378137.0


def _cmd(p, command: int, *params: float):
    """(the ACK results, the STATUSTEXT texts) of one COMMAND_LONG handled by `p`."""
    ps = list(params) + [0.0] * (7 - len(params))
    out = p.dispatch(p, p.gcs, mavlink.MAVLink_command_long_message(1, 1, command, 0, *ps))
    return [m.result for m in out.replies if m.get_type() == "COMMAND_ACK"], \
        [t for _, t in out.statustexts]


def test_every_handled_command_has_its_fields_in_the_table(proc):
    assert set(proc.commands) <= set(fr.COMMANDS), set(proc.commands) - set(fr.COMMANDS)
    for spec in fr.COMMANDS.values():
        assert len(spec.params) == 4 and spec.position in ("none", "goto", "home", "takeoff")


@pytest.mark.parametrize("command, params, field", [
    (179, (0, 0, 0, 0, 1e38, HOME.lon_deg, HOME.alt_m), "latitude 1e+38"),
    (179, (0, 0, 0, 0, HOME.lat_deg, HOME.lon_deg, 1e38), "altitude 1e+38"),
    (179, (0, 0, 0, 0, 91, HOME.lon_deg, HOME.alt_m), "latitude 91"),
    (179, (0, 0, 0, 0, HOME.lat_deg + 0.2, HOME.lon_deg, HOME.alt_m), "22.3 km north of home"),
    (192, (-1, 1, 0, math.nan, math.inf, HOME.lon_deg, HOME.alt_m), "latitude inf"),
    (192, (-1, 1, 0, 1e38, math.nan, math.nan, math.nan), "param4 yaw 1e+38"),
    (22, (0, 0, 0, 0, 0, 0, HOME.alt_m + 5000), "altitude 5000 m above home"),
    (400, (3,), "param1 arm 3"),
    (178, (1, math.inf), "param2 speed inf"),
    (511, (30, 0.5), "param2 interval 0.5"),
    (511, (30, 1e38), "param2 interval 1e+38"),
    (512, (1e38,), "param1 message id 1e+38"),
    (300, (1e9,), "param1 first item 1e+09"),
    (224, (1e9, 0), "param1 item 1e+09"),
])
def test_out_of_range_is_denied_naming_the_field_and_counted(proc, command, params, field):
    acks, texts = _cmd(proc, command, *params)
    assert acks == [mavlink.MAV_RESULT_DENIED]
    assert len(texts) == 1 and field in texts[0], texts
    assert proc.counters.counts["command_out_of_range"] == 1
    assert proc.onboard.modes.home_ned == (0.0, 0.0, 0.0)  # nothing half-applied


def test_a_handler_that_raises_gets_failed_and_the_vehicle_lives(proc):
    def broken(v, link, msg, p):
        raise ValueError("math domain error")

    def silent(v, link, msg, p):
        return Result()  # forgot its ACK
    proc.commands[mavlink.MAV_CMD_NAV_LAND] = broken
    proc.commands[mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH] = silent
    assert _cmd(proc, mavlink.MAV_CMD_NAV_LAND)[0] == [mavlink.MAV_RESULT_FAILED]
    assert _cmd(proc, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] == [mavlink.MAV_RESULT_FAILED]
    c = proc.counters.counts
    assert c["handler_error"] == 1 and c["command_ack_fixed"] == 1


def test_a_message_that_cannot_pack_is_counted_and_dropped(proc):
    bad = mavlink.MAVLink_home_position_message(0, 0, 0, 1e39, 0.0, 0.0, [1.0, 0, 0, 0],
                                                0.0, 0.0, 0.0, 0)
    seq = proc.gcs.mav.seq
    assert proc.gcs.send(bad) == b""
    assert proc.counters.counts["pack_error"] == 1 and proc.gcs.mav.seq == seq
    proc.onboard.modes.home_ned = (1e39, -1e39, 1e39)  # what DO_SET_HOME could set before
    home = proc.build(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert proc.gcs.send(home) != b"" and proc.counters.counts["pack_error"] == 1


def test_setpoints_outside_the_envelope_are_ignored_and_velocities_clamped(proc):
    local = mavlink.MAVLink_set_position_target_local_ned_message
    far = local(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 20_000.0, 0, -5,
                0, 0, 0, 0, 0, 0, 0, 0)
    proc.dispatch(proc, proc.offboard, far)
    assert proc.counters.counts["setpoint_out_of_range"] == 1
    assert proc.onboard.modes.offboard_goal is None
    fast = local(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                 1e9, 1e9, -1e9, 0, 0, 0, 0, 0)
    proc.dispatch(proc, proc.offboard, fast)
    vx, vy, vz = proc.onboard.modes.offboard_goal.velocity_ned
    p = proc.params
    assert math.hypot(vx, vy) == pytest.approx(p["MPC_XY_VEL_MAX"])
    assert vz == -p["MPC_Z_VEL_MAX_UP"] and proc.counters.counts["setpoint_clamped"] == 1


def test_param_set_uses_the_same_field_check(proc):
    assert proc.params.set("MPC_XY_VEL_MAX", 25.0) == "MPC_XY_VEL_MAX 25 outside [0.1, 20]"
    assert proc.params.set("MPC_XY_VEL_MAX", math.nan).startswith("MPC_XY_VEL_MAX NaN")
    assert proc.params.set("MPC_XY_VEL_MAX", 8.0) is None and proc.params["MPC_XY_VEL_MAX"] == 8


def _fly(p, n_steps: int) -> float:
    """Step `p` as the lockstep loop does; the highest horizontal speed its telemetry says."""
    top = 0.0
    for _ in range(n_steps):
        p.advance()
        t = p.core.telemetry()
        top = max(top, math.hypot(t.local_ned[3], t.local_ned[4]))
    return top


def test_issue20_item5_commanded_speeds_fly_within_the_limits(proc):
    """DO_REPOSITION p1 = 1e38 with DO_CHANGE_SPEED (1, 1e38): a 100 m hop reached 13.3 m/s
    (MPC_XY_CRUISE 5); now MPC_XY_VEL_MAX caps it. (1, 1e-30): the default cruise speed."""
    ok = mavlink.MAV_RESULT_ACCEPTED
    assert _cmd(proc, 400, 1)[0] == [ok]
    assert _cmd(proc, 22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)[0] == [ok]
    _fly(proc, 2500)
    acks, texts = _cmd(proc, 178, 1, 1e38)
    assert acks == [ok] and "clamped to MPC_XY_VEL_MAX 12" in texts[0]
    north = HOME.lat_deg + math.degrees(100.0 / R_EARTH)
    assert _cmd(proc, 192, 1e38, 1, 0, math.nan, north, HOME.lon_deg, HOME.alt_m + 2.5)[0] == [ok]
    vel_max = proc.params["MPC_XY_VEL_MAX"]
    assert vel_max * 0.9 < _fly(proc, 6000) <= vel_max * 1.02
    assert proc.core.telemetry().local_ned[0] == pytest.approx(100.0, abs=0.5)
    assert _cmd(proc, 178, 1, 1e-30)[0] == [ok]  # at or below FLT_EPSILON: the default
    assert _cmd(proc, 192, -1, 1, 0, math.nan, HOME.lat_deg, HOME.lon_deg,
                HOME.alt_m + 2.5)[0] == [ok]
    assert _fly(proc, 3000) <= proc.params["MPC_XY_CRUISE"] * 1.02
    assert proc.counters.counts["command_clamped"] == 2


def test_speeds_at_entry_follow_px4():
    assert fr.speed_mps(1e38, 12.0) == (12.0, True)
    assert math.isnan(fr.speed_mps(1e-30, 12.0)[0]) and math.isnan(fr.speed_mps(-2, 12)[0])
    assert fr.speed_mps(3.0, 12.0) == (3.0, False)


# ---------------------------------------------------------------------- options (item 9)
def _vehicle(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vehicle.cli", "--no-zenoh", *args],
                          capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
                          **kw)


@pytest.mark.parametrize("args, message", [
    (("--clock", "lockstep", "--resend-s", "0"), "--resend-s must be a finite number >= 0.01"),
    (("--clock", "lockstep", "--resend-s", "-1"), "--resend-s must be a finite number >= 0.01"),
    (("--physics-hz", "10000000"), "--physics-hz must be a whole number >= 1 and <= 100000"),
    (("--control-ms", "100000"), "--control-ms must be a whole number >= 1 and <= 1000"),
    (("--seed", "-1"), "--seed must be a whole number >= 0"),
    (("--max-steps", "-1"), "--max-steps must be a whole number >= 1"),
    (("--speed-factor", "1e9"), "--speed-factor must be a finite number > 0 and <= 1000"),
    (("--noise-position-m", "-0.1"), "--noise-position-m must be a finite number >= 0"),
], ids=["resend-0", "resend-neg", "physics-hz", "control-ms", "seed", "max-steps", "speed",
        "noise"])
def test_issue20_item9_numeric_options_have_floors_and_ceilings(args, message):
    r = _vehicle(*args)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert r.stdout == ""  # nothing started: no ready line


def test_a_config_file_value_out_of_bounds_is_the_same_error_naming_the_file(tmp_path):
    cfg = tmp_path / "v.toml"
    cfg.write_text("[clock]\nresend_s = 0.0\n")
    r = _vehicle("--config", str(cfg))
    assert r.returncode == 2 and f"{cfg}: [clock] resend_s must be a finite number >= 0.01" \
        in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and r.stdout == ""


@pytest.mark.parametrize("field, value, message", [
    ("duration_s", 0.0, "--duration-s must be a finite number > 0"),
    ("heartbeat_timeout_s", math.inf, "--heartbeat-timeout-s must be a finite number > 0"),
    ("estimates_rate_hz", 1e9, "--estimates-rate-hz must be a finite number >= 0 and <= 1000"),
    ("source_system", 0, "--source-system must be a whole number >= 1 and <= 255"),
    ("target_system", 300, "--sysid must be a whole number >= 0 and <= 255"),
    ("prearm_setpoints", -1, "--prearm-setpoints must be a whole number >= 0"),
])
def test_the_daemon_options_use_the_same_mechanism(field, value, message):
    with pytest.raises(ConfigError, match=message.replace("+", r"\+")):
        DaemonConfig(**{field: value})
