"""A lossy, delaying UDP proxy for fault tests: put it between the vehicle and a peer.

    vehicle --(sends to proxy.listen_port)--> proxy --> peer (the daemon's port)
    peer    --(replies to the proxy)--------> proxy --> vehicle (the address it last heard)

Each direction drops a datagram with probability `loss` and holds the rest for `delay_s`
(plus uniform `jitter_s`), from a seeded generator so a run repeats. The delay line is bounded
(`max_queue`); what does not fit is dropped and counted. While `cut` is set the link is cut:
every datagram, both ways, is dropped and counted (`dropped_cut`). `peer_addr` may be changed
while it runs (a new peer on a new port). Runs in a thread; stop() joins it.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field


@dataclass
class ProxyStats:
    forwarded: int = 0
    dropped_loss: int = 0
    dropped_queue: int = 0
    dropped_cut: int = 0
    to_peer: int = 0
    to_vehicle: int = 0


@dataclass
class UdpProxy:
    """Forward between the side that sends to `listen_port` first and `peer_addr`."""

    peer_addr: tuple[str, int]
    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    seed: int = 0
    max_queue: int = 10_000
    host: str = "127.0.0.1"
    stats: ProxyStats = field(default_factory=ProxyStats)

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {self.loss}")
        if self.delay_s < 0 or self.jitter_s < 0:
            raise ValueError("delay_s and jitter_s must be >= 0")
        self._rng = random.Random(self.seed)
        self.cut = threading.Event()
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the vehicle
        self._front.bind((self.host, 0))
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the peer
        self._back.bind((self.host, 0))
        self._vehicle_addr: tuple[str, int] | None = None
        self._queue: list[tuple[float, int, socket.socket, bytes, tuple]] = []
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)

    @property
    def listen_port(self) -> int:
        """Where the vehicle should send (its offboard target)."""
        return self._front.getsockname()[1]

    def start(self) -> "UdpProxy":
        self._thread.start()
        return self

    def stop(self) -> ProxyStats:
        self._stop.set()
        self._thread.join(timeout=5)
        self._front.close()
        self._back.close()
        return self.stats

    def __enter__(self) -> "UdpProxy":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _enqueue(self, sock: socket.socket, data: bytes, addr: tuple) -> None:
        if self.cut.is_set():
            self.stats.dropped_cut += 1
            return
        if self._rng.random() < self.loss:
            self.stats.dropped_loss += 1
            return
        if len(self._queue) >= self.max_queue:
            self.stats.dropped_queue += 1
            return
        due = time.monotonic() + self.delay_s + (self._rng.random() * self.jitter_s if self.jitter_s else 0.0)
        self._n += 1
        heapq.heappush(self._queue, (due, self._n, sock, data, addr))

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.05
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - time.monotonic()))
            ready, _, _ = select.select([self._front, self._back], [], [], timeout)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._front:
                    self._vehicle_addr = addr
                    self.stats.to_peer += 1
                    self._enqueue(self._back, data, self.peer_addr)
                elif self._vehicle_addr is not None:
                    self.stats.to_vehicle += 1
                    self._enqueue(self._front, data, self._vehicle_addr)
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, sock, data, addr = heapq.heappop(self._queue)
                try:
                    sock.sendto(data, addr)
                    self.stats.forwarded += 1
                except OSError:
                    pass
