"""End to end: the real vehicle process, `quadsto-gcs disturb`, and the offboard daemon.

* lockstep: case 3 pushed over Zenoh at a chosen start_s; the flight's metrics equal those of
  the offline lockstep twin (quadsto_sitl.sitl_mirror) given the same document.
* real time: a world force pushed live lifts the vehicle (seen in LOCAL_POSITION_NED), every
  accepted / rejected document appears in STATUSTEXT, and `show` reports the active set.
"""

from __future__ import annotations

import json
import os
import select
import socket
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl import disturbances  # noqa: E402
from zenoh_support import endpoint, free_port  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


class Vehicle:
    """A `quadsto-vehicle` process on free loopback ports; killed by PID on exit."""

    def __init__(self, *args: str, name: str = "qsitl") -> None:
        self.gcs = udp_socket()
        self.off = udp_socket()
        self.zport = free_port()
        self.name = name
        cmd = [sys.executable, "-m", "vehicle.cli", "--gcs-bind", "127.0.0.1:0",
               "--gcs-target", f"127.0.0.1:{self.gcs.getsockname()[1]}",
               "--offboard-bind", "127.0.0.1:0",
               "--offboard-target", f"127.0.0.1:{self.off.getsockname()[1]}",
               "--zenoh-endpoint", endpoint(self.zport), "--vehicle-name", name, *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.ready = self._ready_line(60.0)

    def _ready_line(self, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.5)
            if r:
                line = self.proc.stdout.readline()
                if not line:
                    break
                ev = json.loads(line)
                if ev.get("event") == "ready":
                    return ev
        self.close()
        raise RuntimeError(f"vehicle not ready: {self.proc.stderr.read().decode()[-2000:]}")

    @property
    def common(self) -> list[str]:
        return ["--connect", endpoint(self.zport), "--vehicle", self.name, "--timeout-s", "20"]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for s in (self.gcs, self.off):
            s.close()


def gcs(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", "disturb", *args],
                          capture_output=True, timeout=timeout_s)


def statustexts(msgs) -> list[str]:
    """STATUSTEXT texts, chunks (id != 0) joined in order."""
    texts, chunks = [], {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        t = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
        if m.id == 0:
            texts.append(t)
        else:
            chunks.setdefault(m.id, []).append((m.chunk_seq, t))
    for parts in chunks.values():
        texts.append("".join(t for _, t in sorted(parts)))
    return texts


def test_case3_over_zenoh_in_lockstep_equals_the_offline_twin(tmp_path):
    from quadsto_sitl.cascade import config_from_mapping
    from quadsto_sitl.params import load_airframe
    from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
    from quadsto_sitl.trajectories import helix

    duration_s, start_s = 4.0, 1.0
    doc = disturbances.case3_document(start_s=start_s, doc_id="case3-live")
    path = tmp_path / "case3.json"
    path.write_text(json.dumps(doc))
    v = Vehicle("--clock", "lockstep", "--control-ms", "4", "--physics-hz", "1000",
                "--sensors", "partial")
    daemon = None
    try:
        r = gcs("file", str(path), *v.common)
        assert r.returncode == 0, r.stderr.decode()
        assert r.stdout.decode().startswith("accepted")
        # the daemon binds the offboard target port our socket holds: free it first
        off_port = v.off.getsockname()[1]
        v.off.close()
        daemon = subprocess.Popen(
            [sys.executable, "-m", "quadsto_sitl.cli", "offboard",
             "--connect", f"udpin:127.0.0.1:{off_port}", "--duration-s", str(duration_s),
             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        out, err = daemon.communicate(timeout=240)
        assert daemon.returncode == 0, err.decode()[-3000:]
        flight = json.loads(out.decode().strip().splitlines()[-1])
        shown = gcs("show", *v.common)
        assert shown.returncode == 0, shown.stderr.decode()
        active = json.loads(shown.stdout)["active"]
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        v.close()
    assert active == disturbances.parse_mapping(doc).to_document()
    assert flight["start_ms"] < start_s * 1000  # the disturbance starts inside the flight
    from dataclasses import fields
    names = {f.name for f in fields(MirrorSetup)}
    rate = {"physics_hz": 1000} if "physics_hz" in names else {"physics_substeps": 4}
    setup = MirrorSetup(control_ms=4, sensors="partial", start_ms=flight["start_ms"], **rate)
    airframe, cfg = load_airframe(None), config_from_mapping({}, "defaults")
    twin = run_mirror(airframe, helix(), cfg, duration_s, setup,
                      disturbance_table=disturbances.parse_mapping(doc).table)
    calm = run_mirror(airframe, helix(), cfg, duration_s, setup)
    for metric in ("ise", "iae"):
        for ch in ("phi", "theta", "psi", "x", "y", "z"):
            assert flight[metric][ch] == pytest.approx(twin[metric][ch], rel=1e-6, abs=0.0), \
                (metric, ch)
    # and the disturbance did act: without it the same flight scores differently
    assert any(abs(calm["iae"][ch] - twin["iae"][ch]) > 1e-3 * twin["iae"][ch]
               for ch in ("phi", "theta", "psi", "x", "y", "z"))


class Collector:
    """Reads a UDP socket on a thread (so the kernel buffer never overflows) and parses MAVLink."""

    def __init__(self, sock: socket.socket) -> None:
        import threading
        self.sock = sock
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.msgs: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if r:
                self.msgs += self.parser.parse_buffer(self.sock.recv(65536)) or []

    def of(self, kind: str) -> list:
        return [m for m in list(self.msgs) if m.get_type() == kind]

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def test_live_force_lifts_the_vehicle_and_statustext_reports_documents():
    v = Vehicle("--clock", "realtime", "--control-ms", "1", "--physics-hz", "1000")
    off, gcs_link = Collector(v.off), Collector(v.gcs)
    try:
        deadline = time.monotonic() + 20
        while not off.of("LOCAL_POSITION_NED") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert abs(off.of("LOCAL_POSITION_NED")[-1].z) < 1e-3  # resting on the ground
        # 30 N up on a 1.4 kg vehicle (weight 13.7 N) for 0.5 s of simulated time
        r = gcs("step", *v.common, "--force", "z", "--amplitude", "30", "--duration-s", "0.5",
                "--id", "lift", "--wait-applied")
        assert r.returncode == 0, r.stderr.decode()
        applied_s = float(r.stdout.decode().split("at sim time ")[1].split()[0])
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any(
                m.time_boot_ms > (applied_s + 1.0) * 1000 for m in off.of("LOCAL_POSITION_NED")):
            time.sleep(0.05)
        zs = [m.z for m in off.of("LOCAL_POSITION_NED") if m.time_boot_ms >= applied_s * 1000]
        assert min(zs) < -0.3  # NED z negative: it went up
        bad = gcs("sinusoid", *v.common, "--channel", "roll", "--amplitude", "99",
                  "--frequency-hz", "1")
        assert bad.returncode == 1 and "above the accel bound" in bad.stderr.decode()
        shown = gcs("show", *v.common)
        assert shown.returncode == 0
        reply = json.loads(shown.stdout)
        assert reply["active"]["id"] == "lift" and reply["sim_time_s"] > applied_s
        assert reply["stats"]["rejected"] == 1 and reply["stats"]["applied"] == 1
        def announced(texts) -> bool:
            return any(t.startswith("Disturbance applied: 1 entries") and "(lift)" in t
                       for t in texts) and any(
                t.startswith("Disturbance rejected: disturbances[0] (sinusoid)") and
                "above the accel bound of 50 rad/s^2" in t for t in texts)

        for link in (off, gcs_link):  # both texts on both links, however late they come
            deadline = time.monotonic() + 10
            while not announced(statustexts(link.of("STATUSTEXT"))) and \
                    time.monotonic() < deadline:
                time.sleep(0.05)
            texts = statustexts(link.of("STATUSTEXT"))
            assert announced(texts), texts
    finally:
        off.stop()
        gcs_link.stop()
        v.close()


def test_flood_of_puts_against_the_real_vehicle():
    from gcs_tools.disturb import DisturbClient

    v = Vehicle("--clock", "realtime", "--control-ms", "1", "--physics-hz", "1000")
    off = Collector(v.off)
    n = 3000
    try:
        with DisturbClient(v.name, connect=endpoint(v.zport)) as cl:
            assert cl.wait_alive(20.0)
            k_before = max((m.time_boot_ms for m in off.of("LOCAL_POSITION_NED")), default=0)
            for i in range(n):
                if i % 3 == 2:
                    payload = b'{"version": 1, "disturbances": [{"type": "step"'  # truncated
                else:
                    payload = json.dumps({"version": 1, "id": f"f{i}", "disturbances": [
                        {"type": "step", "channel": "yaw", "amplitude": 0.001, "start_s": 0.0}]
                        * (1 + i % 5)}).encode()
                cl.put(payload, corr_id=f"f{i}")
            deadline = time.monotonic() + 60
            reply = None
            while time.monotonic() < deadline:
                reply = cl.show(10.0)
                if reply and reply["stats"]["received"] >= n and reply["pending"] == 0:
                    break
                time.sleep(0.2)
        st = reply["stats"]
        assert st["received"] == n and st["accepted"] + st["rejected"] == n
        assert st["rate_limited"] > 0 and reply["pending"] == 0
        active = reply["active"]
        i = int(active["id"][1:])  # the active set is one whole document
        assert len(active["disturbances"]) == 1 + i % 5
        # the vehicle kept stepping through the flood and after it
        k_now = max(m.time_boot_ms for m in off.of("LOCAL_POSITION_NED"))
        assert k_now > k_before and reply["sim_time_s"] * 1000 >= k_before
        assert v.proc.poll() is None
        r = gcs("step", *v.common, "--channel", "z", "--amplitude", "0.1", "--id", "after",
                "--wait-applied")
        assert r.returncode == 0, r.stderr.decode()
    finally:
        off.stop()
        v.close()
