"""One process hosting N vehicles (``quadsto-vehicle --instances N``): one event loop.

Each hosted vehicle is a whole VehicleProcess (its two MAVLink links, core, clock, streams,
Zenoh channel, stats) with the addressing of its PX4 instance, so clients and daemons see no
difference from N processes. The loop is the vehicle's own, over all of them: each pass runs
``loop_pass`` (what is due now, the next deadline) of every vehicle that would run one alone
(after its own input, at its own deadline, MAX_POLL_S after its last: a datagram costs one
vehicle's pass, not N), then one ``select`` waits on every socket until the earliest deadline,
and each readable socket goes to its vehicle's ``on_readable``. Lockstep: a vehicle steps when
its own controller's setpoint arrives, as alone. Real time: every clock starts at the same
instant (one schedule for all) and a pass steps every vehicle that is due. A vehicle that
reaches --max-steps/--max-wall-s is closed (its stats line) while the others fly on;
SIGTERM/SIGINT stops and closes them all.
"""

from __future__ import annotations

import select
import signal
import sys
import time
from typing import TextIO

from quadsto_sitl.jsonout import dumps

from .runner import MAX_POLL_S, VehicleProcess


class VehicleHost:
    """Drives `vehicles` in one loop; ``run()`` returns when all are done or stopped."""

    def __init__(self, vehicles: list[VehicleProcess], out: TextIO = sys.stdout) -> None:
        self.vehicles = list(vehicles)
        self.out = out
        self._stop = False
        self._closed: set[int] = set()

    def stop(self, *_args) -> None:
        self._stop = True
        for v in self.vehicles:
            v.stop()

    def run(self) -> int:
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)
        try:
            for v in self.vehicles:
                v.start_channel()
            for v in self.vehicles:
                print(dumps(v.ready_info()), file=self.out, flush=True)
            self._loop()
        finally:
            for i in range(len(self.vehicles)):
                self._close(i)
        return 0

    def _close(self, i: int) -> None:
        if i not in self._closed:
            self._closed.add(i)
            self.vehicles[i].close()  # its stats line

    def _loop(self) -> None:
        owner = {}  # fd -> (vehicle index, link)
        for i, v in enumerate(self.vehicles):
            for fd, link in v.link_by_fd().items():
                owner[fd] = (i, link)
        n = len(self.vehicles)
        active = list(range(n))
        socks = list(owner)
        start_s = time.monotonic()
        for v in self.vehicles:
            v.begin_loop(start_s)  # one clock origin for all
        # A vehicle's pass runs when it would run alone: after its own input, at its own
        # deadline, or MAX_POLL_S after its last pass (not on every other vehicle's datagram).
        due_s = [start_s] * n
        dirty = [True] * n
        while active and not self._stop:
            now = time.monotonic()
            for i in tuple(active):
                if not (dirty[i] or now >= due_s[i]):
                    continue
                dirty[i] = False
                d = self.vehicles[i].loop_pass(now)
                if d is None:  # this one is done: close it, fly the others on
                    active.remove(i)
                    self._close(i)
                    socks = [fd for fd, (j, _) in owner.items() if j in active]
                else:
                    due_s[i] = min(d, now + MAX_POLL_S)
            if not active:
                break
            timeout = max(0.0, min(due_s[i] for i in active) - time.monotonic())
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:
                continue
            for fd in ready:
                i, link = owner[fd]
                self.vehicles[i].on_readable(link)
                dirty[i] = True


def build_host(cfgs: list, airframe, out: TextIO = sys.stdout) -> VehicleHost:
    """The host of one VehicleProcess per config; if one cannot start (a port in use), the
    ones already made are closed (their sockets released) and the error is raised."""
    made: list[VehicleProcess] = []
    try:
        for cfg in cfgs:
            made.append(VehicleProcess(cfg, airframe, out=out))
    except BaseException:
        for v in made:
            for link in v.links:
                link.close()
        raise
    return VehicleHost(made, out)
