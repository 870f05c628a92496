"""Disturbance latency: a tool's Zenoh put -> the physics step at which the disturbance acts.

Starts a real `quadsto-vehicle` in real-time mode, 1 ms control steps, 1 kHz physics, on free
loopback ports, disarmed on the ground. Each trial, once the vehicle is at rest, puts (client
session, congestion control BLOCK) a 5 ms, 30 N upward world-force pulse with no start_s ("at
the next step") and timestamps, on the same monotonic clock:

* acts: the first LOCAL_POSITION_NED (offboard link, one per step) whose vz shows the push,
  i.e. the telemetry of the step the force acted in. An upper bound of put -> step, since it
  includes the vehicle -> benchmark UDP hop (~0.1 ms on loopback);
* applied event: the vehicle's "applied" event for that put, back over Zenoh.

The vehicle's events carry its monotonic clock (same host, same clock), which splits the path
into Zenoh in (put -> callback), waiting for the next step (callback -> poll) and the step plus
the telemetry hop (poll -> telemetry received).

The step reported by the event (sim time) is checked against the telemetry's time_boot_ms.
What the vehicle adds over Zenoh is printed per trial (its callback -> the acting step's
telemetry: the wait for the next step, the step, the UDP hop) and as the end-to-end
percentiles minus the bare baseline's.
Prints p50 / p99 / max in ms and the vehicle's own step-period jitter, next to a baseline
measured in the same run: a bare Zenoh put -> subscriber callback between two sessions (what
the machine's scheduling allows; on a loaded 2-core machine its p99 alone reaches milliseconds).

With --flood N, a separate process then puts N documents as fast as it can while the
benchmark records the vehicle's step telemetry: inter-arrival p50/p99/max and skipped steps
during the flood vs an equally long calm window, plus the vehicle's rejection counters.

    python benchmarks/bench_zenoh.py [--trials 200] [--flood 5000] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs_tools.disturb import DisturbClient  # noqa: E402

PULSE = {"version": 1, "disturbances": [{"type": "step", "target": "force", "axis": "z",
                                         "amplitude": 30.0, "duration_s": 0.005}]}


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Telemetry:
    """Offboard-link reader on its own thread: (monotonic receive time, time_boot_ms, vz)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.lock = threading.Lock()
        self.last = (0.0, 0, 0.0)
        self.rest_count = 0
        self.watch_after = None  # monotonic time; first moving sample after it is recorded
        self.hit = None
        self.record: list | None = None
        self.stop = False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        while not self.stop:
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if not r:
                continue
            data = self.sock.recv(65536)
            now = time.monotonic()
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() != "LOCAL_POSITION_NED":
                    continue
                moving = m.vz < -1e-4  # NED: negative = up
                with self.lock:
                    self.last = (now, m.time_boot_ms, m.vz)
                    if self.record is not None:
                        self.record.append((now, m.time_boot_ms))
                    self.rest_count = 0 if (moving or abs(m.z) > 1e-4) else self.rest_count + 1
                    if self.watch_after is not None and self.hit is None and moving \
                            and now >= self.watch_after:
                        self.hit = (now, m.time_boot_ms)


def zenoh_baseline(samples: int = 300) -> dict:
    """Bare put -> callback latency between two loopback sessions in this process."""
    import zenoh

    from vehicle.zenoh_channel import make_config
    port = free_tcp_port()
    a = zenoh.open(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    b = zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    got, t0, lat = threading.Event(), [0.0], []
    sub = a.declare_subscriber("bench/baseline",
                               lambda _s: (lat.append(time.monotonic() - t0[0]), got.set()))
    time.sleep(0.3)
    try:
        for _ in range(samples + 10):
            got.clear()
            t0[0] = time.monotonic()
            b.put("bench/baseline", b"x", congestion_control=zenoh.CongestionControl.BLOCK)
            got.wait(2.0)
            time.sleep(0.003)
    finally:
        sub.undeclare()
        b.close()
        a.close()
    return percentiles([v * 1e3 for v in lat[10:]])


FLOODER = r"""
import json, sys, time, zenoh
from vehicle.zenoh_channel import make_config
s = zenoh.open(make_config(mode="client", connect=[sys.argv[1]]))
time.sleep(0.5)
print("start", flush=True)
doc = json.dumps({"version": 1, "disturbances": [{"type": "sinusoid", "channel": "roll",
    "amplitude": 0.01, "frequency_hz": 1.0}] * 8}).encode()
t0 = time.monotonic()
for i in range(int(sys.argv[3])):
    s.put(sys.argv[2], doc, congestion_control=zenoh.CongestionControl.BLOCK)
print(json.dumps({"flood_s": time.monotonic() - t0, "bytes": len(doc)}), flush=True)
time.sleep(0.5)
s.close()
"""


def window_stats(rec: list) -> dict:
    t = np.array([r[0] for r in rec])
    k = np.array([r[1] for r in rec])
    if t.size < 3:
        return {"samples": int(t.size)}
    d = np.diff(t) * 1e3
    return {"samples": int(t.size), "interarrival_p50_ms": float(np.percentile(d, 50)),
            "interarrival_p99_ms": float(np.percentile(d, 99)), "interarrival_max_ms": float(d.max()),
            "skipped_steps": int(np.sum(np.maximum(np.diff(k) - 1, 0)))}


def flood_phase(tel: Telemetry, zport: int, name: str, n: int) -> dict:
    """Telemetry from the flood's first put to 0.5 s after its last, then as long calm."""
    p = subprocess.Popen([sys.executable, "-c", FLOODER, f"tcp/127.0.0.1:{zport}",
                          f"quadsto/{name}/disturbance", str(n)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "start"
        with tel.lock:
            tel.record = []
        info = json.loads(p.stdout.readline())
        time.sleep(0.5)
        with tel.lock:
            flood, tel.record = tel.record, []
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    time.sleep(max(0.5, (flood[-1][0] - flood[0][0]) if len(flood) > 1 else 0.5))
    with tel.lock:
        calm, tel.record = tel.record, None
    return {"puts": n, "flooder": info, "during_flood": window_stats(flood),
            "calm_after": window_stats(calm)}


def percentiles(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
            "mean_ms": float(a.mean())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--flood", type=int, default=0, metavar="N",
                    help="then flood the vehicle with N puts from another process")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sys.setswitchinterval(0.0005)  # the reader thread timestamps promptly despite Zenoh's threads

    baseline = zenoh_baseline()
    load = os.getloadavg()
    off = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    off.bind(("127.0.0.1", 0))
    off.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    zport = free_tcp_port()
    name = "qbench"
    cmd = [sys.executable, "-m", "vehicle.cli", "--clock", "realtime", "--control-ms", "1",
           "--physics-hz", "1000", "--gcs-bind", "127.0.0.1:0",
           "--gcs-target", f"127.0.0.1:{gcs.getsockname()[1]}", "--offboard-bind", "127.0.0.1:0",
           "--offboard-target", f"127.0.0.1:{off.getsockname()[1]}",
           "--zenoh-endpoint", f"tcp/127.0.0.1:{zport}", "--vehicle-name", name]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    tel = Telemetry(off)
    client = None
    acts, events, added, mismatched, missed = [], [], [], 0, 0
    parts: dict[str, list] = {"put -> vehicle callback (Zenoh in)": [],
                              "callback -> poll at the next step": [],
                              "poll -> telemetry of that step received": []}
    flood = None
    vehicle_stats = {}
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready.get("event") == "ready", ready
        client = DisturbClient(name, connect=f"tcp/127.0.0.1:{zport}").open()
        if not client.wait_alive(20.0):
            raise SystemExit("vehicle not reachable over Zenoh")
        payload = json.dumps(PULSE).encode()
        for trial in range(args.trials + 5):  # 5 warm-up trials, not counted
            deadline = time.monotonic() + 5.0
            while tel.rest_count < 100 and time.monotonic() < deadline:
                time.sleep(0.01)
            with tel.lock:
                tel.hit = None
                tel.watch_after = time.monotonic()
            t_put = time.monotonic()
            corr = client.put(payload)
            ev, acc, t_ev = None, None, None
            end = time.monotonic() + 5.0
            while ev is None and time.monotonic() < end:
                e = client.next_event(end - time.monotonic())
                if e is None or e.get("id") != corr:
                    continue
                if e["event"] == "accepted":
                    acc = e
                elif e["event"] in ("applied", "superseded", "rejected"):
                    ev, t_ev = e, time.monotonic()
            deadline = time.monotonic() + 2.0
            while tel.hit is None and time.monotonic() < deadline:
                time.sleep(0.0005)
            hit = tel.hit
            if trial < 5:
                continue
            if ev is None or hit is None or acc is None or ev["event"] != "applied":
                missed += 1
                continue
            events.append((t_ev - t_put) * 1e3)
            # the same monotonic clock on one host: split the path at the vehicle's events
            parts["put -> vehicle callback (Zenoh in)"].append((acc["mono_s"] - t_put) * 1e3)
            parts["callback -> poll at the next step"].append(
                (ev["mono_s"] - acc["mono_s"]) * 1e3)
            parts["poll -> telemetry of that step received"].append(
                (hit[0] - ev["mono_s"]) * 1e3)
            acts.append((hit[0] - t_put) * 1e3)
            added.append((hit[0] - acc["mono_s"]) * 1e3)
            # the telemetry of step k+1 shows a force applied during step k -> k+1
            if hit[1] != int(round(ev["sim_time_s"] * 1000)) + 1:
                mismatched += 1
        if args.flood:
            flood = flood_phase(tel, zport, name, args.flood)
    finally:
        tel.stop = True
        if client is not None:
            client.close()
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=10)
            for line in out.splitlines():
                d = json.loads(line)
                if d.get("event") == "stats":
                    vehicle_stats = d
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        off.close()
        gcs.close()
    result = {"benchmark": "zenoh put -> acting step, real time, 1 kHz",
              "put_to_acting_step_telemetry": percentiles(acts) if acts else None,
              "put_to_applied_event": percentiles(events) if events else None,
              "missed": missed, "step_mismatch": mismatched,
              "breakdown": {k: percentiles(v) for k, v in parts.items() if v},
              "zenoh_baseline_put_to_callback": baseline, "loadavg_at_start": load,
              "vehicle_added_after_callback": percentiles(added) if added else None,
              "flood": flood,
              "vehicle_step_jitter": vehicle_stats.get("realtime"),
              "vehicle_zenoh_counters": vehicle_stats.get("zenoh")}
    if args.json:
        print(json.dumps(result))
    else:
        a, e = result["put_to_acting_step_telemetry"], result["put_to_applied_event"]
        print(f"trials {args.trials}: missed {missed}, step mismatch {mismatched}")
        if a:
            print(f"put -> telemetry of the acting step: p50 {a['p50_ms']:.3f} ms  "
                  f"p99 {a['p99_ms']:.3f} ms  max {a['max_ms']:.3f} ms")
        if e:
            print(f"put -> 'applied' event back:        p50 {e['p50_ms']:.3f} ms  "
                  f"p99 {e['p99_ms']:.3f} ms  max {e['max_ms']:.3f} ms")
        for k, v in result["breakdown"].items():
            print(f"  {k:<42} p50 {v['p50_ms']:.3f} ms  p99 {v['p99_ms']:.3f} ms")
        b = result["zenoh_baseline_put_to_callback"]
        print(f"baseline bare Zenoh put -> callback: p50 {b['p50_ms']:.3f} ms  "
              f"p99 {b['p99_ms']:.3f} ms  max {b['max_ms']:.3f} ms  (load avg "
              f"{load[0]:.2f} on {os.cpu_count()} cores)")
        w = result["breakdown"].get("callback -> poll at the next step")
        if w:
            print(f"the vehicle adds over bare Zenoh (its callback -> the physics step the "
                  f"force acts in): p50 {w['p50_ms']:.3f} ms  p99 {w['p99_ms']:.3f} ms; the wait "
                  f"for the next step boundary alone is uniform in [0, 1 ms) at 1 ms steps")
        d = result["vehicle_added_after_callback"]
        if a and d:
            print(f"with the telemetry hop that shows it: per trial (its callback -> the "
                  f"acting step's telemetry) p50 {d['p50_ms']:.3f} ms  p99 {d['p99_ms']:.3f} ms; "
                  f"end to end minus the baseline: p50 {a['p50_ms'] - b['p50_ms']:+.3f} ms  "
                  f"p99 {a['p99_ms'] - b['p99_ms']:+.3f} ms")
        if flood:
            for w in ("during_flood", "calm_after"):
                f = flood[w]
                print(f"{w:>12}: {f['samples']} steps, inter-arrival p50 "
                      f"{f.get('interarrival_p50_ms', 0):.3f} p99 "
                      f"{f.get('interarrival_p99_ms', 0):.3f} max "
                      f"{f.get('interarrival_max_ms', 0):.3f} ms, skipped "
                      f"{f.get('skipped_steps', 0)}")
            print(f"flood: {flood['puts']} puts of {flood['flooder']['bytes']} B in "
                  f"{flood['flooder']['flood_s']:.3f} s; vehicle counters "
                  f"{result['vehicle_zenoh_counters']}")
        j = result["vehicle_step_jitter"] or {}
        if "period_p50_us" in j:
            print(f"vehicle step period: p50 {j['period_p50_us']:.0f} us  "
                  f"p99 {j['period_p99_us']:.0f} us  overruns {j['overruns']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
