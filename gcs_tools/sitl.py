"""Run a SITL flight from Python: vehicle + offboard daemon + Zenoh disturbances, on loopback.

The pieces behind the pytest plugin (gcs_tools.pytest_plugin) and `quadsto-sitl demo`:

* `GcsRecorder`: a ground-station UDP socket on 127.0.0.1:0 that receives on a thread, keeps
  every message and writes them to a tlog as they arrive.
* `start_vehicle`: a `quadsto-vehicle` process (vehicle.launch) wired to a recorder, its own
  tlog of both links, and optionally its Zenoh channel on a free TCP port.
* `Disturber`: `quadsto-gcs disturb`'s client on that vehicle: send a document, wait for the
  vehicle's accepted / rejected / applied event.
* `fly`: the whole flight; returns a `Flight` (daemon summary, vehicle stats, telemetry,
  tlog and its `gcs_tools.report` analysis).
* `daemon_and_vehicle` / `fly_daemon`: the bare pair for the SITL tests (a daemon on the port
  it chose, a vehicle sending to it, a `vehicle.launch.Peer` as the GCS; no recorder, no tlog),
  and `wait_until` for their bounded waits.

Every process is started by this module and stopped by its PID (SIGTERM, then SIGKILL); every
port is bound as 0 and read back, except the daemon's port when a disturbance must be accepted
before the daemon starts (then a just-freed port, `vehicle.launch.free_udp_port`). Every wait
is bounded.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from quadsto_sitl import jsonout
from quadsto_sitl.mavwire.parser import new_parser, parse_datagram
from quadsto_sitl.mavwire.statustext import StatusTextAssembler
from quadsto_sitl.mavwire.tlog import TlogWriter
from quadsto_sitl.offboard_launch import OffboardHandle, launch_offboard
from quadsto_sitl.procs import free_port
from quadsto_sitl.safe_output import write_text
from quadsto_sitl.trajectories import by_name as trajectory_by_name
from vehicle.launch import Peer, VehicleHandle, free_udp_port, launch_vehicle

from .disturb import DisturbClient
from .report import analyse
from .tlog import load_flight

__all__ = ["GcsRecorder", "SitlVehicle", "Disturber", "Flight", "start_vehicle", "fly",
           "free_tcp_port", "push_disturbance_process", "SitlError", "VEHICLE_1KHZ",
           "daemon_and_vehicle", "fly_daemon", "wait_until"]

VEHICLE_1KHZ = ("--control-ms", "1", "--physics-hz", "4000")  # the lockstep tests' vehicle


class SitlError(RuntimeError):
    """A SITL process did not start, answer or finish in time; the message says which."""


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (for Zenoh, which needs a number to listen on;
    quadsto_sitl.procs.free_port)."""
    return free_port("tcp", host)


class GcsRecorder:
    """A GCS endpoint on 127.0.0.1:0: receives on a thread, keeps messages, writes a tlog.

    Parameters
    ----------
    tlog_path : path or None
        Where to record (frames as received, with their receive time).
    max_messages : int
        Messages kept in memory (oldest dropped beyond; the tlog keeps everything).
    forward_to : (host, port) or None
        Also relay the vehicle's datagrams there (e.g. QGroundControl on 127.0.0.1:14550) and
        that peer's datagrams back to the vehicle, so a ground station can watch and talk.
    force : bool
        Replace an existing `tlog_path` (else refused: safe_output.OutputError).
    """

    def __init__(self, tlog_path: str | Path | None = None, max_messages: int = 500_000,
                 forward_to: tuple[str, int] | None = None, force: bool = False) -> None:
        self.tlog = TlogWriter(tlog_path, force=force, what="gcs tlog") if tlog_path else None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.max_messages = max_messages
        self.messages: list = []
        self.vehicle_addr: tuple[str, int] | None = None
        self.forward_to = forward_to
        self.relayed = 0
        self._mav = new_parser(255, 190)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            if self.forward_to is not None:
                if addr == self.forward_to:  # the ground station talks to the vehicle
                    if self.vehicle_addr is not None:
                        self._relay(data, self.vehicle_addr)
                    continue
                self._relay(data, self.forward_to)
            now = time.time()
            msgs = [m for m in parse_datagram(self._mav, data)[0] if m.get_type() != "BAD_DATA"]
            with self._cv:
                for m in msgs:
                    if self.tlog is not None:
                        self.tlog.write_message(m, now)
                    if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                        self.vehicle_addr = addr
                self.messages.extend(msgs)
                if len(self.messages) > self.max_messages:
                    del self.messages[:len(self.messages) - self.max_messages]
                self._cv.notify_all()

    def _relay(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
            self.relayed += 1
        except OSError:
            pass  # nobody listening there: watching is optional

    def latest_time_boot_s(self) -> float | None:
        """time_boot_ms of the newest LOCAL_POSITION_NED, in seconds (None before any)."""
        with self._cv:
            for m in reversed(self.messages):
                if m.get_type() == "LOCAL_POSITION_NED":
                    return m.time_boot_ms / 1000.0
        return None

    def of(self, kind: str) -> list:
        """Every kept message of type `kind` (e.g. "HEARTBEAT")."""
        with self._cv:
            return [m for m in self.messages if m.get_type() == kind]

    def wait_for(self, kind: str, cond=None, timeout_s: float = 10.0):
        """The first kept message of `kind` meeting `cond` (waiting up to timeout_s), or None."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cv:
            while True:
                for m in self.messages[seen:]:
                    if m.get_type() == kind and (cond is None or cond(m)):
                        return m
                seen = len(self.messages)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(min(left, 0.1))

    def statustexts(self) -> list[str]:
        """STATUSTEXT texts in arrival order, MAVLink 2 chunks (id != 0) joined (unfinished
        ones last, as far as they came)."""
        texts = StatusTextAssembler()
        out = [t for t in map(texts.feed, self.of("STATUSTEXT")) if t is not None]
        return out + texts.pending()

    def send(self, msg) -> None:
        """Send a message to the vehicle's GCS port (after its first HEARTBEAT arrived)."""
        if self.vehicle_addr is None:
            raise SitlError("no HEARTBEAT from the vehicle yet: nowhere to send")
        self.sock.sendto(msg.pack(self._mav), self.vehicle_addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()
        if self.tlog is not None:
            self.tlog.close()


@dataclass
class SitlVehicle:
    """A running vehicle and its ground-station recorder."""

    handle: VehicleHandle
    gcs: GcsRecorder
    tlog_path: Path | None
    zenoh_endpoint: str | None
    name: str

    @property
    def pid(self) -> int:
        return self.handle.pid

    @property
    def sysid(self) -> int:
        return int(self.handle.ready["sysid"])

    def stop(self) -> dict | None:
        """Stop the process by PID and the recorder; returns the vehicle's stats line."""
        stats = self.handle.stop()
        self.gcs.close()
        return stats


def start_vehicle(*args: str, out_dir: str | Path, offboard_port: int | None = None,
                  zenoh: bool = False, name: str = "quad1", ready_timeout_s: float = 60.0,
                  forward_gcs_to: tuple[str, int] | None = None,
                  zenoh_endpoint: str | None = None, force: bool = False) -> SitlVehicle:
    """Start `quadsto-vehicle ARGS` on loopback: GCS link to a new recorder (gcs.tlog in
    out_dir; relaying to `forward_gcs_to` if given), its own tlog (vehicle.tlog), offboard
    link to `offboard_port`, Zenoh if asked (on `zenoh_endpoint`, default a free port).
    Existing tlogs in out_dir are refused (safe_output.OutputError) unless `force`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gcs = GcsRecorder(out / "gcs.tlog", forward_to=forward_gcs_to, force=force)
    tlog = out / "vehicle.tlog"
    extra = ["--tlog", str(tlog), "--vehicle-name", name, *(["--force"] if force else [])]
    endpoint = None
    if zenoh:
        endpoint = zenoh_endpoint or f"tcp/127.0.0.1:{free_tcp_port()}"
        extra += ["--zenoh-endpoint", endpoint]
    try:
        handle = launch_vehicle(*extra, *args, gcs_target=gcs.port, offboard_target=offboard_port,
                                no_zenoh=not zenoh, timeout_s=ready_timeout_s)
    except Exception:
        gcs.close()
        raise
    return SitlVehicle(handle, gcs, tlog, endpoint, name)


class Disturber:
    """Zenoh handle on one vehicle's disturbance keys (gcs_tools.disturb.DisturbClient)."""

    def __init__(self, vehicle: SitlVehicle, alive_timeout_s: float = 20.0) -> None:
        if vehicle.zenoh_endpoint is None:
            raise SitlError("this vehicle runs without Zenoh: start it with zenoh=True")
        self.client = DisturbClient(vehicle.name, connect=vehicle.zenoh_endpoint).open()
        if not self.client.wait_alive(alive_timeout_s):
            self.client.close()
            raise SitlError(f"vehicle {vehicle.name!r} not reachable over Zenoh at "
                            f"{vehicle.zenoh_endpoint} within {alive_timeout_s:g} s")

    def send(self, document, timeout_s: float = 10.0, applied: bool = False) -> dict:
        """Put a document (dict, str or bytes); the vehicle's answer event (SitlError if none)."""
        payload = (jsonout.dumps(document) if isinstance(document, dict) else document)
        payload = payload.encode() if isinstance(payload, str) else payload
        corr = document.get("id") if isinstance(document, dict) else None
        ev = self.client.send(payload, timeout_s=timeout_s, applied=applied, corr_id=corr)
        if ev is None:
            raise SitlError(f"no answer from the vehicle within {timeout_s:g} s")
        return ev

    def clear(self, timeout_s: float = 10.0) -> dict:
        ev = self.client.send(b"", timeout_s=timeout_s, clear=True)
        if ev is None:
            raise SitlError(f"no answer to clear within {timeout_s:g} s")
        return ev

    def show(self, timeout_s: float = 5.0) -> dict | None:
        """Active set, simulated time and counters from the vehicle's queryable."""
        return self.client.show(timeout_s)

    def close(self) -> None:
        self.client.close()


def push_disturbance_process(vehicle: SitlVehicle, document: dict, path: str | Path,
                             timeout_s: float = 30.0, force: bool = False) -> dict:
    """Put `document` with a `quadsto-gcs disturb file` process (a real Zenoh client); returns
    {"event": "accepted"|"rejected", "output": ...}. The process is killed by PID on timeout.
    The document is written to `path` first (an existing file refused unless `force`)."""
    if vehicle.zenoh_endpoint is None:
        raise SitlError("this vehicle runs without Zenoh: start it with zenoh=True")
    write_text(path, jsonout.dumps(document, indent=2), force=force, what="disturbance file")
    cmd = [sys.executable, "-m", "gcs_tools.cli", "disturb", "file", str(path),
           "--zenoh-endpoint", vehicle.zenoh_endpoint, "--vehicle-name", vehicle.name,
           "--timeout-s", str(timeout_s / 2)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise SitlError(f"quadsto-gcs disturb did not finish in {timeout_s:g} s") from None
    except BaseException:  # Ctrl-C: the client goes too
        proc.kill()
        proc.wait()
        raise
    if proc.returncode == 0:
        return {"event": "accepted", "output": out.strip(), "pid": proc.pid}
    if proc.returncode == 1:
        return {"event": "rejected", "reason": err.strip(), "pid": proc.pid}
    raise SitlError(f"quadsto-gcs disturb failed (exit {proc.returncode}): {err.strip()}")


@dataclass
class Flight:
    """What a flight left: summaries, telemetry and the tlogs (see `analysis`)."""

    out_dir: Path
    summary: dict                 # the daemon's --json summary (metrics, counters)
    vehicle_stats: dict | None
    vehicle: SitlVehicle
    daemon_exit: int | None
    disturbance_event: dict | None = None
    trajectory: str = "helix"
    wall_s: float = 0.0
    daemon_pid: int | None = None
    _analysis: object = field(default=None, repr=False)

    @property
    def tlog(self) -> Path:
        """The vehicle's tlog (both links, every control step)."""
        return self.vehicle.tlog_path

    @property
    def gcs_tlog(self) -> Path:
        """What the ground station received (GCS-rate streams)."""
        return Path(self.out_dir) / "gcs.tlog"

    @property
    def telemetry(self) -> GcsRecorder:
        return self.vehicle.gcs

    @property
    def metrics(self) -> dict:
        return self.summary

    def analysis(self):
        """gcs_tools.report.analyse of the vehicle tlog over the daemon's trajectory window."""
        if self._analysis is None:
            self._analysis = analyse(load_flight(self.tlog), trajectory_by_name(self.trajectory),
                                     duration_s=self.summary.get("duration_s"))
        return self._analysis


def fly(out_dir: str | Path, *, duration_s: float = 6.0, trajectory: str = "helix",
        vehicle_args: tuple = (), daemon_args: tuple = (), disturbance: dict | None = None,
        zenoh: bool | None = None, timeout_s: float = 180.0, on_vehicle=None,
        on_running=None, keep_vehicle: bool = False, disturb_process: bool = False,
        forward_gcs_to: tuple[str, int] | None = None,
        zenoh_endpoint: str | None = None, force: bool = False) -> Flight:
    """Fly one trajectory with the offboard daemon; return when the daemon exits.

    disturbance : a document accepted by the vehicle before the daemon starts (give it a
        `start_s` inside the flight; absent start_s means the first step).
    on_vehicle(vehicle) : called once the vehicle is ready, before the daemon starts.
    on_running(vehicle, daemon) : called once the daemon runs; it may watch or stop it.
    keep_vehicle : leave the vehicle running (the caller stops it: Flight.vehicle.stop()).
    disturb_process : put the disturbance with a `quadsto-gcs disturb` process instead of an
        in-process Zenoh session.
    forward_gcs_to : relay the GCS link to this (host, port), e.g. ("127.0.0.1", 14550).
    zenoh_endpoint : the vehicle's Zenoh listen endpoint (default: a free port).
    force : replace the files of an earlier flight in out_dir (else safe_output.OutputError).
    """
    out = Path(out_dir)
    zenoh = bool(disturbance) if zenoh is None else zenoh
    dargs = ["--json", "--duration-s", str(duration_s), "--trajectory", trajectory,
             *daemon_args]
    t0 = time.monotonic()
    daemon: OffboardHandle | None = None
    vehicle: SitlVehicle | None = None
    event = None
    try:
        if disturbance is None:
            daemon = launch_offboard(*dargs)
            vehicle = start_vehicle(*vehicle_args, out_dir=out, offboard_port=daemon.port,
                                    zenoh=zenoh, forward_gcs_to=forward_gcs_to,
                                    zenoh_endpoint=zenoh_endpoint, force=force)
            if on_vehicle is not None:
                on_vehicle(vehicle)
        else:
            port = free_udp_port()
            vehicle = start_vehicle(*vehicle_args, out_dir=out, offboard_port=port, zenoh=True,
                                    forward_gcs_to=forward_gcs_to, zenoh_endpoint=zenoh_endpoint,
                                    force=force)
            if disturb_process:
                event = push_disturbance_process(vehicle, disturbance, out / "disturbance.json",
                                                 force=force)
            else:
                d = Disturber(vehicle)
                try:
                    event = d.send(disturbance)
                finally:
                    d.close()
            if event.get("event") == "rejected":
                raise SitlError(f"disturbance rejected: {event.get('reason')}")
            if on_vehicle is not None:
                on_vehicle(vehicle)
            daemon = launch_offboard(*dargs, "--connect", f"udpin:127.0.0.1:{port}")
        if on_running is not None:
            on_running(vehicle, daemon)
        try:
            summary = daemon.wait_json(timeout_s)
        except RuntimeError as exc:
            raise SitlError(str(exc)) from None
        code = daemon.returncode
        stats = None if keep_vehicle else vehicle.stop()
        return Flight(out, summary, stats, vehicle, code, event, trajectory,
                      time.monotonic() - t0, daemon.pid)
    except BaseException:
        if vehicle is not None:
            vehicle.stop()
        raise
    finally:
        if daemon is not None:
            daemon.stop()


@contextmanager
def daemon_and_vehicle(vehicle_args=(), daemon_args=(), gcs: Peer | None = None):
    """Yield (daemon, vehicle, gcs_peer): the daemon first, on a port it chose (with --json),
    then a vehicle sending its offboard link there and its GCS link to `gcs` (default: a new
    Peer). Both processes are stopped by PID on the way out."""
    peer = Peer() if gcs is None else gcs
    try:
        with launch_offboard("--json", *daemon_args) as d:
            with launch_vehicle(*vehicle_args, gcs_target=peer.port, offboard_target=d.port) as v:
                yield d, v, peer
    finally:
        if gcs is None:
            peer.close()


def fly_daemon(vehicle_args=(), daemon_args=(), timeout_s: float = 180.0
               ) -> tuple[dict, dict | None, str, int | None]:
    """One bare flight to the daemon's exit: (summary, vehicle stats, daemon stderr, exit code)."""
    with daemon_and_vehicle(vehicle_args, daemon_args) as (d, v, _):
        doc = d.wait_json(timeout_s)
        stats = v.stop()
        return doc, stats, d.stderr(), d.returncode


def wait_until(cond, timeout_s: float, what: str) -> None:
    """Poll cond() every 20 ms; TimeoutError(what) after timeout_s."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError(what)
        time.sleep(0.02)
