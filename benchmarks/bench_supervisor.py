"""The daemon's decision layer per telemetry sample, without sockets: what OffboardSupervisor adds
to OffboardCore.process.

Baseline in the same run: the bare core (`OffboardCore.process` on the same samples). Measured:
the supervisor fed the two MAVLink halves of each sample as events (pairing, restart/gap checks,
the setpoint action, the timers), with the same core inside; and the vehicle's step datagram
(both frames, as the vehicle packs them) through the supervisor's lockstep lane
(`step_datagram`: the frames checked, the sample, the cascade and the setpoint frame in one
compiled call; the copy into the receive buffer included, as recvfrom_into makes it). Medians
over repeats of N samples of a vehicle at rest, partial sensors, after warm-up; printed as
microseconds per sample.

    python benchmarks/bench_supervisor.py [--samples 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from quadsto_sitl.actuation import ActuationScales
from quadsto_sitl.mavwire.dialect import mavlink
from quadsto_sitl.mavwire.fastpack import ATTITUDE, LOCAL_POSITION_NED, FramePacker
from quadsto_sitl.mavwire.parser import new_parser
from quadsto_sitl.offboard import events as ev
from quadsto_sitl.offboard.config import DaemonConfig, load_config
from quadsto_sitl.offboard.shell import decode
from quadsto_sitl.offboard.supervisor import CMD_ARM, PERIOD_PARAM, SCALE_PARAMS, OffboardSupervisor
from quadsto_sitl.offboard_core import OffboardCore
from quadsto_sitl.trajectories import helix

NAN = math.nan
ATT = (0.0, 0.0, 0.0, NAN, NAN, NAN)
POS = (0.0, 0.0, 0.0, NAN, NAN, NAN)
ADDR = ("127.0.0.1", 18570)


def flying_supervisor(duration_s: float) -> OffboardSupervisor:
    cfg = DaemonConfig(connect="udpin:127.0.0.1:0", duration_s=duration_s)
    sup = OffboardSupervisor(cfg, *load_config(cfg))
    sup.begin(0.0)
    sup.handle(ev.Heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR, 0, mavlink.MAV_STATE_ACTIVE, ADDR), 0.0)
    for name, v in zip(SCALE_PARAMS + (PERIOD_PARAM,), (32.0, 8.0, 8.0, 0.8, 1.0)):
        sup.handle(ev.Parameter(1, name, v, ADDR), 0.0)
    for ms in range(1, 21):
        sup.handle(ev.Sample(ms, ATT, POS), 0.0)
    sup.handle(ev.Ack(1, CMD_ARM, mavlink.MAV_RESULT_ACCEPTED, ADDR), 0.0)
    return sup


def step_datagrams(ms0: int, n: int) -> list[bytes]:
    """The vehicle's step datagrams for time_boot_ms ms0 .. ms0 + n - 1 (sysid 1)."""
    mav = new_parser(1, 1, None)
    att, lpos = FramePacker(ATTITUDE, mav), FramePacker(LOCAL_POSITION_NED, mav)
    return [att.pack(ms, *ATT) + lpos.pack(ms, *POS) for ms in range(ms0, ms0 + n)]


def per_sample_us(fn, ms0: int, n: int) -> float:
    t0 = time.perf_counter()
    fn(ms0, n)
    return (time.perf_counter() - t0) / n * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    n, reps = a.samples, a.repeats
    horizon_s = (n * (reps + 1) + 100) * 1e-3
    cfg = DaemonConfig(connect="udpin:127.0.0.1:0", duration_s=horizon_s)
    airframe, cascade = load_config(cfg)
    core = OffboardCore(airframe, helix(), cascade, ActuationScales(32.0, (8.0, 8.0, 0.8)),
                        horizon_s, 0.001)
    core.start()
    sup = flying_supervisor(horizon_s)
    lane_sup = flying_supervisor(horizon_s)
    lane_sup.handle(ev.Sample(21, ATT, POS), 0.021)  # the first flown sample (general path)
    datagrams = step_datagrams(22, n * (reps + 1))

    def bare(ms0, k):
        for ms in range(ms0, ms0 + k):
            core.process(ms, ATT, POS)

    def supervised(ms0, k):
        handle, tele = sup.handle, ev.Telemetry
        for ms in range(ms0, ms0 + k):
            now = ms * 1e-3
            handle(tele(1, True, ms, ATT, ADDR), now)
            handle(tele(1, False, ms, POS, ADDR), now)

    def lane(ms0, k):
        step, rx, lane_steps = lane_sup.step_datagram, lane_sup.lane.rx, 0
        for i in range(ms0 - 22, ms0 - 22 + k):
            data, now = datagrams[i], (i + 22) * 1e-3
            rx[:80] = data
            if step(80, ADDR, now, 0):
                lane_steps += 1
            else:  # as the shell does: the general path (here: the heartbeat's timer)
                for e in decode(None, data, ADDR, True):
                    lane_sup.handle(e, now)
        assert lane_steps >= k - k // 1000 - 1, lane_steps  # the lane flew (nearly) every step

    bare(1, n)
    supervised(21, n)  # warm-up
    lane(22, n)
    b, s, f = [], [], []
    for r in range(reps):
        b.append(per_sample_us(bare, 1 + n * (r + 1), n))
        s.append(per_sample_us(supervised, 21 + n * (r + 1), n))
        f.append(per_sample_us(lane, 22 + n * (r + 1), n))
    mb, ms_, mf = statistics.median(b), statistics.median(s), statistics.median(f)
    print(f"{n} samples x {reps}: OffboardCore.process alone {mb:.1f} us/sample (baseline); "
          f"through OffboardSupervisor {ms_:.1f} us/sample = {ms_ / mb:.2f}x, "
          f"the supervisor's own share {ms_ - mb:.1f} us/sample; the step datagram through the "
          f"lockstep lane, setpoint frame included, {mf:.1f} us/sample = {mf / mb:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
