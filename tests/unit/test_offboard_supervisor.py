"""The daemon's decisions without sockets: OffboardSupervisor fed events, its actions checked.

Every test drives the public interface only (begin / handle / outcome / summary / phase):
heartbeats, parameters, acks and telemetry as the vehicle would send them, time passing as the
`now_s` of each event.
"""

from __future__ import annotations

import math

import pytest

from quadsto_sitl.mavwire.dialect import mavlink
from quadsto_sitl.offboard import events as ev
from quadsto_sitl.offboard.config import DaemonConfig, load_config
from quadsto_sitl.offboard.supervisor import (CMD_ARM, FORCE_DISARM, PERIOD_PARAM, SCALE_PARAMS,
                                              OffboardSupervisor, Phase)

NAN = math.nan
VEHICLE = ("127.0.0.1", 18570)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
ACTIVE, CRITICAL = mavlink.MAV_STATE_ACTIVE, mavlink.MAV_STATE_CRITICAL
PARAMS = dict(zip(SCALE_PARAMS + (PERIOD_PARAM,), (32.0, 8.0, 8.0, 0.8, 1.0)))


class Drive:
    """A simulated vehicle at rest around a supervisor; keeps every action it got back."""

    def __init__(self, **cfg) -> None:
        cfg.setdefault("duration_s", 0.05)
        config = DaemonConfig(connect="udpin:127.0.0.1:0", **cfg)
        self.sup = OffboardSupervisor(config, *load_config(config))
        self.t = 0.0
        self.ms = 0
        self.actions = list(self.sup.begin(self.t))

    def send(self, event, dt_s: float = 0.0) -> list:
        self.t += dt_s
        out = self.sup.handle(event, self.t)
        self.actions += out
        return out

    def of(self, kind) -> list:
        return [a for a in self.actions if type(a) is kind]

    def notes(self) -> str:
        return "\n".join(a.text for a in self.of(ev.Note))

    def heartbeat(self, armed: bool = True, status: int = ACTIVE, sysid: int = 1) -> list:
        return self.send(ev.Heartbeat(sysid, 1, mavlink.MAV_TYPE_QUADROTOR, ARMED if armed else 0,
                                      status, VEHICLE))

    def parameters(self) -> None:
        for name, value in PARAMS.items():
            self.send(ev.Parameter(1, name, value, VEHICLE))

    def sample(self, ms: int | None = None, dt_s: float = 0.001) -> list:
        """ATTITUDE then LOCAL_POSITION_NED of one step (partial sensors: NaN rates)."""
        self.ms = self.ms + 1 if ms is None else ms
        self.send(ev.Telemetry(1, True, self.ms, (0.0, 0.0, 0.0, NAN, NAN, NAN), VEHICLE), dt_s)
        return self.send(ev.Telemetry(1, False, self.ms, (0.0, 0.0, 0.0, NAN, NAN, NAN), VEHICLE))

    def ack(self, result: int = mavlink.MAV_RESULT_ACCEPTED) -> list:
        return self.send(ev.Ack(1, CMD_ARM, result, VEHICLE))

    def to_flight(self) -> None:
        self.heartbeat(armed=False)
        assert self.sup.phase is Phase.PARAMETERS
        self.parameters()
        assert self.sup.phase is Phase.PREARM
        for _ in range(20):
            self.sample()
        assert self.sup.phase is Phase.ARMING
        self.ack()
        assert self.sup.phase is Phase.TRAJECTORY
        self.heartbeat(armed=True)


def test_phases_in_order_and_one_setpoint_per_sample():
    d = Drive(disarm_at_exit=True)
    assert d.sup.phase is Phase.HEARTBEAT
    d.heartbeat(armed=False)
    asked = {a.name for a in d.of(ev.ParamRequest)}
    assert asked == set(PARAMS) and "vehicle sysid 1 at 127.0.0.1:18570" in d.notes()
    d.parameters()
    assert d.sup.phase is Phase.PREARM and "control period 1 ms" in d.notes()
    for _ in range(20):
        out = d.sample()
    assert d.sup.phase is Phase.ARMING and ev.Command(CMD_ARM, 1.0) in out
    d.ack()
    assert "armed: flying the trajectory" in d.notes()
    for _ in range(50):
        d.sample()         # t = 0 .. 0.049 s
    assert d.sup.phase is Phase.TRAJECTORY
    d.sample()             # t = 0.05 s = duration_s: over
    assert d.sup.phase is Phase.DISARMING  # forced: PX4 refuses a plain in-air disarm
    assert d.of(ev.Command)[-1] == ev.Command(CMD_ARM, 0.0, FORCE_DISARM)
    d.ack()
    assert d.sup.done and "disarmed" in d.notes()
    setpoints = d.of(ev.Setpoint)
    assert [s.time_boot_ms for s in setpoints] == list(range(1, 72))  # every sample answered
    assert all(s.controls == (0.0,) * 8 for s in setpoints[:20])      # idle before arming
    assert setpoints[-1].controls[3] > 0                               # thrust while flying
    code, doc = d.sup.outcome()
    assert code == 0 and doc["start_ms"] == 21 and doc["steps"] == 50
    assert doc["setpoints_sent"] == doc["telemetry_received"] == 71 and doc["segments"] == []


def test_a_re_sent_step_is_answered_again_but_logged_and_published_once():
    d = Drive(duration_s=5.0, log_path="unused.csv", estimates_rate_hz=1000.0)
    d.to_flight()
    d.sample()
    d.sample()
    first = d.sample(ms=d.ms)   # the vehicle re-sends step k while it waits (lockstep)
    again = d.sample(ms=d.ms)
    assert [type(a) for a in first] == [ev.Setpoint] == [type(a) for a in again]
    assert first[0] == again[0] == d.of(ev.Setpoint)[-3]  # the same answer, same time
    rows = d.of(ev.LogRow)
    assert len(rows) == len(d.of(ev.Estimates)) == 2 and rows[0].values[0] < rows[1].values[0]
    assert d.sup.summary()["duplicates"] == 2


def test_hold_phase_then_done_without_disarm():
    d = Drive(hold_s=0.02)
    d.to_flight()
    for _ in range(51):
        d.sample()
    assert d.sup.phase is Phase.END  # trajectory over, holding
    for _ in range(20):
        d.sample()
    assert d.sup.done and not [c for c in d.of(ev.Command) if c.param1 == 0.0]
    assert d.sup.outcome()[0] == 0


def test_restart_needs_three_samples_back_then_rearms_and_keeps_totals():
    d = Drive(duration_s=5.0)
    d.to_flight()
    for _ in range(1500):
        d.sample()
    last = d.ms
    d.sample(ms=10)          # one stray packet from the past is no reboot
    d.sample(ms=last + 1)
    assert d.sup.phase is Phase.TRAJECTORY
    for ms in (1, 2, 3):     # a new clock, three samples in a row
        d.sample(ms=ms)
    assert d.sup.phase is Phase.PARAMETERS and "vehicle restarted in flight" in d.notes()
    seg = d.sup.summary()["segments"]
    assert len(seg) == 1 and seg[0]["ended_by"] == "vehicle restarted"
    assert seg[0]["last_ms"] == last + 1 and seg[0]["steps"] == 1501
    assert d.sample(ms=4)[-1].controls == (0.0,) * 8  # no core: idle setpoints keep lockstep
    d.parameters()
    for _ in range(20):
        d.sample()
    d.ack()
    assert d.sup.phase is Phase.TRAJECTORY and "re-armed" in d.notes() and "segment 2" in d.notes()
    for _ in range(100):
        d.sample()
    code, doc = d.sup.outcome()
    assert code == 0 and doc["vehicle_restarts"] == 1 and doc["vehicle_disarmed_in_flight"] == 0
    assert doc["steps"] == 100  # the metrics are the last segment's ...
    assert doc["telemetry_received"] == doc["setpoints_sent"] == 20 + 1501 + 1 + 3 + 1 + 20 + 100


@pytest.mark.parametrize("cfg, expect", [({"on_vehicle_restart": "exit"}, "(restarted:"),
                                         ({"max_vehicle_restarts": 0}, "1 times")])
def test_restart_exit_or_too_many_is_status_3(cfg, expect):
    d = Drive(duration_s=5.0, **cfg)
    d.to_flight()
    for _ in range(1200):
        d.sample()
    for ms in (1, 2, 3):
        d.sample(ms=ms)
    code, doc = d.sup.outcome()
    assert d.sup.done and code == 3 and expect in doc["error"] and doc["vehicle_restarts"] == 1


def test_disarm_in_flight_same_clock_is_a_disarm_and_rearms():
    d = Drive(duration_s=5.0)
    d.to_flight()
    for _ in range(100):
        d.sample()
    d.heartbeat(armed=False)  # a GCS disarmed it: not the daemon, not a failsafe
    assert d.sup.phase is Phase.VEHICLE_STOPPED
    d.sample()                # its next sample: the same clock
    assert d.sup.phase is Phase.PARAMETERS
    doc = d.sup.summary()
    assert doc["vehicle_disarmed_in_flight"] == 1 and doc["vehicle_restarts"] == 0
    assert doc["segments"][0]["ended_by"] == "vehicle disarmed"


def test_disarm_with_the_clock_gone_back_is_a_restart():
    d = Drive(duration_s=5.0)
    d.to_flight()
    for _ in range(300):
        d.sample()
    d.heartbeat(armed=False)
    d.sample(ms=5)            # 0.3 s older than the last flown: it rebooted
    doc = d.sup.summary()
    assert doc["vehicle_restarts"] == 1 and doc["vehicle_disarmed_in_flight"] == 0
    assert "went back from 320 to 5" in doc["segments"][0]["detail"]


def test_disarm_check_is_bounded_without_telemetry():
    d = Drive(duration_s=5.0)
    d.to_flight()
    d.sample()
    d.heartbeat(armed=False)
    d.send(ev.Tick(), 1.0)
    assert d.sup.phase is Phase.VEHICLE_STOPPED
    d.send(ev.Tick(), 2.0)    # > 2 s + the telemetry timeout: decided without a sample
    assert d.sup.phase is Phase.PARAMETERS and d.sup.summary()["vehicle_disarmed_in_flight"] == 1


def test_failsafe_in_flight_is_no_disarm_but_never_a_success():
    d = Drive()
    d.to_flight()
    d.heartbeat(armed=False, status=CRITICAL)
    assert d.sup.phase is Phase.TRAJECTORY and "reports failsafe" in d.notes()
    for _ in range(60):
        d.sample()
    code, doc = d.sup.outcome()
    assert code == 3 and "failsafe in flight" in doc["error"]
    assert doc["vehicle_failsafe_in_flight"] and doc["vehicle_disarmed_in_flight"] == 0


def test_gap_stops_setpoints_counts_it_and_resynchronises():
    d = Drive(duration_s=5.0)
    d.to_flight()
    for _ in range(10):
        d.sample()
    n = len(d.of(ev.Setpoint))
    for _ in range(10):
        d.send(ev.Tick(), 0.1)   # a second of wall time without telemetry
    assert len(d.of(ev.Setpoint)) == n  # nothing sent into the gap
    d.sample(ms=d.ms + 600)  # a jump > max_gap_s: the observer restarts
    doc = d.sup.summary()
    assert doc["telemetry_gaps"] == 1 and "telemetry back after 1.0" in d.notes()
    assert doc["telemetry_lost"] == 599 and doc["resyncs"] == 1
    assert d.sup.phase is Phase.TRAJECTORY
    d.send(ev.Tick(), 10 * 0.5 + 31)
    assert d.sup.done and d.sup.outcome()[1]["error"] == "telemetry lost for good"


def test_a_lost_period_reply_is_asked_again_then_the_default_period_is_used():
    d = Drive()
    d.heartbeat()
    for name in SCALE_PARAMS:
        d.send(ev.Parameter(1, name, PARAMS[name], VEHICLE))
    n = len(d.of(ev.ParamRequest))
    for _ in range(2):
        d.send(ev.Tick(), 0.11)
    assert d.of(ev.ParamRequest)[n:] == [ev.ParamRequest(PERIOD_PARAM)] * 2
    assert d.sup.phase is Phase.PARAMETERS
    d.send(ev.Parameter(1, PERIOD_PARAM, 4.0, VEHICLE))
    assert d.sup.phase is Phase.PREARM and "control period 4 ms" in d.notes()
    d = Drive()
    d.heartbeat()
    for name in SCALE_PARAMS:
        d.send(ev.Parameter(1, name, PARAMS[name], VEHICLE))
    for _ in range(4):
        d.send(ev.Tick(), 0.1)
    assert d.sup.phase is Phase.PREARM and "control period 1 ms" in d.notes()  # the default


def test_timeouts_and_refusals_are_errors_with_the_reason():
    d = Drive(heartbeat_timeout_s=1.0)
    d.send(ev.Tick(), 1.5)
    assert d.sup.outcome() == (3, {**d.sup.summary(), "error":
                                   "vehicle heartbeat: no answer within 1 s"})
    d = Drive(param_timeout_s=1.0)
    d.heartbeat()
    for _ in range(3):
        d.send(ev.Tick(), 0.5)
    assert "no answer within 1 s" in d.sup.outcome()[1]["error"]
    assert len(d.of(ev.ParamRequest)) == 3 * 5  # asked again every 0.5 s
    d = Drive()
    d.heartbeat()
    d.send(ev.Parameter(1, "QS_THR_MAX_N", -1.0, VEHICLE))
    for name in SCALE_PARAMS[1:]:
        d.send(ev.Parameter(1, name, 1.0, VEHICLE))
    d.send(ev.Tick(), 0.4)   # QS_CTRL_MS is optional: waited for 0.3 s
    assert "vehicle parameters unusable" in d.sup.outcome()[1]["error"]
    d = Drive()
    d.heartbeat(), d.parameters()
    for _ in range(20):
        d.sample()
    d.ack(mavlink.MAV_RESULT_DENIED)
    assert d.sup.outcome()[1]["error"] == "arm: refused by the vehicle (MAV_RESULT_DENIED)"
    d = Drive(estimator="measured")
    d.heartbeat(), d.parameters()
    for _ in range(20):
        d.sample()   # NaN velocities
    assert "--estimator measured needs the telemetry velocities" in d.sup.outcome()[1]["error"]


def test_stop_before_flight_ends_at_once_and_in_flight_disarms_with_a_short_timeout():
    d = Drive()
    d.heartbeat()
    d.send(ev.Stop("SIGTERM"))
    assert d.sup.done and d.sup.outcome()[0] == 0 and d.sup.summary()["stopped_by"] == "SIGTERM"
    d = Drive(duration_s=5.0, disarm_at_exit=True)
    d.to_flight()
    d.sample()
    d.send(ev.Stop("SIGINT"))
    assert d.sup.phase is Phase.DISARMING
    d.send(ev.Tick(), 1.1)   # 1 s after a signal, not --arm-timeout-s
    assert d.sup.done and "disarm: disarm: no answer within 1 s" in d.notes()
    code, doc = d.sup.outcome()
    assert code == 0 and "error" not in doc and doc["stopped_by"] == "SIGINT"


def test_other_systems_and_unasked_values_leave_no_state():
    d = Drive()
    d.heartbeat(sysid=7)     # first vehicle heard becomes the target
    d.heartbeat(sysid=1)
    for i in range(5000):
        d.send(ev.Parameter(7, f"X{i:06d}", 1.0, VEHICLE))
        d.send(ev.Ack(7, i, 0, VEHICLE))
    for i in range(1000):
        d.send(ev.StatusText(7, f"t{i}", VEHICLE))
    d.send(ev.Telemetry(1, True, 5, (0.0,) * 6, VEHICLE))
    sizes = d.sup.store_sizes()
    # acks: one entry per command the daemon sends (ARM, DO_SET_MODE), however many arrive
    assert sizes["params"] == 0 and sizes["acks"] <= 2 and 100 <= sizes["statustext"] <= 200
    assert sizes["pending_samples"] == 0
    doc = d.sup.summary()
    assert doc["foreign_messages"] == 2  # sysid 1's heartbeat and telemetry
    assert d.sup.target == 7


def _pair_vs_halves(script) -> None:
    """Run `script(drive, step)` twice: step() sends one vehicle step as a TelemetryPair, then
    as its two Telemetry halves; actions, summary and pending store must be the same."""
    runs = []
    for paired in (True, False):
        d = Drive(duration_s=0.2, log_path="x.csv", estimates_rate_hz=100.0)

        def step(ms, att=(0.01, -0.02, 0.3, NAN, NAN, NAN), pos=(0.1, 0.2, -0.3, NAN, NAN, NAN),
                 sysid=1, dt_s=0.001, d=d, paired=paired):
            if paired:
                return d.send(ev.TelemetryPair(sysid, ms, att, pos, VEHICLE), dt_s)
            d.send(ev.Telemetry(sysid, True, ms, att, VEHICLE), dt_s)
            return d.send(ev.Telemetry(sysid, False, ms, pos, VEHICLE))
        script(d, step)
        runs.append((d.actions, d.sup.summary(), d.sup.store_sizes(), d.sup.phase))
    assert repr(runs[0]) == repr(runs[1])  # repr: NaN == NaN in the estimates and log rows


def test_a_telemetry_pair_is_exactly_its_two_halves():
    def script(d, step):
        d.heartbeat(armed=False)
        d.parameters()
        for ms in range(1, 21):
            step(ms)
        d.ack()
        d.heartbeat(armed=True)
        for ms in range(21, 150):
            step(ms, att=(0.01 * ms % 0.3, 0.0, 0.1, NAN, NAN, NAN))
        step(149)                                   # a re-sent step
        step(150, sysid=7)                          # another system: counted twice
        d.send(ev.Telemetry(1, False, 151, (0.0, 0.0, -0.1, NAN, NAN, NAN), VEHICLE))
        step(151)                                   # a lone position of that time waited
        step(152, att=(NAN,) * 6)                   # rejected
        for ms in range(153, 260):
            step(ms, dt_s=0.002)
    _pair_vs_halves(script)
