"""MAVLink 2 signing end to end: key handling, what is refused, replay, and an attacker process.

The GCS-link policy under test (both links of the vehicle, as vehicle.link.UNSIGNED_OK says):
with a key configured, HEARTBEAT, PING, PARAM_REQUEST_LIST / PARAM_REQUEST_READ,
REQUEST_DATA_STREAM, RADIO_STATUS and MAVLink FTP (answered with a NAK) may arrive unsigned, and
the vehicle's telemetry streams go to its configured peers whatever they send; PARAM_SET, every
COMMAND_LONG / COMMAND_INT (arm, message intervals, message requests) and
SET_ACTUATOR_CONTROL_TARGET must be signed with the key. Refused frames are counted
(unsigned_rejected, bad_signature, replayed) and announced by STATUSTEXT once per second.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.cascade import CascadeConfig  # noqa: E402
from quadsto_sitl.mavwire.signing import signing_timestamp  # noqa: E402
from quadsto_sitl.params import load_airframe  # noqa: E402
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror  # noqa: E402
from quadsto_sitl.trajectories import helix  # noqa: E402
from vehicle.launch import Peer, drive_lockstep, launch_vehicle, setpoint_message  # noqa: E402

from gcs_tools.sitl import VEHICLE_1KHZ, daemon_and_vehicle, wait_until  # noqa: E402

pytestmark = pytest.mark.sitl
AF = load_airframe()
KEY = hashlib.sha256(b"quadsto-sitl test key").digest()  # 32 bytes
WRONG = bytes(32)
HOVER = AF.hover_thrust_n / AF.max_thrust_n


def _cmd(command: int, p1: float = 0.0, p2: float = 0.0):
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, p1, p2, 0, 0, 0, 0, 0)


def _arm(on: bool):
    # The disarm is forced (21196): these vehicles start in the air, where PX4 denies a plain one.
    return _cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if on else 0.0, 0.0 if on else 21196.0)


def _heartbeat_armed(peer: Peer, armed: bool, timeout_s: float = 5.0):
    flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return peer.recv("HEARTBEAT", timeout_s,
                     cond=lambda m: bool(m.base_mode & flag) is armed and m.get_srcComponent() == 1)


def _key_forms(key: bytes) -> list[bytes]:
    return [key.hex().encode(), key.hex().upper().encode(), key]


def test_key_is_never_logged(tmp_path):
    """Vehicle (key file) and daemon (hex) fly signed; the key is in no output, log or stats."""
    keyfile = tmp_path / "k.key"
    keyfile.write_text(KEY.hex() + "\n")
    tlog, stats_file = tmp_path / "v.tlog", tmp_path / "stats.json"
    with Peer(signing_key=WRONG) as forger:
        with daemon_and_vehicle((*VEHICLE_1KHZ, "--sensors", "partial", "--signing-key", str(keyfile),
                   "--tlog", str(tlog), "--stats-file", str(stats_file)),
                  ("--duration-s", "1", "--trajectory", "hover", "--signing-key", KEY.hex())
                  ) as (d, v, gcs):
            for _ in range(5):  # rejections get logged: the log lines must not carry the key
                forger.send_to(v.gcs_addr, _arm(False))
            doc = d.wait_json(120)
            stats = v.stop()
    assert d.returncode == 0 and doc["steps"] == 1000
    assert stats["counters"]["bad_signature"] == 5
    texts = [("vehicle stdout", "\n".join(v.lines).encode()),
             ("vehicle stderr", v.stderr().encode()),
             ("daemon stdout", "\n".join(d.out_lines).encode()),
             ("daemon stderr", d.stderr().encode()),
             ("tlog", tlog.read_bytes()), ("stats", stats_file.read_bytes())]
    assert len(texts[4][1]) > 10_000  # the tlog really recorded the flight
    for what, blob in texts:
        for form in _key_forms(KEY):
            assert form not in blob, f"signing key found in {what}"


def test_signed_accepted_unsigned_wrong_and_replayed_rejected():
    with Peer() as gcs, Peer(signing_key=KEY) as good, \
            Peer(signing_key=WRONG) as wrong, Peer() as unsigned:
        # The forger even claims the real peer's identity and a later timestamp.
        wrong.mav.srcSystem, wrong.mav.srcComponent = good.mav.srcSystem, good.mav.srcComponent
        wrong.mav.signing.timestamp = good.mav.signing.timestamp + 10_000_000
        with launch_vehicle("--signing-key", KEY.hex(), "--initial-altitude-m", "5",
                            gcs_target=gcs.port, offboard_target=good.port) as v:
            # Commands: unsigned and wrongly signed ARM do nothing, the signed one arms.
            unsigned.send_to(v.gcs_addr, _arm(True))
            wrong.send_to(v.gcs_addr, _arm(True))
            assert unsigned.recv("COMMAND_ACK", 1.0) is None and wrong.recv("COMMAND_ACK", 0.2) is None
            good.send_to(v.gcs_addr, _arm(True))
            assert good.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 400).result == 0
            # Replay: a signed DISARM captured in flight, re-sent after a newer signed frame.
            disarm = good.send_to(v.gcs_addr, _arm(False))
            assert good.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 400).result == 0
            good.send_to(v.gcs_addr, _arm(True))
            assert good.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 400).result == 0
            for _ in range(3):
                good.send_raw(v.gcs_addr, disarm)
            assert good.recv("COMMAND_ACK", 1.0) is None
            assert _heartbeat_armed(gcs, True, 3.0) is not None  # still armed
            # Setpoints (lockstep, step 0 waiting): forged ones do not release the step.
            stamp0 = [setpoint_message(0, (0, 0, 0, 1.0))]
            held = good.mav  # a signed setpoint packed now, delivered late (replay of an old frame)
            late = stamp0[0].pack(held)
            good.send_to(v.offboard_addr, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 4))
            unsigned.send_to(v.offboard_addr, stamp0[0])
            wrong.send_to(v.offboard_addr, stamp0[0])
            good.send_raw(v.offboard_addr, late)
            good.drain()
            att = good.recv("ATTITUDE", 2.0)  # the step-0 re-send: nothing released it
            assert att is not None and att.time_boot_ms == 0
            steps = drive_lockstep(good, v.offboard_addr, 40, (0.0, 0.0, 0.0, HOVER), control_ms=4)
            assert len(steps) == 40
            assert good.recv("ATTITUDE", 3.0, cond=lambda m: m.time_boot_ms == 160) is not None
            # STATUSTEXT announces the rejections (once per second, to both links).
            st = gcs.recv("STATUSTEXT", 4.0, cond=lambda m: "Signing: rejected" in m.text)
            assert st is not None and st.severity == mavlink.MAV_SEVERITY_WARNING
            stats = v.stop()
    c = stats["counters"]
    assert c["unsigned_rejected"] == 2 and c["bad_signature"] == 2 and c["replayed"] == 4
    assert stats["steps"] == 40 and stats["armed"] is True
    assert c["setpoint_accepted"] == 40


def test_gcs_link_unsigned_policy():
    """Unsigned GCS: reads telemetry and parameters, pings; cannot set, command or steer."""
    with Peer() as gcs, Peer() as ctl, Peer(signing_key=KEY) as signed:
        with launch_vehicle("--signing-key", KEY.hex(), gcs_target=gcs.port,
                            offboard_target=ctl.port) as v:
            a = v.gcs_addr
            # Telemetry flows to the configured (unsigned) GCS.
            got = {m.get_type() for m in gcs.collect(1.5)}
            assert {"HEARTBEAT", "ATTITUDE", "SYS_STATUS", "GLOBAL_POSITION_INT"} <= got
            # Allowed unsigned: parameter list and read, ping, FTP (NAK).
            gcs.drain()
            gcs.send_to(a, mavlink.MAVLink_param_request_list_message(1, 1))
            pv = [m for m in gcs.collect(1.5, "PARAM_VALUE")]
            assert len(pv) == pv[0].param_count and len({m.param_index for m in pv}) == len(pv)
            before = {m.param_id: m.param_value for m in pv}
            gcs.send_to(a, mavlink.MAVLink_ping_message(123, 7, 0, 0))
            assert gcs.recv("PING", 2.0, cond=lambda m: m.seq == 7) is not None
            gcs.send_to(a, mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, bytes(251)))
            assert gcs.recv("FILE_TRANSFER_PROTOCOL", 2.0) is not None
            # Refused unsigned: PARAM_SET, commands (arm, message interval, request message).
            refused = [
                mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 9.0,
                                                  mavlink.MAV_PARAM_TYPE_REAL32),
                _arm(True),
                _cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 1e6),
                _cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 148),
                setpoint_message(0, (0, 0, 0, 1.0)),
            ]
            for m in refused:
                gcs.send_to(a, m)
            assert gcs.recv(("COMMAND_ACK", "AUTOPILOT_VERSION"), 1.0) is None
            gcs.send_to(a, mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
            val = gcs.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
            assert val.param_value == before["COM_OF_LOSS_T"] != 9.0
            # The same PARAM_SET signed is obeyed.
            signed.send_to(a, refused[0])
            val = signed.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
            assert val is not None and val.param_value == 9.0
            stats = v.stop()
    c = stats["counters"]
    assert c["unsigned_rejected"] == len(refused)
    assert not stats["armed"] and stats["steps"] == 0


ATTACKER = textwrap.dedent("""
    # An attacker on the same host: it listens to the GCS telemetry (an unsigned HEARTBEAT is
    # enough to get the vehicle's GCS copies), then floods, for the steps about to come, half
    # unsigned and half signed with a wrong key, either the vehicle's offboard port with
    # setpoints (mode "setpoints") or the daemon's port with telemetry claiming to be the
    # vehicle (mode "telemetry").
    import json, os, socket, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink
    gcs, off, n_max, t_max, ctl_ms = (int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]),
                                      float(sys.argv[4]), int(sys.argv[5]))
    telemetry = sys.argv[6] == "telemetry"
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    ident = (1, 1) if telemetry else (245, 191)  # the vehicle's or the daemon's identity
    plain = mavlink.MAVLink(None, *ident)
    forged = mavlink.MAVLink(None, *ident)
    forged.signing.secret_key = bytes(range(32))
    forged.signing.sign_outgoing = True
    forged.signing.timestamp = int((time.time() - 1420070400) * 100_000) + 10**9
    sent = {"unsigned": 0, "wrong_key": 0, "heartbeats": 0}
    latest_ms, t_end, n = 0, time.monotonic() + t_max, 0
    next_hb = 0.0
    while n < n_max and time.monotonic() < t_end:
        now = time.monotonic()
        if now >= next_hb:
            s.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 4).pack(plain),
                     ("127.0.0.1", gcs))
            sent["heartbeats"] += 1
            next_hb = now + 0.5
        for _ in range(64):
            try:
                data, _ = s.recvfrom(65535)
            except BlockingIOError:
                break
            plain.buf, plain.buf_index = bytearray(), 0
            for m in plain.parse_buffer(data) or []:
                if m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                    latest_ms = max(latest_ms, m.time_boot_ms)
        for j in range(100):  # the next 100 steps
            ms = latest_ms + j * ctl_ms
            if telemetry:  # 30 degrees of roll, 2 m below where it is, falling
                msgs = [mavlink.MAVLink_attitude_message(ms, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
                        mavlink.MAVLink_local_position_ned_message(ms, 0.0, 0.0, 1.0, 0, 0, 3.0)]
            else:  # full thrust, full torques
                msgs = [mavlink.MAVLink_set_actuator_control_target_message(
                    ms * 1000, 0, 1, 1, [1.0, -1.0, 1.0, 1.0, 0, 0, 0, 0])]
            mav, kind = (plain, "unsigned") if n % 2 else (forged, "wrong_key")
            for msg in msgs:
                try:
                    s.sendto(msg.pack(mav), ("127.0.0.1", off))
                    sent[kind] += 1
                except OSError:
                    pass
            n += 1
    print(json.dumps({"sent": sent, "latest_ms": latest_ms}), flush=True)
""")


def _run_attacker(gcs_port: int, victim_port: int, n_max: int, t_max_s: float,
                  mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", ATTACKER, str(gcs_port), str(victim_port),
                             str(n_max), str(t_max_s), "1", mode], stdout=subprocess.PIPE,
                            text=True, stdin=subprocess.DEVNULL)


def _attacked_flight(signing: bool, mode: str = "setpoints") -> tuple[dict, dict, dict]:
    key = ("--signing-key", KEY.hex()) if signing else ()
    with daemon_and_vehicle((*VEHICLE_1KHZ, "--sensors", "partial", *key), ("--duration-s", "6", *key)
              ) as (d, v, _gcs):
        wait_until(lambda: any("armed: flying" in x for x in d.err_lines), 60, "never armed")
        victim = v.offboard_addr[1] if mode == "setpoints" else d.port
        att = _run_attacker(v.gcs_addr[1], victim, 60_000, 20.0, mode)
        try:
            out, _ = att.communicate(timeout=60)
        finally:
            if att.poll() is None:
                att.kill()
                att.wait(10)
        doc = d.wait_json(180)
        stats = v.stop()
    return doc, stats, json.loads(out)


def test_attacker_flood_cannot_touch_a_signed_flight():
    doc, stats, att = _attacked_flight(signing=True)
    assert att["sent"]["unsigned"] + att["sent"]["wrong_key"] >= 20_000
    assert att["latest_ms"] > 0  # it did learn the vehicle's time from the GCS stream
    c = stats["counters"]
    assert c["unsigned_rejected"] >= 1000 and c["bad_signature"] >= 1000
    # Lockstep: the signed flight is bit-identical to its offline twin (= a clean flight).
    m = run_mirror(AF, helix(), CascadeConfig(), 6.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"] and doc["ise"] == m["ise"]
    assert doc["telemetry_rejected"] == 0


def test_the_same_attacker_wrecks_an_unsigned_flight():
    """Control experiment: the attack above is real; without signing it changes the flight."""
    doc, stats, att = _attacked_flight(signing=False)
    m = run_mirror(AF, helix(), CascadeConfig(), 6.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert stats["counters"].get("unsigned_rejected", 0) == 0
    assert doc["iae"] != m["iae"]


def test_spoofed_telemetry_cannot_steer_a_signed_daemon():
    """The daemon refuses unsigned or forged telemetry that claims to come from the vehicle."""
    doc, stats, att = _attacked_flight(signing=True, mode="telemetry")
    assert att["sent"]["unsigned"] + att["sent"]["wrong_key"] >= 20_000 and att["latest_ms"] > 0
    assert doc["bad_packets"] >= 1000
    m = run_mirror(AF, helix(), CascadeConfig(), 6.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"] and doc["ise"] == m["ise"]
