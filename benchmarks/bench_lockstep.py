"""Lockstep SITL speed: control steps per second of vehicle + offboard daemon over UDP loopback.

Two real processes (`quadsto-vehicle --clock lockstep`, `quadsto-sitl offboard`), the paper's
helix at 1 ms control with the STO. The rate is the daemon's flying phase: simulated steps /
wall time from arming to the end of the trajectory (the daemon's `flight_wall_s`); the
real-time factor is simulated seconds per wall second. Target: >= 2,500 steps/s on 2 cores.

The floor, measured in the same run: a bare two-process Python UDP ping-pong of the same shape
(two small datagrams out, one back: ATTITUDE + LOCAL_POSITION_NED sizes out, a setpoint's size
back, blocking recvfrom on both sides); our loop is printed as a fraction of its round trips/s.

With --baseline TREE (another checkout of the project, e.g. `git worktree add /tmp/base
<commit>`), every repeat also flies the same flight with both processes imported from TREE, in
alternating order, so the two are measured under the same load; the medians and their ratio are
printed. Each process imports the tree under test through PYTHONPATH, from a neutral working
directory.

Placement (--placement, default both): every tree flies with both processes pinned to one CPU
(what `quadsto-sitl demo` and `fleet` do in lockstep: the two take turns, and on one core a
hand-over is a context switch instead of a cross-core wake-up) and unpinned; the floor is
measured both ways too, and each flight is printed as a fraction of the floor placed alike.

With --profile, one more flight runs both processes under cProfile and the time of each is
split into: MAVLink parse, MAVLink pack, socket syscalls (select/recv/send), the numerics
(cascade/plant kernels and their Python wrappers), and the rest of the loop.

    python benchmarks/bench_lockstep.py [--repeats 3] [--duration-s 15] [--baseline TREE]
        [--placement both|pinned|unpinned] [--profile]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)

from quadsto_sitl.offboard_launch import launch_offboard  # noqa: E402
from quadsto_sitl.procs import pair_cpu  # noqa: E402
from vehicle.launch import Peer, VehicleHandle, launch_vehicle  # noqa: E402

# (category, substrings of the profiler's function label "file:line(func)"), first match wins.
WAIT = "waiting for the peer (poll, blocking recv)"
CATEGORIES = (
    (WAIT, ("select.select", "select.poll")),
    ("socket send/recv syscalls", ("'sendto'", "'recvfrom'", "'recv'", "'send'")),
    ("mavlink parse", ("parse_buffer", "parse_char", "decode", "__callbacks", "check_signature",
                       "link.py", "unpack", "mavwire")),
    ("mavlink pack", ("(pack)", "(_pack)", "_encode", "sign_packet", "crc")),
    ("numerics: kernels + their wrappers", ("cascade", "rigidbody", "actuation", "offboard_core",
                                            "frames", "core.py", "disturbances", "numba")),
)
REST = "rest of the loop (Python glue)"


def vehicle_args(control_ms: int, physics_hz: int) -> list[str]:
    return ["--control-ms", str(control_ms), "--physics-hz", str(physics_hz), "--sensors", "partial"]


def _cpu_s(pid: int) -> float:
    """utime + stime of a live process (Linux /proc), seconds."""
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def tree_env(tree: str) -> dict:
    """The environment whose processes import the project from `tree`."""
    return {**os.environ, "PYTHONPATH": os.path.abspath(tree)}


def flight(duration_s: float, control_ms: int, physics_hz: int, tree: str = ROOT,
           cpu: int | None = None) -> dict:
    """One flight; with `cpu`, both processes are pinned there once ready (by PID, from here:
    the same sched_setaffinity as their --cpu, and a baseline tree needs no such option)."""
    env = tree_env(tree)
    with Peer() as gcs, launch_offboard("--json", "--duration-s", str(duration_s),
                                        "--estimates-rate-hz", "0", env=env) as d:
        if cpu is not None:
            os.sched_setaffinity(d.pid, {cpu})
        with launch_vehicle(*vehicle_args(control_ms, physics_hz), gcs_target=gcs.port,
                            offboard_target=d.port, env=env) as v:
            if cpu is not None:
                os.sched_setaffinity(v.pid, {cpu})
            cpu0 = None
            while d.returncode is None and cpu0 is None:  # vehicle CPU from the arm onwards
                if any("armed: flying" in line for line in d.err_lines):
                    cpu0 = _cpu_s(v.pid)
                time.sleep(0.005)
            doc = d.wait_json(600)
            vcpu = _cpu_s(v.pid) - (cpu0 or 0.0)
            v.stop()
    steps = doc["flight_sim_s"] * 1000.0 / control_ms
    return {"steps": steps, "wall_s": doc["flight_wall_s"], "steps_per_s": steps / doc["flight_wall_s"],
            "rtf": doc["real_time_factor"], "position_rms_m": doc["position_rms_m"],
            "daemon_cpu_us": doc["flight_cpu_s"] / steps * 1e6, "vehicle_cpu_us": vcpu / steps * 1e6}


def _profiled_vehicle(args: list[str], out_path: str, offboard_port: int, gcs_port: int):
    cmd = [sys.executable, "-m", "cProfile", "-o", out_path, "-m", "vehicle.cli",
           "--gcs-bind", "127.0.0.1:0", "--offboard-bind", "127.0.0.1:0",
           "--gcs-target", f"127.0.0.1:{gcs_port}", "--offboard-target", f"127.0.0.1:{offboard_port}",
           "--no-zenoh", "--clock", "lockstep", *args]  # (launch_vehicle's default clock)
    err = tempfile.NamedTemporaryFile("w", delete=False, prefix="bench-vehicle-", suffix=".err")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL,
                            text=True, bufsize=1, env={**tree_env(ROOT), "MAVLINK20": "1"})
    h = VehicleHandle(proc, err.name)
    h.wait_ready(60)
    return h


def breakdown(path: str, blocking_recv: bool = False) -> tuple[float, dict, str]:
    """Profiled time split by CATEGORIES (own time of each function, so no double counting).
    `blocking_recv`: the process waits in recvfrom (the daemon: SO_RCVTIMEO), so that is
    waiting too."""
    st = pstats.Stats(path)
    total = st.total_tt
    cats = {name: 0.0 for name, _ in CATEGORIES}
    cats[REST] = 0.0
    categories = (((WAIT, ("'recvfrom'",)),) if blocking_recv else ()) + CATEGORIES
    for (fname, line, func), (_cc, _nc, tt, _ct, _callers) in st.stats.items():
        label = f"{fname}:{line}({func})"
        for name, keys in categories:
            if any(k in label for k in keys):
                cats[name] += tt
                break
        else:
            cats[REST] += tt
    buf = io.StringIO()
    pstats.Stats(path, stream=buf).sort_stats("tottime").print_stats(12)
    return total, cats, buf.getvalue()


def profile_flight(duration_s: float, control_ms: int, physics_hz: int) -> None:
    tmp = tempfile.mkdtemp(prefix="bench-lockstep-")
    dprof, vprof = os.path.join(tmp, "offboard.prof"), os.path.join(tmp, "vehicle.prof")
    with Peer() as gcs, launch_offboard("--json", "--duration-s", str(duration_s),
                                        "--estimates-rate-hz", "0", profile_to=dprof,
                                        env=tree_env(ROOT)) as d:
        v = _profiled_vehicle(vehicle_args(control_ms, physics_hz), vprof, d.port, gcs.port)
        try:
            doc = d.wait_json(900)
        finally:
            v.stop(30)
    steps = doc["flight_sim_s"] * 1000.0 / control_ms
    print(f"\nprofiled flight (cProfile slows both sides): {steps / doc['flight_wall_s']:.0f} steps/s")
    for name, path in (("daemon", dprof), ("vehicle", vprof)):
        total, cats, top = breakdown(path, blocking_recv=name == "daemon")
        print(f"\n{name}: {total:.2f} s profiled (wall), per step {total / steps * 1e6:.0f} us")
        for cat, t in sorted(cats.items(), key=lambda kv: -kv[1]):
            print(f"  {cat:42s} {t:7.2f} s  {100 * t / total:5.1f} %  {t / steps * 1e6:6.1f} us/step")
        print("\n".join(top.splitlines()[:30]))


PINGPONG = r"""
import socket, sys, time
n, warm = int(sys.argv[1]), 2000
a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the "vehicle": 2 out, 1 back
b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the "daemon": 2 in, 1 out
a.bind(("127.0.0.1", 0)); b.bind(("127.0.0.1", 0))
pa, pb = a.getsockname(), b.getsockname()
att, lpos, sp = b"a" * 40, b"l" * 40, b"s" * 45  # MAVLink 2 frame sizes of the three messages
import os
if os.fork() == 0:  # the echo side, a second process
    a.close()
    for _ in range(warm + n):
        b.recvfrom(2048); b.recvfrom(2048)
        b.sendto(sp, pa)
    os._exit(0)
b.close()
for i in range(warm + n):
    if i == warm:
        t0 = time.perf_counter()
    a.sendto(att, pb); a.sendto(lpos, pb)
    a.recvfrom(2048)
dt = time.perf_counter() - t0
os.wait()
print(n / dt)
"""


def pingpong(rounds: int, cpu: int | None = None) -> float:
    """Round trips/s of the bare two-process UDP ping-pong (see PINGPONG), both processes on
    `cpu` if given (the forked echo side inherits the placement)."""
    pin = None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))
    out = subprocess.run([sys.executable, "-c", PINGPONG, str(rounds)], capture_output=True,
                         text=True, check=True, timeout=300, preexec_fn=pin)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration-s", type=float, default=15.0)
    ap.add_argument("--control-ms", type=int, default=1)
    ap.add_argument("--physics-hz", type=int, default=4000)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--pingpong-rounds", type=int, default=30_000)
    ap.add_argument("--placement", choices=("both", "pinned", "unpinned"), default="both",
                    help="fly each tree with both processes on one CPU, unpinned, or both ways")
    ap.add_argument("--baseline", metavar="TREE",
                    help="also fly a checkout of the project at TREE, interleaved (A/B)")
    a = ap.parse_args()
    os.chdir(tempfile.gettempdir())  # python -m puts the working directory first on sys.path
    trees = [("this tree", ROOT)] + ([("baseline", a.baseline)] if a.baseline else [])
    pinned = pair_cpu(0)
    places = {"both": (("pinned", pinned), ("unpinned", None)), "pinned": (("pinned", pinned),),
              "unpinned": (("unpinned", None),)}[a.placement]
    runs = {(name, place): [] for name, _ in trees for place, _ in places}
    floors: dict[str, list[float]] = {place: [] for place, _ in places}
    order = [(name, tree, place, cpu) for name, tree in trees for place, cpu in places]
    for i in range(a.repeats):  # interleaved, so all see the same load; reversed every other
        for place, cpu in places:
            floors[place].append(pingpong(a.pingpong_rounds, cpu))
        for name, tree, place, cpu in (order if i % 2 == 0 else order[::-1]):
            runs[(name, place)].append(flight(a.duration_s, a.control_ms, a.physics_hz, tree, cpu))
    print(f"lockstep vehicle + daemon, UDP loopback, {a.control_ms} ms control, "
          f"{a.physics_hz} Hz physics, {a.duration_s:g} s helix, {a.repeats} flights each; "
          f"pinned = both processes on CPU {pinned} (what demo and fleet do in lockstep), "
          f"unpinned = where the scheduler puts them")
    floor = {place: statistics.median(f) for place, f in floors.items()}
    medians = {}
    for (name, place), rs in runs.items():
        tree = dict(trees)[name]
        sps = [r["steps_per_s"] for r in rs]
        med = medians[(name, place)] = {k: statistics.median(r[k] for r in rs) for k in (
            "steps_per_s", "rtf", "daemon_cpu_us", "vehicle_cpu_us")}
        print(f"{name} ({tree}), {place}:")
        for j, r in enumerate(rs):
            print(f"  flight {j + 1}: {r['steps']:.0f} steps in {r['wall_s']:.2f} s = "
                  f"{r['steps_per_s']:.0f} steps/s, real-time factor {r['rtf']:.2f}; CPU per "
                  f"step: daemon {r['daemon_cpu_us']:.0f} us, vehicle {r['vehicle_cpu_us']:.0f} "
                  f"us, step period {1e6 / r['steps_per_s']:.0f} us")
        print(f"  median: {med['steps_per_s']:.0f} steps/s, real-time factor {med['rtf']:.2f}; "
              f"CPU per step: daemon {med['daemon_cpu_us']:.0f} us, vehicle "
              f"{med['vehicle_cpu_us']:.0f} us; {100 * med['steps_per_s'] / floor[place]:.1f} % "
              f"of the {place} floor")
        if a.json:
            print(json.dumps({"tree": name, "placement": place, "steps_per_s": sps, "runs": rs}))
    for place, fs in floors.items():
        print(f"floor, bare two-process UDP ping-pong (2 datagrams out, 1 back), {place}, median "
              f"of {len(fs)}: {floor[place]:.0f} round trips/s ({', '.join(f'{f:.0f}' for f in fs)})")
    if a.baseline:
        pairs = [(f"this tree {p} / baseline {p}", ("this tree", p), ("baseline", p))
                 for p, _ in places]
        if a.placement == "both":
            pairs.append(("this tree pinned / baseline unpinned (as the baseline ran)",
                          ("this tree", "pinned"), ("baseline", "unpinned")))
        for label, mk, bk in pairs:
            m, b = medians[mk], medians[bk]
            print(f"{label}: {m['steps_per_s'] / b['steps_per_s']:.2f}x steps/s; CPU per step "
                  f"daemon {b['daemon_cpu_us']:.0f} -> {m['daemon_cpu_us']:.0f} us, vehicle "
                  f"{b['vehicle_cpu_us']:.0f} -> {m['vehicle_cpu_us']:.0f} us")
    print(f"load average {os.getloadavg()[0]:.2f}")
    if a.json:
        print(json.dumps({"pingpong_round_trips_per_s": floors}))
    if a.profile:
        profile_flight(a.duration_s, a.control_ms, a.physics_hz)
    return 0


if __name__ == "__main__":
    sys.exit(main())
