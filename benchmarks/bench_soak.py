"""Soak: a real-time vehicle + daemon for minutes, with Zenoh disturbances changing every few s.

Starts `quadsto-vehicle --clock realtime` (default 4 ms control steps, 1 kHz RK4 physics,
partial sensors, Zenoh channel on a free TCP port) and `quadsto-sitl offboard` flying a
figure-8 for the whole soak, a GCS socket that records the vehicle's GCS telemetry, and a Zenoh
client that replaces the disturbance set every `--disturb-every-s` seconds (sinusoid, step,
gust and band-limited noise in turn, on varying channels and amplitudes, plus a clear now and
then). Every `--sample-s` it records the resident memory (VmRSS) of both processes.

Prints, at the end:

* memory: RSS of vehicle and daemon over time, growth after the warm-up (``--warmup-s``,
  default 60 s: caches, allocator arenas) and its slope, end to end and least squares (the
  latter is the one to read in a short run: ``--minutes 3 --sample-s 5``);
* telemetry gaps: as the daemon counts them (no sample for > its telemetry timeout), samples
  it lost (holes in time_boot_ms), and on the GCS side the largest ATTITUDE inter-arrival and
  how many exceeded 3 nominal periods;
* setpoint misses: vehicle steps that ran without a fresh setpoint (real time: steps minus
  setpoints received, accepted or ignored while disarmed), the vehicle's step-period jitter
  and overruns;
* disturbances: documents put, accepted, applied, rejected; the daemon's tracking RMS.

    python benchmarks/bench_soak.py [--minutes 10] [--control-ms 4] [--json]
    python benchmarks/bench_soak.py --minutes 3 --sample-s 5 --warmup-s 30   # RSS slope only

A vehicle slope near 0 is the expected result (0.01 MiB/min at 3 min, 4 ms, 1 kHz); it was
+0.6 MiB/min while the per-second stats file computed jitter statistics in record-sized
temporaries (see vehicle/clock.py).

Loopback only, free ports, every process stopped by its PID.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs_tools.disturb import DisturbClient  # noqa: E402
from gcs_tools.sitl import free_tcp_port  # noqa: E402
from quadsto_sitl.offboard_launch import launch_offboard  # noqa: E402
from vehicle.launch import launch_vehicle  # noqa: E402


def rss_kib(pid: int) -> int | None:
    """Resident set size of a process (kB), or None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


class GcsWatch:
    """Receives the vehicle's GCS link on a thread; keeps ATTITUDE inter-arrival statistics."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.n_attitude = 0
        self.last_s: float | None = None
        self.gaps: list[float] = []  # every inter-arrival (s); ~50 Hz x 600 s = 30k floats
        self.statustexts = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            now = time.monotonic()
            m = self.mav
            m.buf, m.buf_index = bytearray(), 0
            for msg in m.parse_buffer(data) or []:
                t = msg.get_type()
                if t == "ATTITUDE":
                    if self.last_s is not None:
                        self.gaps.append(now - self.last_s)
                    self.last_s = now
                    self.n_attitude += 1
                elif t == "STATUSTEXT":
                    self.statustexts += 1

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)
        self.sock.close()


def document(i: int) -> dict:
    """The i-th disturbance set: a different type, channel and size each time."""
    ch = ("x", "y", "z", "roll", "pitch", "yaw")[i % 6]
    lin = ch in ("x", "y", "z")
    a = (0.3 + 0.1 * (i % 5)) if lin else (0.2 + 0.05 * (i % 4))
    kind = i % 5
    if kind == 0:
        e = {"type": "sinusoid", "channel": ch, "amplitude": a, "frequency_hz": 0.2 + 0.1 * (i % 7)}
    elif kind == 1:
        e = {"type": "step", "channel": ch, "amplitude": 0.5 * a, "duration_s": 2.0}
    elif kind == 2:
        e = {"type": "gust", "channel": ch, "amplitude": a, "length_s": 1.5}
    elif kind == 3:
        e = {"type": "noise", "channel": ch, "amplitude": 0.5 * a, "cutoff_hz": 2.0, "seed": i}
    else:
        return {"version": 1, "id": f"soak-{i}", "disturbances": []}  # a clear
    second = {"type": "sinusoid", "target": "force", "axis": ("x", "y")[i % 2],
              "amplitude": 0.3, "frequency_hz": 0.5}
    return {"version": 1, "id": f"soak-{i}", "disturbances": [e, second]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--control-ms", type=int, default=4)
    ap.add_argument("--physics-hz", type=int, default=1000)
    ap.add_argument("--disturb-every-s", type=float, default=3.0)
    ap.add_argument("--sample-s", type=float, default=10.0, help="RSS sampling period")
    ap.add_argument("--warmup-s", type=float, default=60.0,
                    help="RSS samples before this are warm-up, left out of the slope")
    ap.add_argument("--json", action="store_true", help="also print one JSON object")
    a = ap.parse_args(argv)
    if not (a.minutes > 0 and math.isfinite(a.minutes)):
        ap.error("--minutes must be > 0")
    soak_s = a.minutes * 60.0
    tmp = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    stats_file = tmp / "vehicle-stats.json"
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    gcs = GcsWatch()
    rss: list[tuple[float, int | None, int | None]] = []
    puts = {"sent": 0, "accepted": 0, "rejected": 0, "no_answer": 0}
    t0 = time.monotonic()
    with launch_offboard("--json", "--trajectory", "figure8", "--duration-s", f"{soak_s:.0f}",
                         "--estimates-rate-hz", "0") as d:
        with launch_vehicle("--clock", "realtime", "--control-ms", str(a.control_ms),
                            "--physics-hz", str(a.physics_hz), "--sensors", "partial",
                            "--zenoh-endpoint", endpoint, "--stats-file", str(stats_file),
                            no_zenoh=False, gcs_target=gcs.port, offboard_target=d.port) as v:
            name = v.ready["zenoh"]["vehicle"]
            client = DisturbClient(name, connect=endpoint).open()
            try:
                if not client.wait_alive(20.0):
                    raise RuntimeError("vehicle not reachable over Zenoh")
                t0 = time.monotonic()
                next_put, next_rss, i = t0 + 2.0, t0, 0
                hard_end = t0 + soak_s + 180.0  # the daemon exits after the figure-8; bound it
                while d.returncode is None and time.monotonic() < hard_end:
                    now = time.monotonic()
                    if now >= next_rss:
                        rss.append((now - t0, rss_kib(v.pid), rss_kib(d.pid)))
                        next_rss += a.sample_s
                    if now >= next_put and now - t0 < soak_s:
                        doc = document(i)
                        corr = client.put(json.dumps(doc).encode(), corr_id=doc["id"])
                        puts["sent"] += 1
                        ev = client.wait_for(corr, 5.0)
                        key = "no_answer" if ev is None else (
                            "rejected" if ev.get("event") == "rejected" else "accepted")
                        puts[key] += 1
                        i += 1
                        next_put += a.disturb_every_s
                    time.sleep(0.05)
                rss.append((time.monotonic() - t0, rss_kib(v.pid), rss_kib(d.pid)))
                summary = d.wait_json(60)
            finally:
                client.close()
            vstats = v.stop()
    gcs.close()
    wall_s = time.monotonic() - t0
    return report(a, soak_s, wall_s, rss, summary, vstats, gcs, puts)


def _lsq_slope(pts) -> float:
    """Least-squares slope (MiB/min) of (t_s, MiB) points; nan with fewer than 3."""
    if len(pts) < 3:
        return math.nan
    mt = sum(t for t, _ in pts) / len(pts)
    mr = sum(r for _, r in pts) / len(pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    return math.nan if den <= 0 else 60.0 * sum((t - mt) * (r - mr) for t, r in pts) / den


def _growth(rss, col: int, after_s: float = 60.0) -> tuple[float, float, float, float, float]:
    """(first, last, growth after warm-up, slope per minute, least-squares slope per minute)
    in MiB for one column."""
    pts = [(row[0], row[1 + col] / 1024) for row in rss if row[1 + col] is not None]
    if not pts:
        return (math.nan,) * 5
    warm = [p for p in pts if p[0] >= after_s] or pts
    slope = 0.0
    if len(warm) >= 2 and warm[-1][0] > warm[0][0]:
        slope = (warm[-1][1] - warm[0][1]) / ((warm[-1][0] - warm[0][0]) / 60.0)
    return pts[0][1], pts[-1][1], warm[-1][1] - warm[0][1], slope, _lsq_slope(warm)


def report(a, soak_s, wall_s, rss, summary, vstats, gcs, puts) -> int:
    c = vstats.get("counters", {}) if vstats else {}
    steps = vstats.get("steps", 0) if vstats else 0
    accepted = c.get("setpoint_accepted", 0)
    ignored = c.get("setpoint_ignored_disarmed", 0) + c.get("setpoint_ignored_failsafe", 0)
    rt = (vstats or {}).get("realtime", {})
    gaps = sorted(gcs.gaps)
    nominal = 1.0 / 50.0
    late = sum(1 for g in gaps if g > 3 * nominal)
    print(f"soak: {wall_s / 60:.1f} min wall, control {a.control_ms} ms, physics "
          f"{a.physics_hz} Hz, disturbance change every {a.disturb_every_s:g} s")
    print("\nmemory (RSS, MiB)")
    print(f"{'t (s)':>8} {'vehicle':>9} {'daemon':>9}")
    step = max(1, len(rss) // 12)
    for t, rv, rd in rss[::step] + ([rss[-1]] if (len(rss) - 1) % step else []):
        f = lambda k: f"{k / 1024:9.1f}" if k is not None else "     gone"  # noqa: E731
        print(f"{t:8.0f} {f(rv)} {f(rd)}")
    gv, gd = _growth(rss, 0, a.warmup_s), _growth(rss, 1, a.warmup_s)
    for name, g in (("vehicle", gv), ("daemon", gd)):
        print(f"{name}: {g[0]:.1f} -> {g[1]:.1f} MiB; after {a.warmup_s:g} s {g[2]:+.2f} MiB "
              f"({g[3]:+.3f} MiB/min end to end, {g[4]:+.3f} MiB/min least squares)")
    print("\ntelemetry")
    print(f"daemon: gaps {summary.get('telemetry_gaps')}, samples lost "
          f"{summary.get('telemetry_lost')}, received {summary.get('telemetry_received')}, "
          f"rejected {summary.get('telemetry_rejected')}, resyncs {summary.get('resyncs')}")
    if gaps:
        p99 = gaps[min(len(gaps) - 1, int(0.99 * len(gaps)))]
        print(f"GCS ATTITUDE: {gcs.n_attitude} received, inter-arrival p50 "
              f"{gaps[len(gaps) // 2] * 1e3:.1f} ms, p99 {p99 * 1e3:.1f} ms, max "
              f"{gaps[-1] * 1e3:.1f} ms, {late} over {3 * nominal * 1e3:.0f} ms")
    print("\nsetpoints")
    miss = max(0, steps - accepted - ignored)
    print(f"vehicle steps {steps}, setpoints accepted {accepted} (+{ignored} while disarmed), "
          f"steps without a fresh "
          f"setpoint {miss} ({100.0 * miss / max(steps, 1):.2f} %), daemon sent "
          f"{summary.get('setpoints_sent')}")
    if rt:
        print(f"vehicle step period p50 {rt.get('period_p50_us', math.nan):.0f} us, p99 "
              f"{rt.get('period_p99_us', math.nan):.0f} us, |dev| max "
              f"{rt.get('abs_dev_max_us', math.nan):.0f} us, overruns {rt.get('overruns')}")
    z = (vstats or {}).get("zenoh", {})
    print("\ndisturbances")
    print(f"put {puts['sent']}, answered accepted {puts['accepted']}, rejected "
          f"{puts['rejected']}, unanswered {puts['no_answer']}; vehicle: applied "
          f"{z.get('applied')}, cleared {z.get('cleared')}, rejected {z.get('rejected')}")
    pr = summary.get("position_rms_m")
    print(f"daemon position RMS {pr if pr is None else f'{pr * 100:.2f} cm'}, "
          f"error {summary.get('error')}, vehicle failsafe seen "
          f"{summary.get('vehicle_failsafe_seen')}")
    if a.json:
        print(json.dumps({"wall_s": wall_s, "rss": rss, "vehicle_growth_mib": gv[2],
                          "daemon_growth_mib": gd[2],
                          "vehicle_slope_mib_per_min": gv[4], "daemon_slope_mib_per_min": gd[4],
                          "summary": summary, "vehicle": vstats,
                          "gcs_attitude": gcs.n_attitude, "gcs_late": late, "puts": puts}))
    return 0 if summary.get("error") is None else 1


if __name__ == "__main__":
    sys.exit(main())
