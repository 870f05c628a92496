"""SITL tests written with the `quadsto` pytest plugin (gcs_tools.pytest_plugin).

Real processes on loopback: the vehicle, the offboard daemon (STO + BSMC), Zenoh.
* nominal helix in lockstep: the daemon's metrics, and the same numbers recomputed from the
  vehicle's tlog by gcs_tools.report;
* case-3 disturbance over Zenoh: accepted, announced in STATUSTEXT, changes the flight;
  a bad document is rejected with its reason and leaves the active set alone;
* controller loss in real time: the vehicle enters failsafe, says so and lands;
* paused_flight: an act (SIGINT) at an exact step of a lockstep flight.
"""

from __future__ import annotations

import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.disturbances import case3_document  # noqa: E402

pytestmark = [pytest.mark.sitl]

STATES = ("phi", "theta", "psi", "x", "y", "z")


def test_nominal_helix_tracks_and_the_tlog_gives_the_same_metrics(sitl_flight):
    # the vehicle kept running after the flight (lockstep: it waits, armed, for the next
    # setpoint), so its 1 Hz HEARTBEAT is heard armed even when the flight took < 1 s wall
    flight = sitl_flight(duration_s=6.0, keep_vehicle=True)
    armed = flight.telemetry.wait_for("HEARTBEAT", lambda m: m.base_mode
                                      & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=10.0)
    stats = flight.vehicle.stop()
    s = flight.summary
    assert flight.daemon_exit == 0 and s["stopped_by"] is None
    assert s["telemetry_rejected"] == 0 and s["telemetry_lost"] == 0
    assert s["position_rms_m"] < 0.05  # the cascade holds the helix after 5 s
    assert stats["armed"] and stats["failsafe"] is None
    an = flight.analysis()
    assert an.t0_source == "first setpoint"
    assert an.t0_boot_s == pytest.approx(s["start_ms"] / 1000, abs=1e-9)
    for ch in ("psi", "x", "y", "z"):  # same samples, same rule: same numbers
        assert an.metrics[ch]["ise"] == pytest.approx(s["ise"][ch], rel=1e-6)
        assert an.metrics[ch]["iae"] == pytest.approx(s["iae"][ch], rel=1e-6)
    assert an.position_rms_m == pytest.approx(s["position_rms_m"], rel=1e-6)
    assert an.vhat is not None  # the daemon's STO estimates were in the tlog
    assert armed is not None and flight.gcs_tlog.stat().st_size > 0


def test_case3_disturbance_over_zenoh_is_applied_and_changes_the_flight(sitl_flight):
    calm = sitl_flight(duration_s=4.0)
    doc = case3_document(start_s=1.0, doc_id="case3-plugin")
    windy = sitl_flight(duration_s=4.0, disturbance=doc)
    assert windy.disturbance_event["event"] == "accepted"
    assert windy.daemon_exit == 0
    texts = windy.telemetry.statustexts()
    assert any(t.startswith("Disturbance applied: 6 entries") and "case3-plugin" in t
               for t in texts), texts
    assert not any("Disturbance" in t for t in calm.telemetry.statustexts())
    # identical until 1 s, then the sinusoids act: the metrics differ
    diffs = [abs(windy.summary["iae"][ch] - calm.summary["iae"][ch]) / calm.summary["iae"][ch]
             for ch in STATES]
    assert max(diffs) > 1e-3, diffs


def test_bad_document_is_rejected_with_a_reason_and_changes_nothing(sitl_vehicle,
                                                                    zenoh_disturber):
    from quadsto_sitl.disturbances import parse_mapping

    v = sitl_vehicle("--clock", "realtime", zenoh=True)  # steps run: documents get applied
    z = zenoh_disturber(v)
    good_doc = case3_document(start_s=5.0, doc_id="good")
    assert z.send(good_doc, applied=True)["event"] == "applied"
    bad = z.send({"version": 1, "id": "bad", "disturbances": [
        {"type": "sinusoid", "channel": "roll", "amplitude": 1e9, "frequency_hz": 1.0}]})
    assert bad["event"] == "rejected" and "amplitude" in bad["reason"], bad
    shown = z.show()
    assert shown["active"] == parse_mapping(good_doc).to_document()
    assert shown["stats"]["rejected"] == 1 and shown["stats"]["applied"] == 1
    assert v.gcs.wait_for("STATUSTEXT", lambda m: "Disturbance rejected" in m.text, 5.0)


def test_controller_loss_in_real_time_triggers_failsafe_and_landing(sitl_flight):
    state = {}

    def lose_controller(vehicle, daemon):
        armed = vehicle.gcs.wait_for(
            "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 30.0)
        assert armed is not None, "the vehicle never armed"
        # fly ~1.5 s, then the controller dies (SIGTERM by PID): setpoints stop
        high = vehicle.gcs.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -0.1, 30.0)
        assert high is not None, "the vehicle never climbed"
        time.sleep(0.5)
        state["lost_at_s"] = vehicle.gcs.of("LOCAL_POSITION_NED")[-1].time_boot_ms / 1000
        daemon.stop()

    flight = sitl_flight(duration_s=30.0, keep_vehicle=True, on_running=lose_controller,
                         vehicle_args=("--clock", "realtime", "--setpoint-timeout-s", "0.5",
                                      "--failsafe", "land"))
    g = flight.telemetry
    assert flight.summary["stopped_by"] == "SIGTERM"
    critical = g.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL,
                          10.0)
    assert critical is not None
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not any(t.startswith("Failsafe: no setpoint")
                                                  for t in g.statustexts()):
        time.sleep(0.1)
    assert any(t.startswith("Failsafe: no setpoint") and t.endswith("landing")
               for t in g.statustexts()), g.statustexts()
    landing = g.wait_for("EXTENDED_SYS_STATE",
                         lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_LANDING, 10.0)
    assert landing is not None
    # it descends: NED z goes back toward 0 after the loss
    z_at_loss = min(m.z for m in g.of("LOCAL_POSITION_NED")
                    if m.time_boot_ms / 1000 <= state["lost_at_s"] + 0.6)
    later = g.wait_for("LOCAL_POSITION_NED", lambda m: m.z > z_at_loss + 0.1, 15.0)
    assert later is not None
    stats = flight.vehicle.stop()
    assert stats["failsafe"] == "land" or not stats["armed"]


def test_gcs_relay_lets_a_ground_station_watch_and_talk(tmp_path):
    """What `demo --realtime` does for QGroundControl on 14550, here on a free port."""
    from gcs_tools import sitl
    from vehicle.launch import Peer

    with Peer() as qgc:
        v = sitl.start_vehicle("--clock", "realtime", out_dir=tmp_path,
                               forward_gcs_to=("127.0.0.1", qgc.port))
        try:
            hb = qgc.recv("HEARTBEAT", timeout_s=20)
            assert hb is not None and hb.get_srcSystem() == 1  # relayed vehicle stream
            recorder = ("127.0.0.1", v.gcs.port)
            qgc.send_to(recorder, mavlink.MAVLink_param_request_read_message(
                1, 1, b"COM_OF_LOSS_T", -1))
            pv = qgc.recv("PARAM_VALUE", timeout_s=10,
                          cond=lambda m: m.param_id == "COM_OF_LOSS_T")
            assert pv is not None and pv.param_value == pytest.approx(1.0)  # answered back
            assert v.gcs.relayed > 2 and v.gcs.wait_for("HEARTBEAT", timeout_s=5)
        finally:
            v.stop()


def test_paused_flight_acts_at_the_step_asked(paused_flight):
    """The plugin's paused_flight: the daemon is stopped (SIGINT) in the lockstep flight held
    at 1.5 s of simulated time, so it flew exactly the steps up to there, however fast or
    loaded the machine; the vehicle, left armed, still stands in that step."""
    import signal

    d, v, gate, gcs = paused_flight(1500, ("--control-ms", "1", "--physics-hz", "4000"),
                                    ("--duration-s", "30", "--trajectory", "hover"))
    assert gate.wait_paused(60) == 1500
    d.signal(signal.SIGINT)
    doc = d.wait_json(30)
    assert doc["stopped_by"] == "SIGINT" and doc["steps"] == 1500 - doc["start_ms"] + 1
    gcs.drain()
    assert gcs.recv("LOCAL_POSITION_NED", 10).time_boot_ms == 1500
    stats = v.stop()
    assert stats["armed"] and stats["steps"] == 1500
