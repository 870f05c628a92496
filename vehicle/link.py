"""One UDP MAVLink link of the vehicle: bind, send to the peer, parse every datagram alone.

Input the vehicle refuses is counted here (see ``Counters``): ``malformed`` (bad prefix, CRC,
truncated frame, unknown id), ``mavlink1`` (a v1 frame), ``unsigned_rejected`` /
``bad_signature`` / ``replayed`` (with a signing key; replayed = correctly signed but with a
timestamp not newer than that stream's last one, i.e. a captured frame sent again),
``other_target`` (addressed to another system or
component), ``flood`` (a receive call hit its datagram budget, the rest waiting for the next
call, or more than ``flood_rate`` datagrams arrived within one second; 50,000 by default:
a lockstep flight alone sends ~10,000 setpoints a second on this machine).
The link answers its configured target and, if a peer talks to it from another address
(e.g. a ``udpout`` client), that latest sender too.
"""

from __future__ import annotations

import os
import socket
import struct
import time

from quadsto_sitl.mavwire.dialect import MsgId, mavlink
from quadsto_sitl.mavwire.parser import new_parser, parse_datagram
from quadsto_sitl.mavwire.rotating_tlog import RotatingTlogWriter

from quadsto_sitl.mavwire.fastpack import ATTITUDE, LOCAL_POSITION_NED, FramePacker, setpoint_message

from .counters import Counters

# With a key, these may still arrive unsigned; commands, setpoints and PARAM_SET may not.
UNSIGNED_OK = frozenset({MsgId.HEARTBEAT, MsgId.PING, MsgId.PARAM_REQUEST_LIST,
                         MsgId.PARAM_REQUEST_READ, MsgId.REQUEST_DATA_STREAM,
                         MsgId.FILE_TRANSFER_PROTOCOL, MsgId.RADIO_STATUS})


class Link:
    """A bound UDP socket plus its own MAVLink parser/packer (sequence numbers, signing)."""

    def __init__(self, name: str, bind: tuple[str, int], target: tuple[str, int], sysid: int,
                 compid: int, counters: Counters, tlog: RotatingTlogWriter | None = None,
                 signing_key: bytes | None = None, link_id: int = 0,
                 rx_budget: int = 256, flood_rate: int = 50_000) -> None:
        self.name = name
        self.sysid = sysid
        self.compid = compid
        self.counters = counters
        self.tlog = tlog
        self.rx_budget = rx_budget
        self.stopped_at_setpoint = False  # receive() returned after a setpoint, more may wait
        self.flood_rate = flood_rate
        self._window_s = time.monotonic()
        self._window_n = 0
        self.target = (target[0], int(target[1]))
        self.last_sender: tuple[str, int] | None = None
        self.param_list_s = -1e18  # monotonic time of the last full parameter list sent
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        try:
            self.sock.bind((bind[0], int(bind[1])))
        except OSError as exc:
            self.sock.close()
            opt = "--gcs-bind" if name == "gcs" else "--offboard-bind" if name == "offboard" \
                else "bind"
            raise OSError(exc.errno, f"{name} link: cannot bind {bind[0]}:{bind[1]} "
                          f"({exc.strerror}; another vehicle instance or program holds it: "
                          f"give {opt} HOST:PORT, --instance N or port 0)") from None
        self.sock.setblocking(False)
        self._rx_datagrams, self._rx_messages = f"{name}.rx_datagrams", f"{name}.rx_messages"
        self._send_errors = f"{name}.send_errors"
        self.mav = new_parser(sysid, compid, signing_key, link_id, UNSIGNED_OK)
        self._att_packer = FramePacker(ATTITUDE, self.mav)
        self._lpos_packer = FramePacker(LOCAL_POSITION_NED, self.mav)
        self.signed = signing_key is not None

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def fileno(self) -> int:
        return self.sock.fileno()

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped because this socket's receive buffer was full (the
        last column of /proc/net/udp for this socket's inode), or None where unavailable."""
        try:
            inode = str(os.fstat(self.sock.fileno()).st_ino)
            with open("/proc/net/udp") as fh:
                for line in fh:
                    f = line.split()
                    if len(f) > 12 and f[9] == inode:
                        return int(f[-1])
        except (OSError, ValueError):
            return None
        return None

    def close(self) -> None:
        self.sock.close()

    # ---------------------------------------------------------------- sending
    def _next_seq(self) -> None:
        """Advance the link's MAVLink sequence number, as pymavlink's MAVLink.send does after
        each frame (pack() alone does not: the frames all went out as seq 0 before)."""
        self.mav.seq = (self.mav.seq + 1) % 256

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        try:
            buf = msg.pack(self.mav)
        except (struct.error, OverflowError, ValueError, TypeError) as exc:
            # a message that cannot be packed is counted and dropped, never the loop's end
            self.counters.note("pack_error", f"{msg.get_type()}: {type(exc).__name__}: {exc}")
            return b""
        self._next_seq()
        self.send_datagram(buf)
        if self.tlog is not None:
            self.tlog.write_frame(buf)
        return buf

    def send_step(self, time_boot_ms: int, attitude, local_ned) -> bytes:
        """ATTITUDE + LOCAL_POSITION_NED of one control step in ONE datagram (the lockstep hot
        path: one sendto and one wake-up of the controller per step). The frames are
        pymavlink's bytes (mavwire.fastpack); a signing link packs and signs with pymavlink."""
        a = self._att_packer.pack(time_boot_ms, *attitude)
        if a is None:
            a = ATTITUDE(time_boot_ms, *attitude).pack(self.mav)
            self._next_seq()
            frames = (a, LOCAL_POSITION_NED(time_boot_ms, *local_ned).pack(self.mav))
        else:
            self._next_seq()
            frames = (a, self._lpos_packer.pack(time_boot_ms, *local_ned))
        self._next_seq()
        buf = frames[0] + frames[1]
        self.send_datagram(buf)
        if self.tlog is not None:  # one record per frame, as send() writes them
            self.tlog.write_frame(frames[0])
            self.tlog.write_frame(frames[1])
        return buf

    def send_datagram(self, buf) -> None:
        """`buf` (packed frames) to the target and, if another, the latest sender."""
        self._sendto(buf, self.target)
        if self.last_sender is not None and self.last_sender != self.target:
            self._sendto(buf, self.last_sender)

    def _sendto(self, buf: bytes, addr) -> None:
        try:
            self.sock.sendto(buf, addr)
        except OSError:  # nobody listening yet (ICMP refused), buffer full: UDP, carry on
            self.counters.count(self._send_errors)

    # ---------------------------------------------------------------- receiving
    def receive(self, first: tuple | None = None) -> list[mavlink.MAVLink_message]:
        """Read up to rx_budget datagrams (up to the first fast-path setpoint); return the
        messages the vehicle should act on. ``first``: the (data, addr) of a datagram already
        read and counted (the vehicle's lockstep fast path left it), taken as this call's first
        read; (None, None) for a first read that failed."""
        out: list[mavlink.MAVLink_message] = []
        recvfrom, counts, key = self.sock.recvfrom, self.counters.counts, self._rx_datagrams
        self.stopped_at_setpoint = False
        budget = self.rx_budget
        if first is not None:
            budget -= 1
            if first[0] is not None and self._parse(first[0], first[1], out):
                self.stopped_at_setpoint = True
                return out
        for _ in range(budget):
            try:
                data, addr = recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. ECONNREFUSED reported for an earlier send
                continue
            counts[key] += 1
            self._rate_check()
            if self._parse(data, addr, out):
                self.stopped_at_setpoint = True
                return out  # a lockstep setpoint: dispatched before reading on, so the step is
                #             published without a recvfrom that finds nothing (the poll says
                #             at once if more is waiting)
        self.counters.note("flood", f"{self.name} link: more than {self.rx_budget} datagrams "
                           "waiting in one poll")
        return out

    def _rate_check(self) -> None:
        self._window_n += 1
        if self._window_n > self.flood_rate:
            now = time.monotonic()
            if now - self._window_s < 1.0:
                self.counters.note("flood", f"{self.name} link: over {self.flood_rate} "
                                   "datagrams in one second")
            self._window_s = now
            self._window_n = 0

    def _parse(self, data: bytes, addr, out: list) -> bool:
        """Append the messages of one datagram to act on to `out`; whether it was one setpoint
        frame of the fast path, accepted."""
        # The lockstep setpoint (one unsigned frame, good CRC) without pymavlink's per-byte
        # parser; the same message object and the same checks below. A signing link always
        # parses with pymavlink (unsigned setpoints are refused there).
        fast = None if self.signed else setpoint_message(data)
        if fast is not None:  # _accept for a CRC-checked MAVLink 2 frame of a known id
            if self.tlog is not None:
                self.tlog.write_frame(fast._msgbuf)
            ts, tc = fast.target_system, fast.target_component
            if ts not in (0, self.sysid) or (ts == self.sysid and tc not in (0, self.compid)):
                self.counters.note("other_target",
                                   f"{self.name}: {fast.get_type()} for {ts}:{tc}")
            else:
                out.append(fast)
                if addr != self.last_sender:
                    self.last_sender = (addr[0], addr[1])
                self.counters.counts[self._rx_messages] += 1
                return True
            self.counters.counts[self._rx_messages] += 1
            return False
        m = self.mav
        try:
            msgs, left = parse_datagram(m, data)
        except Exception as exc:  # robust parsing should not raise; count it if it does
            self.counters.note("malformed", f"{self.name}: {exc}")
            return False
        if left > 0:
            self.counters.note("malformed", f"{self.name}: truncated frame ({left} bytes)")
        self._accept(msgs, addr, out)
        return False

    def _accept(self, msgs: list, addr, out: list) -> None:
        """Count and filter parsed messages; append those the vehicle acts on to `out`."""
        m = self.mav
        good = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                if "signature" in reason.lower():
                    raw = bytes(msg.data) if hasattr(msg, "data") else b""
                    signed = len(raw) > 2 and raw[0] == mavlink.PROTOCOL_MARKER_V2 and raw[2] & 1
                    kind = "unsigned_rejected"
                    if signed:
                        fails = m.signature_failures
                        kind = fails.popleft() if fails else "bad_signature"
                    self.counters.note(kind, f"{self.name}: {reason}")
                else:
                    self.counters.note("malformed", f"{self.name}: {reason}")
                continue
            if msg.get_msgId() < 0:  # MAVLink_unknown: an id outside the dialect (CRC unchecked)
                self.counters.note("malformed", f"{self.name}: unknown message id")
                continue
            if self.tlog is not None:
                self.tlog.write_frame(msg.get_msgbuf())
            if msg.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V1:
                self.counters.note("mavlink1", f"{self.name}: {msg.get_type()} as MAVLink 1")
                continue
            ts = getattr(msg, "target_system", None)
            tc = getattr(msg, "target_component", None)
            if ts not in (None, 0, self.sysid) or \
                    (ts == self.sysid and tc not in (None, 0, self.compid)):
                self.counters.note("other_target",
                                   f"{self.name}: {msg.get_type()} for {ts}:{tc}")
                continue
            good = True
            out.append(msg)
        if good:
            self.last_sender = (addr[0], addr[1])
        self.counters.count(self._rx_messages, len(msgs))
