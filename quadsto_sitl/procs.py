"""Stopping a child process by its PID: SIGTERM, a bounded wait, then SIGKILL.

Every launcher and test that starts a process (vehicle, daemon, MAVProxy, the demo's children)
stops it through `stop_process`, so none is left running and none is waited on forever;
`wait_or_stop` is the launchers' readiness wait that stops the process if the wait fails.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
    """Stop `proc` by PID (SIGTERM, wait up to timeout_s, then SIGKILL); return its exit code."""
    if proc.poll() is None:
        try:
            os.kill(proc.pid, signal.SIGTERM)
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout_s)
        except ProcessLookupError:
            pass
    return proc.poll()


def wait_or_stop(handle, wait, timeout_s: float):
    """Return handle once wait(timeout_s) returns; on any failure, Ctrl-C included, stop the
    just-started process first (handle.stop()) so that nothing is left behind."""
    try:
        wait(timeout_s)
    except BaseException:
        handle.stop()
        raise
    return handle


# ---------------------------------------------------------------------- CPU placement
# A lockstep vehicle and its daemon never run at the same time: one waits while the other
# steps. On two cores every hand-over is a cross-core wake-up (an inter-processor interrupt;
# ~40 us each on this kind of VM when the other core is idle), on one core a context switch
# (~2 us). `--cpu N` on both processes puts them on one core; the orchestration (demo, fleet)
# does so by default in lockstep, pair i on pair_cpu(i).

def cpus_allowed() -> list[int]:
    """The CPUs this process may run on (Linux: its affinity mask; else every CPU)."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def pair_cpu(i: int) -> int:
    """The CPU of lockstep pair `i`: the allowed CPUs round robin, from the last (CPU 0
    usually takes the most interrupts)."""
    cpus = cpus_allowed()
    return cpus[len(cpus) - 1 - i % len(cpus)]


def pin_to_cpu(cpu: int, option: str = "--cpu") -> None:
    """Run this process on `cpu` only. ValueError (one line) if this process may not run
    there or the platform cannot pin."""
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError(f"{option} {cpu}: this platform cannot pin a process to a CPU "
                         "(needs Linux's sched_setaffinity)")
    allowed = cpus_allowed()
    if cpu not in allowed:
        raise ValueError(f"{option} {cpu}: this process may run on CPU(s) "
                         f"{','.join(map(str, allowed))} only")
    os.sched_setaffinity(0, {cpu})


def parse_cpu_choice(text: str, option: str = "--cpu") -> int | None:
    """`auto` -> -1 (the orchestration picks pair_cpu), `none` -> None, else a CPU number
    (ValueError if not a whole number >= 0)."""
    t = text.strip().lower()
    if t == "auto":
        return -1
    if t == "none":
        return None
    try:
        cpu = int(t)
    except ValueError:
        raise ValueError(f"{option} {text!r}: expected auto, none or a CPU number") from None
    if cpu < 0:
        raise ValueError(f"{option} {text!r}: a CPU number is >= 0")
    return cpu


def pair_placement(choice: int | None, i: int, lockstep: bool, option: str = "--cpu"
                   ) -> int | None:
    """The CPU of pair `i` (a vehicle and its daemon) for a parse_cpu_choice value: auto (-1)
    -> pair_cpu(i) in lockstep, unpinned in real time (a real-time vehicle paces itself and
    keeps its step deadlines better with the scheduler free to move it); none -> unpinned; N
    -> N (ValueError now if this process may not run there: before anything starts)."""
    if choice is None or (choice == -1 and not lockstep):
        return None
    if choice == -1:
        return pair_cpu(i)
    if choice not in cpus_allowed():
        raise ValueError(f"{option} {choice}: this process may run on CPU(s) "
                         f"{','.join(map(str, cpus_allowed()))} only")
    return choice


# ---------------------------------------------------------------------- free ports
# A port found free must be handed to another process before it is bound (a daemon's listen
# port goes into its vehicle's options first). A port-0 bind gets one from the kernel's
# ephemeral range, which the kernel hands out again to the next port-0 bind or outgoing
# connection of anyone (two fleets or tests at once): the race seen with `fleet --ports free`.
# So pick at random BELOW that range (no port-0 bind is ever given these) and check by binding.
_PORTS_FROM = 20000  # above PX4 SITL's ports (7447+i, 14540+i, 14550, 18570+i)
_rng = random.Random()  # its own generator: tests that seed `random` do not repeat our picks
_given: dict[str, set[int]] = {"udp": set(), "tcp": set()}  # never handed out twice by this
# process: a fleet picks its N ports before any is bound, so a bind check alone would let
# two picks of the same number through (seen once in bench_fleet: a Zenoh port in use)


def _ephemeral_low() -> int:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default; elsewhere the check by binding still holds


def free_port(kind: str = "udp", host: str = "127.0.0.1") -> int:
    """A `kind` ("udp" or "tcp") port that was free a moment ago, outside the ephemeral range
    when there is room below it (else from a port-0 bind)."""
    stype = {"udp": socket.SOCK_DGRAM, "tcp": socket.SOCK_STREAM}[kind]
    high = _ephemeral_low()
    given = _given[kind]
    if len(given) > (high - _PORTS_FROM) // 2:  # a long-lived process: start afresh
        given.clear()
    for _ in range(200 if high - _PORTS_FROM >= 1000 else 0):
        port = _rng.randrange(_PORTS_FROM, high)
        if port in given:
            continue
        with socket.socket(socket.AF_INET, stype) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
        given.add(port)
        return port
    with socket.socket(socket.AF_INET, stype) as s:
        s.bind((host, 0))
        return s.getsockname()[1]
