"""Hostile MAVLink traffic for robustness tests: random and mutated datagrams, seeded.

`datagrams(n, seed, target_system)` yields n datagrams drawn from these kinds, in turn:

    random       random bytes of random length (0-300)
    bad_crc      a valid MAVLink 2 frame with its checksum flipped
    bad_length   a valid frame whose payload length byte lies (longer or shorter)
    truncated    a valid frame cut short
    mavlink1     a MAVLink 1 frame (0xFE) of a setpoint
    hostile      well-formed SET_ACTUATOR_CONTROL_TARGET / COMMAND_LONG / PARAM_SET with NaN,
                 inf, huge or negative values, wrong group, stale or future time_usec
    other_system well-formed setpoints and commands addressed to another system id
    concat       several frames glued together in one datagram, one of them corrupted

`blast(addr, n, seed, ...)` sends them over UDP, bounded in count and time.
"""

from __future__ import annotations

import math
import os
import random
import socket
import time
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v10 import common as mav1  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

KINDS = ("random", "bad_crc", "bad_length", "truncated", "mavlink1", "hostile", "other_system", "concat")
_HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 1e6, -5.0, 3.4e38)


class _Sink:
    def write(self, _b) -> None:  # pymavlink wants a file; we only pack
        pass


def _encoder(sysid: int = 250, mav=mav2):
    m = mav.MAVLink(_Sink(), srcSystem=sysid, srcComponent=190)
    if mav is mav2:
        m.WIRE_PROTOCOL_VERSION = "2.0"
    return m


def _hostile_message(rng: random.Random, m, target_system: int):
    f = lambda: rng.choice(_HOSTILE_FLOATS) if rng.random() < 0.7 else rng.uniform(-2, 2)  # noqa: E731
    choice = rng.randrange(4)
    if choice == 0:
        controls = [f() for _ in range(8)]
        t_usec = rng.choice((0, 2**63 - 1, rng.randrange(0, 10**9)))
        return m.set_actuator_control_target_encode(t_usec, rng.choice((0, 0, 1, 3, 255)),
                                                    target_system, 1, controls)
    if choice == 1:
        return m.command_long_encode(target_system, 1, rng.choice((400, 511, 512, 31000, 0, 65535)),
                                     rng.randrange(0, 3), *[f() for _ in range(7)])
    if choice == 2:
        name = rng.choice((b"QS_THR_MAX_N", b"\xff\xfe", b"", b"A" * 16, b"MAV_SYS_ID"))
        return m.param_set_encode(target_system, 1, name, f(), rng.randrange(0, 12))
    return m.set_message_interval_encode(target_system, 1, rng.randrange(0, 400), rng.randrange(-2, 10**9)) \
        if hasattr(m, "set_message_interval_encode") else m.command_long_encode(
            target_system, 1, 511, 0, 30, f(), 0, 0, 0, 0, 0)


def _pack(m, msg) -> bytes:
    return bytes(msg.pack(m))


def datagrams(n: int, seed: int = 0, target_system: int = 1):
    """Yield (kind, datagram) pairs, n of them, deterministic for a seed."""
    rng = random.Random(seed)
    m2 = _encoder()
    m1 = _encoder(mav=mav1)
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        if kind == "random":
            yield kind, rng.randbytes(rng.randrange(0, 300))
            continue
        if kind == "mavlink1":
            msg = m1.set_actuator_control_target_encode(rng.randrange(10**9), 0, target_system, 1,
                                                        [rng.uniform(-1, 1) for _ in range(8)])
            yield kind, _pack(m1, msg)
            continue
        tgt = (target_system + rng.randrange(1, 200)) % 256 if kind == "other_system" else target_system
        frame = bytearray(_pack(m2, _hostile_message(rng, m2, tgt)))
        if kind == "bad_crc":
            frame[-1] ^= 0xFF
            frame[-2] ^= rng.randrange(1, 256)
        elif kind == "bad_length":
            frame[1] = (frame[1] + rng.choice((-5, -1, 1, 7, 100))) % 256
        elif kind == "truncated":
            frame = frame[: rng.randrange(1, len(frame))]
        elif kind == "concat":
            other = bytearray(_pack(m2, _hostile_message(rng, m2, target_system)))
            other[rng.randrange(len(other))] ^= 0x55
            frame = frame + other + bytearray(_pack(m2, _hostile_message(rng, m2, target_system)))
        yield kind, bytes(frame)


def blast(addr: tuple[str, int], n: int, seed: int = 0, target_system: int = 1,
          max_seconds: float = 60.0, rate_hz: float | None = None) -> Counter:
    """Send n fuzz datagrams to addr (bounded by max_seconds); return counts per kind."""
    sent: Counter = Counter()
    period = 1.0 / rate_hz if rate_hz else 0.0
    deadline = time.monotonic() + max_seconds
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        nxt = time.monotonic()
        for kind, data in datagrams(n, seed, target_system):
            if time.monotonic() > deadline:
                break
            try:
                s.sendto(data, addr)
                sent[kind] += 1
            except OSError:
                sent["send_error"] += 1
            if period:
                nxt += period
                delay = nxt - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
    return sent
