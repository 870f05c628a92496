"""Bad input never stops the vehicle: each kind is counted, logged rate-limited, and harmless."""

from __future__ import annotations

import json
import math
import os
import random
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v10 import common as mavlink1  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.params import Airframe  # noqa: E402
from vehicle.launch import Peer, drive_lockstep, launch_vehicle, setpoint_message  # noqa: E402

pytestmark = pytest.mark.sitl
AF = Airframe()
HOVER = AF.hover_thrust_n / AF.max_thrust_n
KEY = bytes(range(32))


def arm_msg(target: int = 1):
    return mavlink.MAVLink_command_long_message(target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


@pytest.fixture
def sitl(tmp_path):
    stats = tmp_path / "stats.json"
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle("--stats-file", str(stats), "--initial-altitude-m", "10",
                            gcs_target=gcs.port, offboard_target=ctl.port) as v:
            yield v, gcs, ctl, stats


def test_malformed_datagrams(sitl):
    v, gcs, ctl, _ = sitl
    rng = random.Random(1)
    good = arm_msg().pack(mavlink.MAVLink(None, 255, 190))
    bad = [b"", b"\x00", b"hello world", bytes(rng.randrange(256) for _ in range(300)),
           good[:-3],  # truncated
           good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]),  # CRC broken
           b"\xfd\xff" + bytes(20)]  # absurd length, truncated
    for _ in range(20):
        for b in bad:
            for addr in (v.gcs_addr, v.offboard_addr):
                gcs.send_raw(addr, b)
    steps = drive_lockstep(ctl, v.offboard_addr, 50)  # still stepping
    assert len(steps) == 50
    # A good frame after all that garbage is still understood.
    gcs.send_to(v.gcs_addr, arm_msg())
    assert gcs.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 400).result == 0
    stats = v.stop()
    assert stats["counters"]["malformed"] >= 20 * 2 * (len(bad) - 2)  # "" is not a datagram parse
    logged = v.stderr().count("quadsto-vehicle: malformed")
    assert 1 <= logged <= 10  # rate-limited: ~1 line per second


def test_mavlink1_frames_are_refused(sitl):
    v, gcs, ctl, _ = sitl
    m1 = mavlink1.MAVLink(None, 255, 190)
    gcs.send_raw(v.gcs_addr, mavlink1.MAVLink_command_long_message(
        1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m1))
    gcs.send_raw(v.gcs_addr, mavlink1.MAVLink_param_request_list_message(1, 1).pack(m1))
    assert gcs.recv(("COMMAND_ACK", "PARAM_VALUE"), 1.5) is None
    stats = v.stop()
    assert stats["counters"]["mavlink1"] == 2 and not stats["armed"]


def test_messages_for_other_systems_are_ignored(sitl):
    v, gcs, ctl, _ = sitl
    gcs.send_to(v.gcs_addr, arm_msg(target=7))
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_command_long_message(1, 9, 400, 0, 1, 0, 0, 0, 0,
                                                                 0, 0))  # other component
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_request_list_message(42, 1))
    ctl.send_to(v.offboard_addr, setpoint_message(0, (0, 0, 0, 1.0), target_system=7))
    assert gcs.recv(("COMMAND_ACK", "PARAM_VALUE"), 1.5) is None
    ctl.drain()
    assert ctl.recv("ATTITUDE", 2.0).time_boot_ms == 0  # the foreign setpoint did not step
    stats = v.stop()
    assert stats["counters"]["other_target"] == 4 and stats["steps"] == 0


def test_nonfinite_setpoints_rejected_whole_and_out_of_range_clamped(sitl):
    v, gcs, ctl, stats_path = sitl
    ctl.send_to(v.offboard_addr, arm_msg())
    ctl.recv("COMMAND_ACK", 3.0)
    bad = [(math.nan, 0, 0, HOVER), (0, math.inf, 0, HOVER), (0, 0, -math.inf, HOVER),
           (0, 0, 0, math.nan), (0, 0, 0, HOVER, math.nan)]

    def law(k, att, lpn):
        if k < 5:
            return (0.0, 0.0, 0.0, HOVER)  # a valid hover setpoint first: it is held
        if k < 5 + len(bad):
            return bad[k - 5]
        return (3.0, -2.0, 0.0, 5.0)  # out of range: clamped to (1, -1, 0, 1)
    steps = drive_lockstep(ctl, v.offboard_addr, 30, law)
    # During the rejected setpoints the hover command was held: altitude unchanged.
    for att, lpn in steps[:5 + len(bad) + 1]:
        assert lpn.z == pytest.approx(-10.0, abs=1e-6) and att.roll == 0.0
    gcs.drain()
    act = gcs.recv("ACTUATOR_CONTROL_TARGET", 3.0)
    assert all(math.isfinite(c) for c in act.controls)
    assert act.controls[3] <= 1.0 and act.controls[0] <= 1.0 and act.controls[1] >= -1.0
    stats = v.stop()
    c = stats["counters"]
    assert c["setpoint_nonfinite"] == len(bad)
    assert c["setpoint_clamped"] == 30 - 5 - len(bad)
    assert stats["steps"] == 30
    on_disk = json.loads(stats_path.read_text())
    assert on_disk["counters"]["setpoint_nonfinite"] == len(bad)


def test_flood_does_not_stop_the_vehicle(sitl):
    v, gcs, ctl, _ = sitl
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    mav = mavlink.MAVLink(None, 255, 190)
    frames = [hb.pack(mav) for _ in range(100)] + [b"\xfe\x00garbage"] * 20
    t_end = time.monotonic() + 1.5
    sent = 0
    while time.monotonic() < t_end and sent < 400_000:
        for f in frames:
            gcs.send_raw(v.offboard_addr, f)
            gcs.send_raw(v.gcs_addr, f)
        sent += 2 * len(frames)
        if sent % (20 * 2 * len(frames)) == 0:
            drive_lockstep(ctl, v.offboard_addr, 2, timeout_s=10.0)  # steps keep coming
    steps = drive_lockstep(ctl, v.offboard_addr, 20, timeout_s=10.0)
    assert len(steps) == 20
    gcs.send_to(v.gcs_addr, arm_msg())
    assert gcs.recv("COMMAND_ACK", 5.0, cond=lambda m: m.command == 400) is not None
    stats = v.stop()
    c = stats["counters"]
    assert c["offboard.rx_datagrams"] + c["gcs.rx_datagrams"] > 1000
    assert c["flood"] >= 1 and c["malformed"] >= 1
    assert v.stderr().count("quadsto-vehicle: flood") <= 10


def test_signing_rejects_unsigned_and_wrongly_signed_commands(tmp_path):
    keyfile = tmp_path / "key.hex"
    keyfile.write_text(KEY.hex() + "\n")
    with Peer() as gcs, Peer() as ctl, Peer(signing_key=KEY) as signed, \
            Peer(signing_key=bytes(32)) as wrong:
        # The forger uses the same sysid/compid and a later timestamp than the real peer.
        wrong.mav.signing.timestamp = signed.mav.signing.timestamp + 10_000
        with launch_vehicle("--signing-key", str(keyfile), gcs_target=gcs.port,
                            offboard_target=ctl.port) as v:
            assert v.ready["signing"] is True
            for p in (gcs, wrong):
                p.send_to(v.gcs_addr, arm_msg())
                p.send_to(v.offboard_addr, setpoint_message(0, (0, 0, 0, 0.5)))
            # Unsigned PARAM_REQUEST_READ is still answered (read-only traffic allowed).
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_request_read_message(
                1, 1, b"QS_THR_MAX_N", -1))
            pv = gcs.recv("PARAM_VALUE", 3.0)
            assert pv is not None and pv.get_msgbuf()[2] & 1  # the vehicle signs what it sends
            assert gcs.recv("COMMAND_ACK", 1.0) is None
            signed.send_to(v.gcs_addr, arm_msg())
            # The signed peer is not the configured GCS target: replies go to the last sender.
            ack = signed.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 400)
            assert ack is not None and ack.result == 0
            stats = v.stop()
    c = stats["counters"]
    assert c["unsigned_rejected"] == 2 and c["bad_signature"] == 2
    assert stats["steps"] == 0 and stats["armed"] is True


def test_bad_command_line_is_a_clear_error():
    import subprocess
    import sys
    for args, text in ((["--physics-hz", "1100"], "multiple"),
                       (["--signing-key", "abc"], "signing key"),
                       (["--gcs-bind", "127.0.0.1:notaport"], "port"),
                       (["--airframe", "/nonexistent.toml"], "no such file"),
                       (["--disturbance-bounds", "/nonexistent.toml"], "no such file")):
        r = subprocess.run([sys.executable, "-m", "vehicle.cli", "--no-zenoh", *args],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and text in r.stderr, (args, r.stderr)
