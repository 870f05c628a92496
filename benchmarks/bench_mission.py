"""Mission protocol throughput against a real vehicle process (printed, never asserted).

A pymavlink-framed ground station uploads N waypoints (MISSION_COUNT, then one
MISSION_ITEM_INT per MISSION_REQUEST_INT, as MAVSDK and QGroundControl do: one round trip per
item) and downloads them again, over UDP loopback to a real-time `quadsto-vehicle`. Baseline
in the same run: the same number of bare UDP round trips to an echo socket, i.e. what the
transport alone costs. Medians over repeats.

Usage: python benchmarks/bench_mission.py [--items 500] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicle.launch import Peer, launch_vehicle  # noqa: E402
from vehicle.telemetry import Home, _lat_lon  # noqa: E402


def items(n: int) -> list:
    out = []
    for i in range(n):
        lat, lon = _lat_lon(Home(), 2.0 * (i % 50), 2.0 * (i // 50))
        out.append(mavlink.MAVLink_mission_item_int_message(
            1, 1, i, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1, 0, 0, 0, float("nan"),
            lat, lon, 5.0, 0))
    return out


def upload(v, gcs: Peer, its: list) -> float:
    t0 = time.perf_counter()
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_count_message(1, 1, len(its), 0))
    while True:
        m = gcs.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0)
        if m is None:
            raise RuntimeError("upload stalled")
        if m.get_type() == "MISSION_ACK":
            if m.type != 0:
                raise RuntimeError(f"upload refused: {m.type}")
            return time.perf_counter() - t0
        gcs.send_to(v.gcs_addr, its[m.seq])


def download(v, gcs: Peer, n: int) -> float:
    t0 = time.perf_counter()
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    c = gcs.recv("MISSION_COUNT", 5.0)
    assert c is not None and c.count == n
    for seq in range(n):
        gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0))
        if gcs.recv("MISSION_ITEM_INT", 5.0, cond=lambda m, s=seq: m.seq == s) is None:
            raise RuntimeError(f"no item {seq}")
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_ack_message(1, 1, 0, 0))
    return time.perf_counter() - t0


def udp_round_trips(n: int) -> float:
    """n request/response round trips of a MISSION_ITEM_INT-sized datagram to an echo thread."""
    echo = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    echo.bind(("127.0.0.1", 0))
    stop = threading.Event()

    def serve():
        echo.settimeout(0.2)
        while not stop.is_set():
            try:
                data, addr = echo.recvfrom(2048)
            except socket.timeout:
                continue
            echo.sendto(data, addr)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.settimeout(5.0)
    payload = bytes(49)
    t0 = time.perf_counter()
    for _ in range(n):
        c.sendto(payload, echo.getsockname())
        c.recvfrom(2048)
    dt = time.perf_counter() - t0
    stop.set()
    th.join(1)
    c.close()
    echo.close()
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--items", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    its = items(a.items)
    up, down, base = [], [], []
    with Peer() as gcs:
        with launch_vehicle("--clock", "realtime", gcs_target=gcs.port) as v:
            for _ in range(a.repeats):
                up.append(upload(v, gcs, its))
                down.append(download(v, gcs, a.items))
                base.append(udp_round_trips(a.items))
            v.stop()
    u, d, b = (statistics.median(x) for x in (up, down, base))
    n = a.items
    print(f"mission of {n} waypoints, real-time vehicle, loopback, median of {a.repeats}:")
    print(f"  upload   {u * 1e3:8.1f} ms  ({u / n * 1e6:6.0f} us per item)  "
          f"{u / b:5.1f}x the bare UDP round trips")
    print(f"  download {d * 1e3:8.1f} ms  ({d / n * 1e6:6.0f} us per item)  "
          f"{d / b:5.1f}x the bare UDP round trips")
    print(f"  baseline {b * 1e3:8.1f} ms  ({b / n * 1e6:6.0f} us per round trip): {n} bare UDP "
          "round trips to an echo thread, same run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
