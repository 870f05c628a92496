"""A scripted SITL test with the `quadsto` pytest plugin: fly the helix under case 3."""

from quadsto_sitl.disturbances import case3_document


def test_helix_holds_under_case3(sitl_flight):
    flight = sitl_flight(duration_s=8.0, disturbance=case3_document(start_s=1.0))
    assert flight.disturbance_event["event"] == "accepted"
    assert flight.summary["position_rms_m"] < 0.05          # the daemon's own metric
    assert flight.analysis().metrics["z"]["iae"] < 0.5      # recomputed from the tlog
    assert any("Disturbance applied" in t for t in flight.telemetry.statustexts())
