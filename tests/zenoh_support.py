"""Shared helpers for the Zenoh channel tests: free loopback ports, a stand-in vehicle loop and
the shipped examples/zenoh configs made a test's (its endpoint, absolute paths)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from quadsto_sitl import disturbance_table, procs


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (quadsto_sitl.procs.free_port)."""
    return procs.free_port("tcp")


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class StepLoop:
    """Drives channel.poll + disturbance_table.evaluate like the vehicle's loop (1 ms steps).

    Records every STATUSTEXT pair and checks at every step that the active set is whole:
    `expect_entries[doc_id]` (if given) must equal the number of entries of the active set.
    """

    def __init__(self, channel, dt_s: float = 0.001, pace_s: float = 0.0005,
                 expect_entries: dict | None = None) -> None:
        self.channel = channel
        self.dt_s = dt_s
        self.pace_s = pace_s
        self.expect_entries = expect_entries
        self.steps = 0
        self.sim_time_s = 0.0
        self.statustexts: list[tuple[str, str]] = []
        self.half_applied = 0
        self.max_pending = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        out = np.zeros(12)
        while not self._stop.is_set():
            self.max_pending = max(self.max_pending, len(self.channel._pending))
            self.statustexts += self.channel.poll(self.sim_time_s)
            active = self.channel.active
            if self.expect_entries is not None and active.doc_id in self.expect_entries:
                n = self.expect_entries[active.doc_id]
                if len(active.entries) != n or active.table.shape[0] != n:
                    self.half_applied += 1
            disturbance_table.evaluate(self.channel.table, self.sim_time_s, out)
            self.steps += 1
            self.sim_time_s = round(self.sim_time_s + self.dt_s, 9)
            if self.pace_s:
                time.sleep(self.pace_s)

    def __enter__(self) -> StepLoop:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def wait_until(cond, timeout_s: float, poll_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll_s)
    return bool(cond())


EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "zenoh"


def shipped_config(tmp: Path, name: str, endpoint: str, **paths: str) -> Path:
    """A shipped examples/zenoh config with its endpoint and file paths made this test's."""
    text = (EXAMPLES / name).read_text()
    text = text.replace("tcp/127.0.0.1:7447", endpoint).replace("tls/localhost:7447", endpoint)
    text = text.replace("examples/zenoh/credentials.txt", str(EXAMPLES / "credentials.txt"))
    for old, new in paths.items():
        text = text.replace(f'"{old}"', json.dumps(new))
    out = tmp / name
    out.write_text(text)
    return out
