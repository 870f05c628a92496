"""The bare Zenoh baselines of bench_zenoh.py: put -> callback without the vehicle.

* in-process: two sessions in the benchmark's process (what it measured before issue 14);
* cross-process: a subscriber process with the vehicle channel's session config, whose
  callback reads ``time.monotonic()`` first and sends it back in a UDP datagram. On Linux that
  clock is CLOCK_MONOTONIC, one clock for every process of the host, so the time read in the
  subscriber can be subtracted from the put time read in the benchmark.
"""

from __future__ import annotations

import select
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np

from gcs_tools.disturb import DisturbClient


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentiles(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
            "mean_ms": float(a.mean())}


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


BARE_SUBSCRIBER = r"""
import socket, struct, sys, time, zenoh
from vehicle.zenoh_channel import keys, make_config
endpoint, name, port = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.setswitchinterval(0.0005)  # as the vehicle's channel sets it
out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
def on_put(sample):
    t = time.monotonic()  # first, as the vehicle's callback
    att = sample.attachment
    out.sendto(struct.pack("<d", t) + (att.to_bytes() if att is not None else b""),
               ("127.0.0.1", port))
s = zenoh.open(make_config(listen=[endpoint]))
sub = s.declare_subscriber(keys(name)["disturbance"], on_put)
token = s.liveliness().declare_token(keys(name)["alive"])
print("ready", flush=True)
sys.stdin.read()  # until the benchmark closes our stdin
token.undeclare(); sub.undeclare(); s.close()
"""


class BareSubscriber:
    """The bare cross-process baseline: a subscriber process and a client session to it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        port = free_tcp_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-c", BARE_SUBSCRIBER, f"tcp/127.0.0.1:{port}", "bare",
             str(self.sock.getsockname()[1])], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True)
        self.client = None
        if self.proc.stdout.readline().strip() != "ready":
            self.close()
            raise SystemExit("bare subscriber did not start")
        self.client = DisturbClient("bare", connect=f"tcp/127.0.0.1:{port}").open()
        if not self.client.wait_alive(20.0):
            self.close()
            raise SystemExit("bare subscriber not reachable over Zenoh")

    def trial(self, payload: bytes, phase_s: float, timeout_s: float = 2.0) -> float | None:
        """One put -> the subscriber's callback, ms (None if it never answered)."""
        time.sleep(phase_s)
        t_put = time.monotonic()
        corr = self.client.put(payload)
        end = t_put + timeout_s
        while (left := end - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], left)[0]:
                break
            data = self.sock.recv(4096)
            if data[8:].decode() == corr:
                return (struct.unpack("<d", data[:8])[0] - t_put) * 1e3
        return None

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=10)
        except (subprocess.TimeoutExpired, OSError):
            self.proc.kill()
            self.proc.wait()
        self.sock.close()
