"""`quadsto-sitl offboard`: the process around the supervisor, doing only I/O.

One UDP socket, received into the lockstep lane's buffer; the vehicle's plain flying step
answered by the supervisor's lane (`OffboardSupervisor.step_datagram`, lane.py), every other
datagram decoded (the fast telemetry path of quadsto_sitl.mavwire.fastpath, else the
verifying parser) into supervisor events; the supervisor's actions encoded and sent
(setpoints, DEBUG_FLOAT_ARRAY "sto" estimates, commands, parameter requests, heartbeats), written
(the --log CSV) or printed (notes on stderr); at exit the JSON or text summary. SIGINT/SIGTERM
become a Stop event.
"""

from __future__ import annotations

import select
import signal
import socket
import struct
import sys
import time

from ..mavwire.dialect import MsgId, mavlink
from ..mavwire.fastpack import SET_ACTUATOR_CONTROL_TARGET, FramePacker
from ..mavwire.fastpath import ID_ATTITUDE, ID_LPOS, decode_telemetry
from ..mavwire.parser import new_parser, parse_datagram
from ..jit_target import init as init_jit_target
from ..jit_target import release_gc
from ..jsonout import dumps
from ..params import ConfigError
from ..procs import pin_to_cpu
from ..trajectories import by_name
from . import events as ev
from .config import DaemonConfig, add_parser, load_config
from .lane import STEP_BYTES
from .lane import warm_up as warm_lane
from ..offboard_core import warm_up as warm_core
from .runlog import RunLog
from .supervisor import FLYING, OffboardSupervisor

POLL_S = 0.05  # longest wait for a datagram: timers and the stop flag are looked at this often
TICK_S = 0.01  # timers (a Tick event) at most this often while datagrams flow (each event runs
#                the supervisor's timers too): one Tick per control step cost as much as a step


def log(text: str) -> None:
    print(f"offboard: {text}", file=sys.stderr, flush=True)


def decode(mav, data: bytes, addr, fast: bool) -> list:
    """The supervisor events of one datagram (BadPacket for what does not parse)."""
    if fast:
        frames = decode_telemetry(data)
        if frames is not None:
            if len(frames) == 2:  # the vehicle's step: ATTITUDE + LOCAL_POSITION_NED
                (m0, s0, _, ms0, v0), (m1, s1, _, ms1, v1) = frames
                if m0 == ID_ATTITUDE and m1 == ID_LPOS and s0 == s1 and ms0 == ms1:
                    return [ev.TelemetryPair(s0, ms0, v0, v1, addr)]
            return [ev.Telemetry(src, mid == ID_ATTITUDE, ms, v, addr)
                    for mid, src, _comp, ms, v in frames]
    try:
        msgs, left = parse_datagram(mav, data)
    except Exception:  # noqa: BLE001 - a packet that does not parse is counted, not fatal
        return [ev.BadPacket()]
    out = [ev.BadPacket()] if left > 0 else []  # a truncated frame
    for m in msgs:
        mid = m.get_msgId()  # not m.id: STATUSTEXT has a field named id
        if mid < 0:  # MAVLink_bad_data
            out.append(ev.BadPacket())
            continue
        src = m._header.srcSystem
        if mid == ID_ATTITUDE:
            out.append(ev.Telemetry(src, True, m.time_boot_ms, (m.roll, m.pitch, m.yaw,
                                    m.rollspeed, m.pitchspeed, m.yawspeed), addr))
        elif mid == MsgId.LOCAL_POSITION_NED:
            out.append(ev.Telemetry(src, False, m.time_boot_ms,
                                    (m.x, m.y, m.z, m.vx, m.vy, m.vz), addr))
        elif mid == MsgId.HEARTBEAT:
            out.append(ev.Heartbeat(src, m._header.srcComponent, m.type, m.base_mode,
                                    m.system_status, addr))
        elif mid == MsgId.PARAM_VALUE:
            out.append(ev.Parameter(src, m.param_id, m.param_value, addr))
        elif mid == MsgId.COMMAND_ACK:
            out.append(ev.Ack(src, m.command, m.result, addr))
        elif mid == MsgId.STATUSTEXT:
            out.append(ev.StatusText(src, m.text, addr))
        else:
            out.append(ev.OtherMessage(src, addr))
    return out


class OffboardShell:
    """The daemon's socket and outputs around one OffboardSupervisor."""

    def __init__(self, cfg: DaemonConfig, supervisor: OffboardSupervisor | None = None) -> None:
        self.cfg = cfg
        mode, host, port = cfg.endpoint
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        peer = None
        try:
            if mode == "udpin":
                self.sock.bind((host, port))
            else:
                self.sock.bind(("0.0.0.0", 0))
                peer = (socket.gethostbyname(host), port)
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"--connect {cfg.connect}: {exc.strerror or exc}") from None
        # One syscall per datagram in the flight loop: a blocking recvfrom that gives up after
        # POLL_S (SO_RCVTIMEO) instead of select + recvfrom + the recvfrom that finds nothing;
        # every other receive and every send are non-blocking (MSG_DONTWAIT). Elsewhere: select.
        self._rcvtimeo = _set_receive_timeout(self.sock, POLL_S)
        if not self._rcvtimeo:
            self.sock.setblocking(False)
        if supervisor is None:
            airframe, cascade = load_config(cfg)
            supervisor = OffboardSupervisor(cfg, airframe, cascade, peer)
        self.sup = supervisor
        # With a key the vehicle signs everything it sends: unsigned or forged frames (spoofed
        # telemetry, parameters, acks) are refused and counted in bad_packets.
        self.mav = new_parser(cfg.source_system, cfg.source_component, cfg.signing_key)
        self.fast = cfg.signing_key is None  # signed frames need pymavlink's verification
        self._sp_packer = FramePacker(SET_ACTUATOR_CONTROL_TARGET, self.mav)
        self.runlog = RunLog(cfg.log_path, force=cfg.force,
                             inputs=[cfg.config_path] if cfg.config_path else ()) \
            if cfg.log_path else None
        self.flight_wall: list = [None, None, None, None]  # perf and CPU time at start/end
        self._flying = False
        self.stop_requested: str | None = None
        h, p = self.sock.getsockname()[:2]
        log(f"listening on {h}:{p}")  # port 0 in --connect: the one the system chose

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def store_sizes(self) -> dict[str, int]:
        """Entries in every store input can grow: the supervisor's and the signing streams."""
        return {**self.sup.store_sizes(),
                "signing_streams": len(self.mav.signing.stream_timestamps)}

    # -- I/O --------------------------------------------------------------------------------
    def send(self, msg, to=None) -> None:
        self.send_bytes(msg.pack(self.mav), to)

    def send_bytes(self, buf: bytes, to=None) -> None:
        """Send one packed frame; the sequence number advances as pymavlink's send() does."""
        self.mav.seq = (self.mav.seq + 1) % 256
        dest = to or self.sup.peer
        if dest is None:
            return
        try:
            self.sock.sendto(buf, _DONTWAIT, dest)
        except OSError:
            pass  # e.g. ECONNREFUSED from a previous send: UDP, try again next time

    def execute(self, actions) -> None:
        mav, target = self.mav, self.sup.target
        for a in actions:
            kind = type(a)
            if kind is ev.Setpoint:  # every step: pymavlink's bytes without its objects
                frame = self._sp_packer.pack(a.time_boot_ms * 1000, *a.controls, 0, target, 1)
                if frame is None:  # signing: pymavlink packs and signs
                    frame = mav.set_actuator_control_target_encode(
                        a.time_boot_ms * 1000, 0, target, 1, a.controls).pack(mav)
                self.send_bytes(frame)
            elif kind is ev.LogRow:
                if self.runlog is not None:
                    self.runlog.write(a.values)
            elif kind is ev.Estimates:
                msg = mav.debug_float_array_encode(a.time_boot_ms * 1000, b"sto", 1, a.data)
                self.send(msg)
                if self.cfg.estimates_to:
                    self.send(msg, self.cfg.estimates_to)
            elif kind is ev.Command:
                self.send(mav.command_long_encode(target, 1, a.command, 0, a.param1,
                                                  a.param2, a.param3, 0, 0, 0, 0))
            elif kind is ev.ParamRequest:
                self.send(mav.param_request_read_encode(target, 1, a.name.encode(), -1))
            elif kind is ev.SendHeartbeat:
                self.send(mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                               mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mavlink.MAV_STATE_ACTIVE))
            elif kind is ev.Note:
                log(a.text)

    def poll(self, timeout_s: float) -> None:
        """Receive and handle everything readable, waiting at most timeout_s for the first."""
        if self.receive_one(timeout_s):
            while not self.sup.done and self.receive_one(0.0):
                pass

    def receive_one(self, timeout_s: float | None = None) -> bool:
        """Receive and handle one datagram, waiting at most timeout_s (None: POLL_S, the
        flight loop's wait); whether one came."""
        sock, sup = self.sock, self.sup
        rx = sup.lane.rx  # received in place: the lockstep lane reads it there
        try:
            if timeout_s is None and self._rcvtimeo:
                n, addr = sock.recvfrom_into(rx)  # blocks up to POLL_S: one syscall
            else:
                timeout_s = POLL_S if timeout_s is None else timeout_s
                if timeout_s > 0.0 and not select.select([sock], [], [], timeout_s)[0]:
                    return False
                n, addr = sock.recvfrom_into(rx, 0, _DONTWAIT)
        except OSError:  # nothing there (BlockingIOError, a timeout), or an earlier send's ICMP
            return False
        now = time.monotonic()
        # A plain flying step (unsigned link): answered by the supervisor's lockstep lane
        if n == STEP_BYTES and self.fast and sup.step_datagram(n, addr, now, self.mav.seq):
            self.send_bytes(sup.lane.tx)
            if sup.pending():  # a log row or estimates
                self.execute(sup.take_actions())
            return True
        for e in decode(self.mav, rx[:n].tobytes(), addr, self.fast):
            self.execute(sup.handle(e, now))
        return True

    def tick(self) -> None:
        """Timers, the stop flag, and the flight's wall/CPU time span."""
        if self.stop_requested:
            reason, self.stop_requested = self.stop_requested, None
            self.execute(self.sup.handle(ev.Stop(reason), time.monotonic()))
        self.execute(self.sup.handle(ev.Tick(), time.monotonic()))
        self._flight_span()

    def _flight_span(self) -> None:
        """Perf and CPU time when the flying phase starts and ends (the summary's flight_*)."""
        flying = self.sup.phase in FLYING
        if flying != self._flying:
            self._flying = flying
            i = 0 if flying else 1
            self.flight_wall[i], self.flight_wall[i + 2] = time.perf_counter(), time.process_time()
            if flying:
                self.flight_wall[1] = self.flight_wall[3] = None

    def run(self) -> tuple[int, dict]:
        """Fly to the end; (exit code, summary)."""
        sup = self.sup
        self.execute(sup.begin(time.monotonic()))
        last_tick_s = -1e18
        while not sup.done:
            now = time.monotonic()
            if self.stop_requested or now - last_tick_s >= TICK_S:
                last_tick_s = now
                self.tick()
            elif self.receive_one():
                self._flight_span()
            else:
                last_tick_s = -1e18  # nothing for POLL_S: the timers at once
        self.tick()  # closes the flight's time span
        code, doc = self.sup.outcome()
        core, fw = self.sup.core, self.flight_wall
        if fw[1] is not None and core is not None and core.t_s == core.t_s:
            wall = fw[1] - fw[0]
            doc.update(flight_wall_s=wall, flight_cpu_s=fw[3] - fw[2], flight_sim_s=core.t_s,
                       real_time_factor=core.t_s / wall if wall > 0 else None)
        rl = self.runlog
        if rl is not None and rl.rows:
            rl.close()
            doc.update(log=str(rl.path), log_rows=rl.rows)
        return code, doc

    def close(self) -> None:
        if self.runlog is not None:
            self.runlog.close()
        self.sock.close()


_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)


def _set_receive_timeout(sock: socket.socket, timeout_s: float) -> bool:
    """Blocking `sock` whose receives give up after timeout_s (SO_RCVTIMEO), if the platform
    has it and MSG_DONTWAIT for the non-blocking calls; False: leave it to the caller."""
    if not _DONTWAIT or not hasattr(socket, "SO_RCVTIMEO"):
        return False
    sec = int(timeout_s)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                        struct.pack("@ll", sec, int((timeout_s - sec) * 1e6)))
    except OSError:
        return False
    sock.setblocking(True)
    return True


def warm_up(cfg: DaemonConfig) -> None:
    """Load/compile the kernels before talking to the vehicle (no first-step stall)."""
    airframe, cascade = load_config(cfg)
    warm_core(airframe, by_name(cfg.trajectory), cascade)
    warm_lane()


def add_offboard_parser(subparsers) -> None:
    """Register `offboard` on the `quadsto-sitl` sub-command parser."""
    add_parser(subparsers, run_offboard)


def run_offboard(args) -> int:
    """Entry point of `quadsto-sitl offboard` (args: its parsed command line); the exit code."""
    cfg = DaemonConfig.from_args(args)
    if cfg.cpu is not None:
        try:
            pin_to_cpu(cfg.cpu)  # first: the kernels load there too
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    load_config(cfg)  # a bad --config is a usage error before anything compiles
    init_jit_target()  # numba's target without SciPy up front (see jit_target)
    warm_up(cfg)
    release_gc()  # start-up done (quadsto-sitl's main held the collector)
    shell = OffboardShell(cfg)

    def on_signal(signum, _frame):
        shell.stop_requested = signal.Signals(signum).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        code, doc = shell.run()
        if doc.get("error"):
            log(f"error: {doc['error']}")
        if cfg.json:
            print(dumps(doc), flush=True)
        else:
            print_summary(doc)
    finally:
        shell.close()
        for s, h in old.items():
            signal.signal(s, h)
    return code


def print_summary(doc: dict) -> None:
    if doc.get("vehicle_restarts") or doc.get("vehicle_disarmed_in_flight"):
        print(f"vehicle restarted {doc['vehicle_restarts']} and disarmed "
              f"{doc['vehicle_disarmed_in_flight']} time(s) in flight; metrics of the last segment")
    if "position_rms_m" in doc:
        print(f"position RMS over [5 s, end]: {doc['position_rms_m'] * 100:.3f} cm")
        for k in ("ise", "iae", "rms"):
            print(f"{k.upper():4s} " + "  ".join(f"{n} {v:.6f}" for n, v in doc[k].items()))
    print(f"setpoints sent {doc['setpoints_sent']}, telemetry received {doc.get('telemetry_received', 0)}, "
          f"rejected {doc.get('telemetry_rejected', 0)}, lost {doc.get('telemetry_lost', 0)}")
    if doc.get("error"):
        print(f"error: {doc['error']}")
