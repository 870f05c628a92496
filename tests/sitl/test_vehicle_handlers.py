"""Vehicle handlers return what to send and whether the step may advance; the loop does the I/O.

Handlers are called on a real VehicleProcess (sockets bound to free loopback ports, never run),
so they see the real core, parameter table and stream schedulers.
"""

from __future__ import annotations

import io
import math
import subprocess
import sys

import pytest

from quadsto_sitl.params import Airframe
from vehicle.config import VehicleConfig
from vehicle import commands
from vehicle.handlers import COMMANDS, TABLE, Dispatcher, Result, merge
from vehicle.runner import VehicleProcess
from vehicle.telemetry import mavlink

ANY = ("127.0.0.1", 0)


@pytest.fixture
def proc():
    cfg = VehicleConfig(clock="lockstep", gcs_bind=ANY, offboard_bind=ANY, zenoh=False)
    p = VehicleProcess(cfg, Airframe(), out=io.StringIO(), err=io.StringIO())
    yield p
    p.close()


def _cmd(command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)


def _handle(proc, link, msg) -> Result:
    seqs = [lnk.mav.seq for lnk in proc.links]
    out = proc.dispatch(proc, link, msg)
    assert [lnk.mav.seq for lnk in proc.links] == seqs, "a handler sent something itself"
    return out


def test_setpoint_stamped_k_advances_only_in_result(proc):
    proc.core.arm()
    k = proc.core.k
    good = mavlink.MAVLink_set_actuator_control_target_message(proc.core.time_us, 0, 1, 1,
                                                                [0, 0, 0, 0.5, 0, 0, 0, 0])
    out = _handle(proc, proc.offboard, good)
    assert out.advance and not out.replies and proc.core.k == k  # the handler did not step
    assert proc.core.command_thrust_n == pytest.approx(0.5 * proc.core.scales().max_thrust_n)
    stale = mavlink.MAVLink_set_actuator_control_target_message(proc.core.time_us + 1, 0, 1, 1,
                                                                 [0, 0, 0, 0.9, 0, 0, 0, 0])
    out = _handle(proc, proc.offboard, stale)
    assert not out.advance and proc.counters.counts["setpoint_stale"] == 1
    nan = mavlink.MAVLink_set_actuator_control_target_message(proc.core.time_us, 0, 1, 1,
                                                               [0, 0, 0, math.nan, 0, 0, 0, 0])
    out = _handle(proc, proc.offboard, nan)
    assert out.advance  # a rejected reply still releases the step (command held)
    assert proc.core.command_thrust_n == pytest.approx(0.5 * proc.core.scales().max_thrust_n)


def test_loop_applies_the_result(proc):
    proc.core.arm()
    good = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0] * 8)
    proc.apply(proc.offboard, proc.dispatch(proc, proc.offboard, good))
    assert proc.core.k == 1 and proc.counters.counts["steps"] == 1


def test_arm_returns_ack_and_statustext(proc):
    out = _handle(proc, proc.gcs, _cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    assert proc.core.armed
    assert [m.get_type() for m in out.replies] == ["COMMAND_ACK"]
    assert out.replies[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert out.statustexts == [("INFO", "Armed")] and not out.advance
    out = _handle(proc, proc.gcs, _cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan))
    assert out.replies[0].result == mavlink.MAV_RESULT_DENIED and proc.core.armed


def test_unknown_command_and_message(proc):
    out = _handle(proc, proc.gcs, _cmd(31999))
    assert out.replies[0].result == mavlink.MAV_RESULT_UNSUPPORTED
    assert proc.counters.counts["command_unsupported"] == 1
    out = _handle(proc, proc.gcs, mavlink.MAVLink_system_time_message(0, 0))
    assert out == Result() and proc.counters.counts["ignored.SYSTEM_TIME"] == 1


def test_request_message_replies_in_order(proc):
    out = _handle(proc, proc.gcs, _cmd(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert [m.get_type() for m in out.replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    out = _handle(proc, proc.gcs, _cmd(mavlink.MAV_CMD_GET_HOME_POSITION))
    assert [m.get_type() for m in out.replies] == ["COMMAND_ACK", "HOME_POSITION"]


def test_param_list_is_one_result_and_throttled(proc):
    out = _handle(proc, proc.gcs, mavlink.MAVLink_param_request_list_message(1, 1))
    assert len(out.replies) == len(proc.params)
    assert [m.param_index for m in out.replies] == list(range(len(proc.params)))
    again = _handle(proc, proc.gcs, mavlink.MAVLink_param_request_list_message(1, 1))
    assert again.replies == [] and proc.counters.counts["param_list_throttled"] == 1


def test_param_set_refused_says_why(proc):
    out = _handle(proc, proc.gcs, mavlink.MAVLink_param_set_message(
        1, 1, b"QS_LAND_SPEED", 99.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert out.statustexts and "QS_LAND_SPEED" in out.statustexts[0][1]
    assert out.replies[0].param_value == pytest.approx(0.7)


def test_dispatcher_merges_tables_and_refuses_duplicates():
    extra = {"MISSION_COUNT": lambda v, link, msg: Result()}
    d = Dispatcher(TABLE, extra)
    assert d.table["MISSION_COUNT"] is extra["MISSION_COUNT"]
    with pytest.raises(ValueError, match="COMMAND_LONG"):
        Dispatcher(TABLE, {"COMMAND_LONG": extra["MISSION_COUNT"]})
    assert mavlink.MAV_CMD_REQUEST_MESSAGE in COMMANDS
    with pytest.raises(ValueError, match="512"):
        merge(COMMANDS, {mavlink.MAV_CMD_REQUEST_MESSAGE: None})


def test_runner_merges_the_flight_tables(proc):
    assert proc.dispatch.table["SET_ACTUATOR_CONTROL_TARGET"] is commands.TABLE[
        "SET_ACTUATOR_CONTROL_TARGET"]
    assert proc.commands[mavlink.MAV_CMD_NAV_TAKEOFF] is commands.COMMANDS[
        mavlink.MAV_CMD_NAV_TAKEOFF]


def test_handlers_do_not_import_the_runner():
    code = "import sys, vehicle.handlers; assert 'vehicle.runner' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_nonfinite_actuator_setpoint_in_offboard_on_position_decides_nothing(proc):
    """Rejected whole before the mode machine sees it (issue 20 #3): it used to switch an
    OFFBOARD position flight to actuator setpoints, which then held nothing valid (the vehicle
    fell until the loss timer). It still ticks lockstep and is counted."""
    from vehicle.modes import GoTo
    proc.core.arm()
    m = proc.onboard.modes
    goal = GoTo((0.0, 0.0, -3.0))
    m.offboard_setpoint(proc.onboard.sample(), "local", goal)
    proc.onboard.apply(m.set_mode(m.mode.OFFBOARD, proc.onboard.sample()))
    assert m.goal == goal and proc.onboard.autopilot.engaged
    setpoint_s = m.setpoint_s
    for bad in ([math.nan, 0, 0, 0.5], [0, math.inf, 0, 0.5], [0, 0, 0, 0.5, 0, 0, 0, math.nan]):
        controls = bad + [0.0] * (8 - len(bad))
        out = _handle(proc, proc.offboard, mavlink.MAVLink_set_actuator_control_target_message(
            proc.core.time_us, 0, 1, 1, controls))
        assert out.advance and not out.statustexts
    assert m.goal == goal and m.mode is m.mode.OFFBOARD and proc.onboard.autopilot.engaged
    assert m.setpoint_s == setpoint_s and not proc.core.external  # no stream noted, no control
    assert proc.counters.counts["setpoint_nonfinite"] == 3
