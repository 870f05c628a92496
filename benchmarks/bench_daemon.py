"""The offboard daemon's CPU per lockstep control step, apart from the vehicle's.

One real lockstep flight (`quadsto-vehicle --clock lockstep` + `quadsto-sitl offboard`, this
tree, the settings of bench_lockstep.py: 1 ms control, 4 kHz physics, partial sensors, the
helix with the STO, `--estimates-rate-hz 0`) is recorded through a UDP relay: every datagram on
the offboard link, in order. Then a daemon process (this tree, and with --baseline TREE that
tree's, alternating repeat by repeat) flies against a stand-in for the vehicle that replays the
recorded datagrams in order and waits for each recorded setpoint before going on (a recv and a
sendto per step, ~no CPU of its own). The daemon's CPU per step is its own summary's
`flight_cpu_s / steps`; every setpoint it sends is compared with the recorded one (payload
bytes: a different controller output would be a mismatch). `--cpu N` puts the daemon and the
stand-in on one core (as demo and fleet place a lockstep pair).

    python benchmarks/bench_daemon.py [--duration-s 6] [--repeats 5] [--baseline TREE] [--cpu N]
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import statistics
import sys
import threading

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)

from quadsto_sitl.mavwire.fastpack import SET_ACTUATOR_CONTROL_TARGET  # noqa: E402
from quadsto_sitl.offboard_launch import launch_offboard  # noqa: E402
from vehicle.launch import Peer, launch_vehicle  # noqa: E402

SP_ID = SET_ACTUATOR_CONTROL_TARGET.id
VEHICLE = ("--control-ms", "1", "--physics-hz", "4000", "--sensors", "partial")


def _is_setpoint(b: bytes) -> bool:
    return len(b) >= 12 and b[0] == 0xFD and (b[7] | b[8] << 8 | b[9] << 16) == SP_ID


def _daemon_args(duration_s: float) -> tuple:
    return ("--json", "--duration-s", str(duration_s), "--estimates-rate-hz", "0")


def record(duration_s: float) -> tuple[list, dict]:
    """[("v" | "d", datagram), ...] of one flight of this tree, and the daemon's summary."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the vehicle's side
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the daemon's side
    for s in (a, b):
        s.bind(("127.0.0.1", 0))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    log: list = []
    stop = threading.Event()
    vaddr: list = [None]

    def relay(dport: int) -> None:
        while not stop.is_set():
            for s in select.select([a, b], [], [], 0.1)[0]:
                data, addr = s.recvfrom(65535)
                if s is a:
                    vaddr[0] = addr
                    log.append(("v", data))
                    b.sendto(data, ("127.0.0.1", dport))
                elif vaddr[0] is not None:
                    log.append(("d", data))
                    a.sendto(data, vaddr[0])

    env = {**os.environ, "PYTHONPATH": ROOT}
    try:
        with Peer() as gcs, launch_offboard(*_daemon_args(duration_s), env=env) as d:
            t = threading.Thread(target=relay, args=(d.port,), daemon=True)
            t.start()
            with launch_vehicle(*VEHICLE, gcs_target=gcs.port, offboard_target=a.getsockname()[1],
                                env=env) as v:
                doc = d.wait_json(600)
                v.stop()
            stop.set()
            t.join(5)
    finally:
        a.close()
        b.close()
    return log, doc


def replay(log: list, duration_s: float, tree: str, cpu: int | None) -> dict:
    """One daemon from `tree` flown by the recorded vehicle datagrams (module doc)."""
    env = {**os.environ, "PYTHONPATH": os.path.abspath(tree)}
    extra = ("--cpu", str(cpu)) if cpu is not None else ()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.settimeout(5.0)
    old = os.sched_getaffinity(0) if cpu is not None else None
    mismatches = answered = 0
    try:
        with launch_offboard(*_daemon_args(duration_s), *extra, env=env) as d:
            if cpu is not None:
                os.sched_setaffinity(0, {cpu})
            dst = ("127.0.0.1", d.port)
            for kind, data in log:
                if kind == "v":
                    s.sendto(data, dst)
                elif _is_setpoint(data):  # wait for the daemon's answer (other frames: skip)
                    try:
                        got = s.recv(65535)
                        while not _is_setpoint(got):
                            got = s.recv(65535)
                    except socket.timeout:
                        break
                    answered += 1
                    mismatches += got[10:-2] != data[10:-2]
            if old is not None:
                os.sched_setaffinity(0, old)
            doc = d.wait_json(120)
    finally:
        s.close()
        if old is not None:
            os.sched_setaffinity(0, old)
    steps = doc["flight_sim_s"] * 1000.0
    return {"cpu_us": doc["flight_cpu_s"] / steps * 1e6, "wall_us": doc["flight_wall_s"] / steps * 1e6,
            "answered": answered, "mismatches": mismatches}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration-s", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", metavar="TREE", help="another checkout, replayed alternately")
    ap.add_argument("--cpu", type=int, default=None, metavar="N",
                    help="the daemon and the stand-in on CPU N")
    a = ap.parse_args(argv)
    log, doc = record(a.duration_s)
    n_sp = sum(1 for k, d in log if k == "d" and _is_setpoint(d))
    print(f"recorded: {a.duration_s:g} s flight, {len(log)} datagrams, {n_sp} setpoints "
          f"(position RMS {doc.get('position_rms_m')})")
    trees = [ROOT] + ([a.baseline] if a.baseline else [])
    res: dict = {t: [] for t in trees}
    for r in range(a.repeats):
        for t in (trees if r % 2 == 0 else trees[::-1]):
            x = replay(log, a.duration_s, t, a.cpu)
            res[t].append(x)
            print(f"  {t}: daemon CPU {x['cpu_us']:.1f} us/step, wall {x['wall_us']:.1f} us/step, "
                  f"setpoints {x['answered']}/{n_sp}, {x['mismatches']} differ from the recording")
    med = {t: statistics.median(x["cpu_us"] for x in res[t]) for t in trees}
    for t in trees:
        bad = sum(x["mismatches"] + (n_sp - x["answered"]) for x in res[t])
        print(f"{t}: median daemon CPU {med[t]:.2f} us/step over {a.repeats} "
              f"(wall {statistics.median(x['wall_us'] for x in res[t]):.2f}); "
              f"setpoints missing or different: {bad}")
    if a.baseline:
        print(f"this tree / baseline: daemon CPU per step {med[a.baseline]:.1f} -> {med[ROOT]:.1f} us "
              f"({(med[ROOT] / med[a.baseline] - 1) * 100:+.0f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
