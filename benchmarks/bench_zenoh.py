"""Disturbance latency: what the vehicle adds over bare Zenoh, put -> callback -> acting step.

Starts a real `quadsto-vehicle` in real-time mode, 1 ms control steps, 1 kHz physics, on free
loopback ports, disarmed on the ground, and next to it a bare Zenoh subscriber in another
process: a Python session with the vehicle channel's config (peer, listening on its own tcp
loopback endpoint, multicast scouting off: ``vehicle.zenoh_channel.make_config``) whose callback
only reads the clock. Two DisturbClient sessions in this process (client mode, as
`quadsto-gcs disturb`) put the same document to each, interleaved trial by trial (the order
alternates). The document is a 5 ms, 30 N upward world-force pulse with no start_s ("at the
next step"); a vehicle trial waits until the vehicle is at rest again. Every put, bare or to
the vehicle, follows the same silence (--gap-s, 100 ms: a put right after another finds the
Zenoh threads of both ends awake and is ~0.3 ms quicker, so unequal gaps bias the comparison)
plus a random 0-2 ms (--seed), so puts land at every phase of the vehicle's 1 ms step cycle.

Every timestamp is ``time.monotonic()``, i.e. CLOCK_MONOTONIC, which on Linux is one clock for
the whole system: a time read in the vehicle or in the bare subscriber can be subtracted from
the put time read here. The bare subscriber sends its callback time back in a UDP datagram;
the vehicle's "accepted" event carries the time its callback began (recv_mono_s) and the time
the document was validated and queued for the step loop (mono_s); its "applied" event the time
of the poll at the start of the step the force acts in. Printed, p50 / p99:

* bare cross-process put -> callback (the baseline), and the old in-process one (two sessions
  in this process) for reference;
* vehicle put -> its callback, and the difference to the bare one (the vehicle process's own
  cost before its callback runs: its step loop holding the GIL, its threads);
* callback -> queued (decode, validation, table build, hand-over to the loop);
* callback -> the acting step's poll: the hand-over plus the wait for the next step boundary,
  which at 1 ms real-time steps is uniform in [0, 1 ms) whatever the vehicle does (the step
  that is then integrated starts at the sim time of the previous boundary, so in sim time the
  force acts from before its arrival);
* put -> acting step, and minus the bare baseline: the total the vehicle adds over bare Zenoh;
* put -> telemetry of the acting step (LOCAL_POSITION_NED whose vz shows the push, an upper
  bound with the vehicle -> benchmark UDP hop); the step is checked against time_boot_ms.

--repeats R runs it R times (a fresh vehicle and subscriber each) and prints the medians over
the repeats next to each run's figures and its load average.

With --flood N, a separate process then puts N documents as fast as it can while the
benchmark records the vehicle's step telemetry: inter-arrival p50/p99/max and skipped steps
during the flood vs an equally long calm window, plus the vehicle's rejection counters.

    python benchmarks/bench_zenoh.py [--trials 200] [--repeats 3] [--flood 5000] [--json]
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
from zenoh_baselines import (BareSubscriber, free_tcp_port, percentiles,  # noqa: E402
                             zenoh_baseline)

PULSE = {"version": 1, "disturbances": [{"type": "step", "target": "force", "axis": "z",
                                         "amplitude": 30.0, "duration_s": 0.005}]}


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


PARTS = ("put -> vehicle callback", "callback -> queued (decode, validate, hand-over)",
         "put -> queued for the next step", "queued -> its step due (the 1 ms grid)", "step due -> its poll (loop late)",
         "callback -> acting step's poll", "put -> acting step's poll",
         "put -> acting step's telemetry", "put -> 'applied' event back")


def vehicle_trial(client: DisturbClient, tel: Telemetry, payload: bytes,
                  phase_s: float) -> tuple:
    """One put to the vehicle: ({part: ms}, step mismatch) or (None, None) if it missed.

    The put waits `phase_s` after the rest check (the bare trial waits as long before its
    put): the quiet gap in it makes every put of both kinds follow as long a silence (a put
    right after another finds Zenoh's threads awake and is quicker), and its random part
    matters since this thread wakes just after the telemetry reader (so just after one of the
    vehicle's steps): without it every put would land at the same point of the 1 ms cycle."""
    deadline = time.monotonic() + 5.0
    while tel.rest_count < 100 and time.monotonic() < deadline:
        time.sleep(0.01)
    with tel.lock:
        tel.hit = None
        tel.watch_after = time.monotonic()
    time.sleep(phase_s)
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
    if ev is None or hit is None or acc is None or ev["event"] != "applied":
        return None, None
    ms = [(acc["recv_mono_s"] - t_put), (acc["mono_s"] - acc["recv_mono_s"]),
          (acc["mono_s"] - t_put), (ev["mono_s"] - acc["recv_mono_s"]), (ev["mono_s"] - t_put), (hit[0] - t_put),
          (t_ev - t_put)]
    got = dict(zip(PARTS[:3] + PARTS[5:], (v * 1e3 for v in ms)))
    got["_grid"] = (acc["mono_s"], ev["mono_s"], ev["sim_time_s"])
    # the telemetry of step k+1 shows a force applied during step k -> k+1
    return got, hit[1] != int(round(ev["sim_time_s"] * 1000)) + 1


def split_at_the_grid(grid: list[tuple], max_lag_s: float = 0.1) -> tuple[list, list]:
    """(queued -> step due, step due -> poll) per trial, ms.

    The real-time clock is due at start + (k+1) T for the step from sim time kT, so poll time -
    sim time is start + T + how late the loop was; its minimum over the trials stands for
    start + T (a loop is never early, and at least once on time). The grid holds until the
    vehicle falls more than `max_lag_s` behind (an overrun: it restarts the grid later), so the
    trials are split where that offset jumps by more, and each part has its own minimum.
    """
    offsets = [poll - sim for _, poll, sim in grid]
    parts, start = [], 0
    for i in range(1, len(offsets) + 1):
        if i == len(offsets) or abs(offsets[i] - offsets[i - 1]) > max_lag_s:
            parts.append((start, i))
            start = i
    wait, late = [], []
    for a, b in parts:
        base = min(offsets[a:b])
        wait += [(base + sim - queued) * 1e3 for queued, _, sim in grid[a:b]]
        late += [(o - base) * 1e3 for o in offsets[a:b]]
    return wait, late


def run_once(args) -> dict:
    """One vehicle, one bare subscriber, args.trials interleaved trials of each."""
    inproc = zenoh_baseline()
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
    env = None
    if args.vehicle_tree:  # an A/B comparison: the vehicle from another checkout
        env = dict(os.environ, PYTHONPATH=os.path.abspath(args.vehicle_tree))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=env)
    tel = Telemetry(off)
    client = bare = None
    parts: dict[str, list] = {k: [] for k in PARTS}
    bare_ms: list[float] = []
    grid: list[tuple] = []
    mismatched = missed = bare_missed = 0
    flood = None
    vehicle_stats = {}
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready.get("event") == "ready", ready
        client = DisturbClient(name, connect=f"tcp/127.0.0.1:{zport}").open()
        if not client.wait_alive(20.0):
            raise SystemExit("vehicle not reachable over Zenoh")
        bare = BareSubscriber()
        payload = json.dumps(PULSE).encode()
        rng = np.random.default_rng(args.seed)
        for trial in range(args.trials + 5):  # 5 warm-up trials, not counted
            first_bare = trial % 2 == 0
            phase_bare_s, phase_vehicle_s = args.gap_s + rng.uniform(0.0, 0.002, 2)
            b = bare.trial(payload, phase_bare_s) if first_bare else None
            got, mismatch = vehicle_trial(client, tel, payload, phase_vehicle_s)
            if not first_bare:
                b = bare.trial(payload, phase_bare_s)
            if trial < 5:
                continue
            if b is None:
                bare_missed += 1
            else:
                bare_ms.append(b)
            if got is None:
                missed += 1
                continue
            grid.append(got.pop("_grid"))
            for k, v in got.items():
                parts[k].append(v)
            mismatched += bool(mismatch)
        if grid:
            parts[PARTS[3]], parts[PARTS[4]] = split_at_the_grid(grid)
        if args.flood:
            flood = flood_phase(tel, zport, name, args.flood)
    finally:
        tel.stop = True
        for c in (bare, client):
            if c is not None:
                c.close()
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
    return {"trials": args.trials, "missed": missed, "bare_missed": bare_missed,
            "step_mismatch": mismatched, "loadavg_at_start": load,
            "loadavg_at_end": os.getloadavg(),
            "bare_cross_process_put_to_callback": percentiles(bare_ms) if bare_ms else None,
            "bare_in_process_put_to_callback": inproc,
            "vehicle": {k: percentiles(v) for k, v in parts.items() if v},
            "flood": flood, "vehicle_step_jitter": vehicle_stats.get("realtime"),
            "vehicle_zenoh_counters": vehicle_stats.get("zenoh")}


def figures(r: dict) -> dict:
    """The headline figures of one run (ms), flat, so repeats can be reduced to medians."""
    f = {}
    b, v = r["bare_cross_process_put_to_callback"], r["vehicle"]
    rows = [("bare cross-process put -> callback", b),
            ("bare in-process put -> callback", r["bare_in_process_put_to_callback"])]
    rows += [(k, v.get(k)) for k in PARTS]
    for label, p in rows:
        if p:
            f[label] = (p["p50_ms"], p["p99_ms"])
    if b and PARTS[0] in v:
        f["vehicle callback - bare callback"] = (
            v[PARTS[0]]["p50_ms"] - b["p50_ms"], v[PARTS[0]]["p99_ms"] - b["p99_ms"])
    for key, label in ((PARTS[2], "before the step: queued - bare callback"),
                       (PARTS[6], "total the vehicle adds (acting step - bare)")):
        if b and key in v:
            f[label] = (v[key]["p50_ms"] - b["p50_ms"], v[key]["p99_ms"] - b["p99_ms"])
    return f


def print_figures(f: dict) -> None:
    for k, (p50, p99) in f.items():
        sign = "+" if k.startswith(("vehicle callback -", "before the step", "total")) else ""
        print(f"  {k:<50} p50 {p50:{sign}7.3f} ms  p99 {p99:{sign}7.3f} ms")


def print_run(r: dict, label: str) -> None:
    la, lb = r["loadavg_at_start"][0], r["loadavg_at_end"][0]
    print(f"{label}: {r['trials']} trials, missed {r['missed']} (bare {r['bare_missed']}), "
          f"step mismatch {r['step_mismatch']}, load avg {la:.2f} -> {lb:.2f} on "
          f"{os.cpu_count()} cores")
    print_figures(figures(r))
    flood = r["flood"]
    if flood:
        for w in ("during_flood", "calm_after"):
            f = flood[w]
            print(f"  {w:>12}: {f['samples']} steps, inter-arrival p50 "
                  f"{f.get('interarrival_p50_ms', 0):.3f} p99 "
                  f"{f.get('interarrival_p99_ms', 0):.3f} max "
                  f"{f.get('interarrival_max_ms', 0):.3f} ms, skipped "
                  f"{f.get('skipped_steps', 0)}")
        print(f"  flood: {flood['puts']} puts of {flood['flooder']['bytes']} B in "
              f"{flood['flooder']['flood_s']:.3f} s; vehicle counters "
              f"{r['vehicle_zenoh_counters']}")
    j = r["vehicle_step_jitter"] or {}
    if "period_p50_us" in j:
        print(f"  vehicle step period: p50 {j['period_p50_us']:.0f} us  "
              f"p99 {j['period_p99_us']:.0f} us  overruns {j['overruns']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=1, help="runs, each with a fresh vehicle")
    ap.add_argument("--flood", type=int, default=0, metavar="N",
                    help="then flood the vehicle with N puts from another process")
    ap.add_argument("--seed", type=int, default=14, help="of the random put phases")
    ap.add_argument("--gap-s", type=float, default=0.1,
                    help="silence before every put (bare and vehicle alike)")
    ap.add_argument("--vehicle-tree", metavar="DIR",
                    help="run the vehicle from this checkout (its events need recv_mono_s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sys.setswitchinterval(0.0005)  # the reader thread timestamps promptly despite Zenoh's threads
    runs = []
    for i in range(args.repeats):
        runs.append(run_once(args))
        if not args.json:
            print_run(runs[-1], f"run {i + 1}/{args.repeats}")
    each = [figures(r) for r in runs]
    medians = {k: [float(np.median([f[k][j] for f in each if k in f])) for j in (0, 1)]
               for k in each[0]}
    if args.json:
        print(json.dumps({"benchmark": "zenoh put -> callback -> acting step, real time, 1 kHz",
                          "runs": runs, "medians_ms_p50_p99": medians}))
        return 0
    if args.repeats > 1:
        loads = ", ".join(f"{r['loadavg_at_start'][0]:.2f}" for r in runs)
        print(f"medians over {args.repeats} runs (load avg at their starts {loads}):")
        print_figures(medians)
    return 0


if __name__ == "__main__":
    sys.exit(main())
