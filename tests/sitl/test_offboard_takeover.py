"""The paper's experiment from a ground-station flow: a vehicle taken off by a ground station,
then `quadsto-sitl offboard` takes over (DO_SET_MODE OFFBOARD), flies its trajectory relative
to where it took over, and when it exits the vehicle holds (COM_OBL_RC_ACT) instead of dropping.
"""

from __future__ import annotations

import math

import pytest

from quadsto_sitl.mavwire.dialect import mavlink
from quadsto_sitl.offboard import events as ev
from quadsto_sitl.offboard.supervisor import CMD_SET_MODE, Phase
from quadsto_sitl.offboard_launch import launch_offboard
from test_offboard_supervisor import VEHICLE, Drive
from vehicle.launch import Peer, free_udp_port, launch_vehicle

NAN = math.nan
OFFBOARD, HOLD = 6 << 16, (4 << 16) | (3 << 24)


def test_supervisor_takes_over_an_armed_vehicle_from_where_it_is():
    d = Drive(trajectory="hover", duration_s=1.0)
    d.heartbeat(armed=True)  # armed before the daemon came: a ground station flew it
    d.parameters()
    for _ in range(20):  # hovering at north 2, east 1, 3 m up (NED)
        d.ms += 1
        d.send(ev.Telemetry(1, True, d.ms, (0.0, 0.0, 0.0, NAN, NAN, NAN), VEHICLE), 0.001)
        d.send(ev.Telemetry(1, False, d.ms, (2.0, 1.0, -3.0, NAN, NAN, NAN), VEHICLE))
    assert d.sup.phase is Phase.ARMING
    out = d.ack()  # ARM of an armed vehicle: accepted, then OFFBOARD
    assert d.sup.phase is Phase.OFFBOARD and ev.Command(CMD_SET_MODE, 1.0, 6.0, 0.0) in out
    d.send(ev.Ack(1, CMD_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, VEHICLE))
    assert d.sup.phase is Phase.TRAJECTORY and "took over in OFFBOARD" in d.notes()
    # hover() is 1 m above its centre: now 1 m above the takeover point (paper frame NWU).
    assert d.sup.core.trajectory.center_m == pytest.approx((2.0, -1.0, 4.0))


def test_supervisor_refused_offboard_ends_with_the_reason():
    d = Drive(trajectory="hover")
    d.heartbeat(armed=True)
    d.parameters()
    for _ in range(20):
        d.sample()
    d.ack()
    d.send(ev.Ack(1, CMD_SET_MODE, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, VEHICLE))
    code, doc = d.sup.outcome()
    assert code == 3 and "OFFBOARD: refused by the vehicle (MAV_RESULT_TEMPORARILY_REJECTED)" \
        in doc["error"]


def _cmd(gcs, v, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))
    return gcs.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == command)


@pytest.mark.sitl
def test_ground_station_takeoff_then_daemon_takes_over_then_vehicle_holds():
    port = free_udp_port()  # the daemon's, bound later: the vehicle streams there meanwhile
    with Peer() as gcs, launch_vehicle(gcs_target=gcs.port, offboard_target=port,
                                       clock="realtime") as v:
        assert gcs.recv("HEARTBEAT", 10) is not None
        assert _cmd(gcs, v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert _cmd(gcs, v, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN).result == 0
        assert gcs.recv("STATUSTEXT", 30, cond=lambda m: m.text == "Takeoff complete")
        done_ms = gcs.recv("LOCAL_POSITION_NED", 3.0).time_boot_ms
        # 0.5 s of simulated time later: settled
        start = gcs.recv("LOCAL_POSITION_NED", 10.0, cond=lambda m: m.time_boot_ms >= done_ms + 500)
        assert start.z == pytest.approx(-2.5, abs=0.1)  # MIS_TAKEOFF_ALT
        with launch_offboard("--json", "--trajectory", "hover", "--duration-s", "7",
                             "--connect", f"udpin:127.0.0.1:{port}") as d:
            hb = gcs.recv("HEARTBEAT", 30, cond=lambda m: m.custom_mode == OFFBOARD)
            assert hb is not None, d.stderr()[-2000:]
            doc = d.wait_json(60)
            code = d.returncode
        assert code == 0 and doc.get("error") is None, d.stderr()[-2000:]
        assert "took over in OFFBOARD" in d.stderr()
        # read on in arrival order (no drain: on a loaded machine the failsafe may already
        # have come), the settled hold as a window of simulated time, not of the wall clock
        st = gcs.recv("STATUSTEXT", 10, cond=lambda m: m.text.startswith("Failsafe: no set"))
        assert st is not None and "holding" in st.text  # COM_OBL_RC_ACT 5 (the text is chunked)
        assert gcs.recv("HEARTBEAT", 5, cond=lambda m: m.custom_mode == HOLD) is not None
        t_hold = gcs.recv("LOCAL_POSITION_NED", 5).time_boot_ms
        after = gcs.collect_sim("LOCAL_POSITION_NED", t_hold + 2000, t_hold + 3000)
        stats = v.stop()
    assert len(after) >= 10  # GCS-rate samples of that second
    # The hover trajectory is 1 m above its centre, the centre where the daemon took over.
    assert doc["position_rms_m"] < 0.1  # over t in [5, 7] s of the trajectory
    assert all(m.z == pytest.approx(start.z - 1.0, abs=0.15) for m in after)  # held, not dropped
    assert all(math.hypot(m.x - start.x, m.y - start.y) < 0.15 for m in after)
    assert stats["armed"] and stats["failsafe"] is None
