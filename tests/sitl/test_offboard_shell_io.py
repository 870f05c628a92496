"""The daemon's process shell on loopback, driven in-process by a scripted vehicle socket: the
flight loop's one-syscall receive (SO_RCVTIMEO) and the select fallback answer the same
datagrams with the same setpoints, and a quiet socket gives up (after POLL_S), saying so."""

from __future__ import annotations

import math
import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from quadsto_sitl.mavwire.dialect import mavlink  # noqa: E402
from quadsto_sitl.mavwire.fastpack import (ATTITUDE, LOCAL_POSITION_NED,  # noqa: E402
                                           FramePacker, decode_setpoint)
from quadsto_sitl.offboard import events as ev  # noqa: E402
from quadsto_sitl.offboard import shell as sh  # noqa: E402
from quadsto_sitl.offboard.config import DaemonConfig  # noqa: E402
from quadsto_sitl.offboard.supervisor import Phase  # noqa: E402

NAN = math.nan
PARAMS = {"QS_THR_MAX_N": 32.0, "QS_TRQ_R_MAX": 8.0, "QS_TRQ_P_MAX": 8.0, "QS_TRQ_Y_MAX": 0.8,
          "QS_CTRL_MS": 1.0}


class Vehicle:
    """The vehicle's side of the link: heartbeat, parameters, the ARM ack, step datagrams."""

    def __init__(self, shell: sh.OffboardShell) -> None:
        self.shell = shell
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.att = FramePacker(ATTITUDE, self.mav)
        self.lpos = FramePacker(LOCAL_POSITION_NED, self.mav)

    def send(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.shell.address)
        self.mav.seq = (self.mav.seq + 1) % 256

    def step(self, ms: int) -> None:
        a = self.att.pack(ms, 0.01, -0.02, 0.1 + 1e-4 * ms, NAN, NAN, NAN)
        self.mav.seq = (self.mav.seq + 1) % 256
        b = self.lpos.pack(ms, 0.1, 0.2, -0.3 - 1e-4 * ms, NAN, NAN, NAN)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(a + b, self.shell.address)

    def setpoint(self) -> tuple:
        """The next SET_ACTUATOR_CONTROL_TARGET from the daemon (other messages skipped)."""
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            data = self.sock.recv(65535)
            d = decode_setpoint(data)
            if d is not None:
                return d[3], tuple(d[4])
        raise AssertionError("no setpoint")

    def close(self) -> None:
        self.sock.close()


def _flight(receive_timeout: bool, steps: int = 300):
    cfg = DaemonConfig(connect="udpin:127.0.0.1:0", duration_s=10.0, estimates_rate_hz=0)
    shell = sh.OffboardShell(cfg)
    if not receive_timeout:  # what a platform without SO_RCVTIMEO / MSG_DONTWAIT runs
        shell._rcvtimeo = False
        shell.sock.setblocking(False)
    v = Vehicle(shell)
    try:
        shell.execute(shell.sup.begin(time.monotonic()))
        v.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(v.mav))
        shell.poll(1.0)
        shell.tick()
        for name, value in PARAMS.items():
            v.send(mavlink.MAVLink_param_value_message(name.encode(), value, 9, 5, 0).pack(v.mav))
        shell.poll(1.0)  # all five (poll reads everything waiting)
        assert set(shell.sup.params) == set(PARAMS)
        shell.tick()
        ms = 0
        for _ in range(200):  # the pre-arm stream until the daemon arms
            if shell.sup.phase is Phase.ARMING:
                break
            v.step(ms)
            shell.poll(1.0)
            shell.tick()
            v.setpoint()
            ms += 1
        assert shell.sup.phase is Phase.ARMING
        v.send(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
               .pack(v.mav))
        shell.poll(1.0)
        shell.tick()
        assert shell.sup.phase is Phase.TRAJECTORY
        answers = []
        for _ in range(steps):  # the flight loop's own receive, one datagram per step
            v.step(ms)
            assert shell.receive_one()
            shell._flight_span()
            answers.append(v.setpoint())
            ms += 1
            if ms % 100 == 0:  # timers between datagrams, as the flight loop runs them
                shell.tick()
        got = shell.receive_one()  # nothing sent: it waits POLL_S, then says so
        return answers, got, shell.sup.stats.setpoints_sent
    finally:
        v.close()
        shell.close()


def test_receive_timeout_and_select_fallback_fly_the_same_setpoints():
    fast = _flight(True)
    slow = _flight(False)
    assert len(fast[0]) == 300 and fast[0] == slow[0]  # the same controls, stamp by stamp
    assert [t for t, _ in fast[0]] == [1000 * ms for ms in range(fast[0][0][0] // 1000,
                                                                  fast[0][0][0] // 1000 + 300)]
    for answers, got, sent in (fast, slow):
        assert got is False and sent >= 300


@pytest.mark.skipif(not hasattr(socket, "SO_RCVTIMEO") or not hasattr(socket, "MSG_DONTWAIT"),
                    reason="the one-syscall receive needs SO_RCVTIMEO and MSG_DONTWAIT")
def test_the_shell_socket_blocks_with_a_receive_timeout_and_sends_without_blocking():
    shell = sh.OffboardShell(DaemonConfig(connect="udpin:127.0.0.1:0"))
    try:
        assert shell._rcvtimeo and shell.sock.getblocking()
        n = shell.sup.stats.bad_packets
        shell.poll(0.0)  # nothing waiting: a non-blocking receive, nothing handled
        assert shell.receive_one(0.0) is False and shell.sup.stats.bad_packets == n
        shell.send_bytes(b"\xfd" * 20, ("127.0.0.1", 9))  # nobody there: no error, no wait
        shell.execute([ev.Note("io test")])
    finally:
        shell.close()
