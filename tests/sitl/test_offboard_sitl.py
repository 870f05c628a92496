"""The daemon flying the real vehicle process over UDP loopback (lockstep, 1 kHz control).

Each flight is the paper's 15 s helix from rest on the ground; the figures are printed (-s).
"""

import csv
import math
import threading

import numpy as np
import pytest

from vehicle.launch import Peer

from gcs_tools.sitl import VEHICLE_1KHZ, daemon_and_vehicle, fly_daemon

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


def _report(name, doc):
    print(f"\n{name}: position RMS over [5, 15] s = {doc['position_rms_m'] * 100:.3f} cm; "
          f"IAE " + " ".join(f"{k} {v:.5f}" for k, v in doc["iae"].items()))


def _common_checks(doc, stats):
    assert doc["steps"] == 15000
    assert doc["telemetry_rejected"] == 0 and doc["telemetry_lost"] == 0
    assert doc["bad_packets"] == 0 and doc["stopped_by"] is None
    # One setpoint per sample, every one stamped with a step the vehicle published.
    assert doc["setpoints_sent"] == doc["telemetry_received"]
    c = stats["counters"]
    assert c["setpoint_accepted"] >= 15000
    assert c.get("setpoint_nonfinite", 0) == 0
    for k in ("ise", "iae", "rms"):
        assert set(doc[k]) == {"phi", "theta", "psi", "x", "y", "z"}
        assert all(math.isfinite(v) and v >= 0 for v in doc[k].values())


@pytest.fixture(scope="module")
def sto_flight(tmp_path_factory):
    log = tmp_path_factory.mktemp("off") / "run.csv"
    msgs: list = []
    done = threading.Event()

    def read_estimates():  # during the flight: a socket buffer alone may not hold 750 of them
        while not done.is_set():
            msgs.extend(est.collect(0.05, "DEBUG_FLOAT_ARRAY"))

    with Peer() as est:
        reader = threading.Thread(target=read_estimates, daemon=True)
        reader.start()
        try:
            with daemon_and_vehicle((*VEHICLE_1KHZ, "--sensors", "partial"),
                      ("--estimator", "sto", "--log", str(log), "--estimates-to",
                       f"127.0.0.1:{est.port}")) as (d, v, _):
                doc = d.wait_json(180)
                stats = v.stop()
        finally:
            done.set()
            reader.join(5.0)
        # the daemon has exited: what it sent is in the socket buffer, read it to the end
        while rest := est.collect(0.05, "DEBUG_FLOAT_ARRAY"):
            msgs.extend(rest)
    return doc, stats, log, msgs


def test_sto_helix_partial_sensors_within_two_centimetres(sto_flight):
    doc, stats, _, _ = sto_flight
    _report("STO, --sensors partial", doc)
    _common_checks(doc, stats)
    assert doc["estimator"] == "sto" and doc["observer"] == "implicit"
    assert doc["position_rms_m"] <= 0.02
    # The paper's reaching phase from the 1 m initial y error dominates y's ISE.
    assert 0.5 < doc["ise"]["y"] < 1.0


def test_estimates_published_on_mavlink_and_in_the_log(sto_flight):
    doc, _, log, msgs = sto_flight
    assert doc["estimates_sent"] >= 700 and len(msgs) >= 0.9 * doc["estimates_sent"]
    t10_us = (doc["start_ms"] + 10_000) * 1000  # 10 s into the helix
    m = min(msgs, key=lambda x: abs(x.time_usec - t10_us))
    assert abs(m.time_usec - t10_us) <= 40_000
    assert m.name == "sto" and m.array_id == 1
    data = np.array(m.data[:24])
    assert np.all(np.isfinite(data))
    # data[6:12] are the STO's position estimates, data[18:24] the measurement: close.
    assert np.allclose(data[6:12], data[18:24], atol=1e-3)
    # Climb rate estimate on the helix: z_d' = 0.1 m/s.
    assert data[5] == pytest.approx(0.1, abs=0.01)
    with open(log) as fh:
        rows = list(csv.DictReader(fh))
    assert 15000 <= len(rows) <= 15100  # every flying step (plus the few that end it)
    assert doc["log"] == str(log) and doc["log_rows"] == len(rows)
    t = np.array([float(r["t_s"]) for r in rows])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    last = rows[14999]
    assert float(last["t_s"]) == pytest.approx(14.999)
    assert abs(float(last["vhat_z"]) - 0.1) < 0.01


def test_measured_velocities_helix():
    doc, stats, _, code = fly_daemon((*VEHICLE_1KHZ, "--sensors", "full"), ("--estimator", "measured"))
    _report("measured, --sensors full", doc)
    assert code == 0
    _common_checks(doc, stats)
    assert doc["position_rms_m"] <= 0.02


def test_stc_helix():
    doc, stats, _, code = fly_daemon((*VEHICLE_1KHZ, "--sensors", "partial"), ("--controller", "stc"))
    _report("STC + STO, --sensors partial", doc)
    assert code == 0
    _common_checks(doc, stats)
    assert doc["controller"] == "stc" and doc["position_rms_m"] <= 0.02


def test_measured_estimator_refuses_nan_velocities():
    doc, stats, err, code = fly_daemon((*VEHICLE_1KHZ, "--sensors", "partial"),
                                ("--estimator", "measured", "--duration-s", "2"), timeout_s=60)
    assert code == 3
    assert "NaN" in doc["error"] and "--sensors partial" in doc["error"]
    assert "--estimator sto" in err
    assert not stats["armed"]  # it never armed
    assert doc["rejected"]["no_velocity"] >= 20
