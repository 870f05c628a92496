"""Flight modes (vehicle.modes) and the onboard autopilot (vehicle.autopilot), without sockets.

The machine alone for PX4's answers; Onboard on a real VehicleCore, stepped as the runner steps
it, for flights in simulated time (takeoff, hold, reposition, RTL, landing, auto-disarm).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsto_sitl.params import Airframe
from vehicle.autopilot import Onboard
from vehicle.core import CoreConfig, VehicleCore
from vehicle.modes import (ACCEPTED, BRAKE, DENIED, TEMP_REJECTED, External, FlightModes, GoTo,
                           Idle, Mode, Sample, Velocity)
from vehicle.params_table import FS_HOLD, FS_LAND, ParamTable, default_specs

AF = Airframe()


def _params(**values) -> ParamTable:
    t = ParamTable(default_specs(AF, 1, 4, 1000, failsafe_action=FS_HOLD))
    for k, v in values.items():
        assert t.set(k, v) is None
    return t


GROUND = Sample(0.0, armed=True, on_ground=True)
AIR = Sample(5.0, armed=True, on_ground=False, position_ned=(1.0, 2.0, -5.0), yaw_ned=0.3)


def test_px4_encoding():
    assert Mode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert Mode.OFFBOARD.custom_mode == 6 << 16 and Mode.POSCTL.custom_mode == 3 << 16
    assert Mode.from_px4(4, 6) is Mode.LAND and Mode.from_px4(4, 0) is Mode.HOLD
    assert Mode.from_px4(6, 9) is Mode.OFFBOARD and Mode.from_px4(1, 0) is None
    assert Mode.HOLD.label == "AUTO.LOITER"


def test_disarm_in_air_denied_unless_forced():
    m = FlightModes(_params())
    d = m.disarm(AIR, force=False)
    assert d.result == DENIED and d.arm is None and "not landed" in d.texts[0][1]
    d = m.disarm(AIR, force=True)
    assert d.result == ACCEPTED and d.arm is False
    assert m.disarm(GROUND, force=False).arm is False


def test_arming_an_armed_flying_vehicle_changes_nothing():
    m = FlightModes(_params())
    m.takeoff(AIR, math.nan)
    d = m.arm(AIR)
    assert d.result == ACCEPTED and d.goal is None and d.arm is None and m.mode is Mode.TAKEOFF
    d = m.arm(Sample(5.0, armed=True, on_ground=False, failsafe=True))  # re-arm ends a failsafe
    assert d.arm is True and m.mode is Mode.HOLD and isinstance(d.goal, Idle)


def test_takeoff_needs_arming_and_uses_mis_takeoff_alt():
    m = FlightModes(_params(MIS_TAKEOFF_ALT=4.0))
    assert m.takeoff(Sample(0.0, armed=False, on_ground=True), math.nan).result == DENIED
    assert m.mode is Mode.HOLD  # nothing half-applied
    d = m.takeoff(GROUND, math.nan)
    assert d.result == ACCEPTED and m.mode is Mode.TAKEOFF
    assert d.goal == GoTo((0.0, 0.0, -4.0), 0.0)
    assert m.takeoff(GROUND, 7.0).goal.position_ned[2] == -7.0


def test_offboard_refused_unless_setpoints_stream_then_lost_to_hold():
    m = FlightModes(_params(COM_OF_LOSS_T=0.5))
    d = m.set_mode(Mode.OFFBOARD, AIR)
    assert d.result == TEMP_REJECTED and m.mode is Mode.HOLD
    goal = GoTo((3.0, 0.0, -5.0), 0.0)
    assert m.offboard_setpoint(AIR, "local", goal).goal is None  # not OFFBOARD: stored only
    d = m.set_mode(Mode.OFFBOARD, Sample(5.2, True, False))
    assert d.result == ACCEPTED and d.goal == goal and m.mode is Mode.OFFBOARD
    new = Velocity((1.0, 0.0, 0.0))
    assert m.offboard_setpoint(Sample(5.3, True, False), "local", new).goal == new
    assert m.offboard_setpoint(Sample(5.4, True, False), "local", new).goal is None  # unchanged
    assert m.step(Sample(5.8, True, False), False).goal is None  # 0.4 s: still streaming
    d = m.step(Sample(6.0, True, False), False)
    assert m.mode is Mode.HOLD and d.goal == BRAKE
    assert any("Offboard lost" in t and "holding" in t for _, t in d.texts)


def test_offboard_loss_to_land_per_com_obl_rc_act():
    m = FlightModes(_params(COM_OF_LOSS_T=0.5, COM_OBL_RC_ACT=FS_LAND))
    m.offboard_setpoint(AIR, "local", BRAKE)
    m.set_mode(Mode.OFFBOARD, AIR)
    d = m.step(Sample(6.0, True, False), False)
    assert m.mode is Mode.LAND and isinstance(d.goal, Velocity) and d.goal.velocity_ned[2] > 0


def test_actuator_setpoints_enter_offboard_only_from_idle():
    m = FlightModes(_params())
    m.arm(GROUND)
    ok, d = m.actuator_setpoint(GROUND)
    assert ok and m.mode is Mode.OFFBOARD and isinstance(d.goal, External)
    m2 = FlightModes(_params())
    m2.arm(GROUND)
    m2.takeoff(GROUND, math.nan)
    ok, _ = m2.actuator_setpoint(GROUND)
    assert not ok and m2.mode is Mode.TAKEOFF  # ignored while the autopilot flies


def test_bad_inputs_change_nothing():
    m = FlightModes(_params())
    assert m.set_mode(None, AIR).result == DENIED
    assert m.change_speed(0, math.nan).result == DENIED
    assert m.change_speed(2, 3.0).result == DENIED  # climb speed: not supported
    assert m.set_home(AIR, (math.nan, 0.0, 0.0)).result == DENIED and m.home_ned == (0, 0, 0)
    assert m.start_mission(AIR, None).result == TEMP_REJECTED and m.mode is Mode.HOLD
    assert m.rtl(GROUND).result == TEMP_REJECTED
    assert m.reposition(GROUND, (1.0, 1.0, -3.0), math.nan, -1).result == TEMP_REJECTED
    assert m.set_mode(Mode.READY, AIR).result == TEMP_REJECTED and m.mode is Mode.HOLD


# ------------------------------------------------------------------ flights in simulated time
class Flight:
    """A VehicleCore + Onboard stepped exactly as vehicle.runner steps them."""

    def __init__(self, **params) -> None:
        cfg = CoreConfig()
        self.core = VehicleCore(AF, cfg, _params(**params))
        self.ob = Onboard(AF, self.core)
        self.texts: list[str] = []

    def do(self, decision) -> int:
        self.texts += [t for _, t in self.ob.apply(decision)]
        return decision.result

    def run(self, seconds: float, until=None) -> None:
        for _ in range(int(round(seconds / 0.004))):
            self.ob.before_step()
            self.texts += [t for _, t in self.core.step(None)]
            self.texts += [t for _, t in self.ob.after_step()]
            if until is not None and until():
                return

    def airborne(self) -> None:
        """Arm, take off (MIS_TAKEOFF_ALT) and wait for Hold."""
        m = self.ob.modes
        assert self.do(m.arm(self.ob.sample())) == ACCEPTED and self.core.armed
        assert self.do(m.takeoff(self.ob.sample(), math.nan)) == ACCEPTED
        self.run(8.0, until=lambda: m.mode is Mode.HOLD)
        assert m.mode is Mode.HOLD and "Takeoff complete" in self.texts

    @property
    def ned(self) -> np.ndarray:
        return np.array(self.core.telemetry().local_ned[0:3])


def test_takeoff_hold_reposition_rtl_land_disarm():
    f = Flight(MIS_TAKEOFF_ALT=3.0, RTL_RETURN_ALT=4.0, COM_DISARM_LAND=1.0)
    m = f.ob.modes
    f.airborne()
    f.run(1.0)
    assert abs(f.ned[2] + 3.0) < 0.05 and np.hypot(*f.ned[0:2]) < 0.05
    # In-air disarm: denied, still armed and flying.
    assert f.do(m.disarm(f.ob.sample(), force=False)) == DENIED and f.core.armed
    # Reposition 6 m north, 2 m east, 2 m higher, at 2 m/s.
    assert f.do(m.reposition(f.ob.sample(), (6.0, 2.0, -5.0), math.nan, 2.0)) == ACCEPTED
    f.run(12.0)
    assert np.linalg.norm(f.ned - [6.0, 2.0, -5.0]) < 0.1
    vmax = 0.0
    assert f.do(m.rtl(f.ob.sample())) == ACCEPTED and m.mode is Mode.RTL
    for _ in range(200):  # up to 20 s: return (at 5 m altitude, above RTL_RETURN_ALT), land
        f.run(0.1)
        vmax = max(vmax, float(np.hypot(*f.core.telemetry().local_ned[3:5])))
        if not f.core.armed:
            break
    assert not f.core.armed and f.core.plant.on_ground
    assert np.hypot(*f.ned[0:2]) < 0.2  # landed at home
    assert vmax <= 2.0 * 1.05  # the reposition speed (2 m/s) holds for the rest of the flight
    assert "Landing detected" in f.texts and m.mode is Mode.HOLD


def test_offboard_velocity_then_loss_holds_in_place():
    f = Flight(COM_OF_LOSS_T=0.5, MIS_TAKEOFF_ALT=2.0)
    m = f.ob.modes
    f.airborne()
    vel = Velocity((1.0, -0.5, 0.0))
    for _ in range(3):  # a stream of the same setpoint, then OFFBOARD
        f.do(m.offboard_setpoint(f.ob.sample(), "local", vel))
        f.run(0.05)
    assert f.do(m.set_mode(Mode.OFFBOARD, f.ob.sample())) == ACCEPTED
    for _ in range(60):  # 3 s streaming at 20 Hz
        f.do(m.offboard_setpoint(f.ob.sample(), "local", vel))
        f.run(0.05)
    v = f.core.telemetry().local_ned[3:6]
    assert v[0] == pytest.approx(1.0, abs=0.05) and v[1] == pytest.approx(-0.5, abs=0.05)
    f.run(1.0)  # the stream stops: COM_OF_LOSS_T later, hold (brake) where it is
    assert m.mode is Mode.HOLD and any("Offboard lost" in t for t in f.texts)
    f.run(3.0)
    here = f.ned.copy()
    f.run(1.0)
    assert np.linalg.norm(f.ned - here) < 0.02 and abs(f.ned[2] + 2.0) < 0.1
    assert isinstance(m.goal, Velocity) and f.core.armed


def test_land_from_hover_then_auto_disarm_after_com_disarm_land():
    f = Flight(MIS_TAKEOFF_ALT=1.5, COM_DISARM_LAND=0.5)
    m = f.ob.modes
    f.airborne()
    assert f.do(m.land(f.ob.sample())) == ACCEPTED and m.mode is Mode.LAND
    f.run(10.0, until=lambda: not f.core.armed)
    assert not f.core.armed and "Landing detected" in f.texts
    assert isinstance(m.goal, Idle) and m.mode is Mode.HOLD


# ------------------------------------------------------------------ missions (vehicle.mission)
def _mission(f: Flight, raws) -> "MissionStore":
    from vehicle.mission import MissionStore
    from vehicle.mission_items import MissionLimits, parse_item
    from vehicle.telemetry import Home
    store = MissionStore()
    items = [parse_item(i, r, Home(), MissionLimits()) for i, r in enumerate(raws)]
    assert all(not isinstance(it, tuple) for it in items), items
    store.replace(items, list(raws))
    f.ob.attach_mission(store, Home())
    return store


def _raw(cmd, n_m=0.0, e_m=0.0, alt_m=0.0, p1=0.0, p2=0.0, p4=math.nan, here=False):
    from vehicle.mission_items import RawItem
    from vehicle.telemetry import Home, mavlink as mav
    h = Home()
    lat = h.lat_deg + math.degrees(n_m / 6378137.0)
    lon = h.lon_deg + math.degrees(e_m / (6378137.0 * math.cos(math.radians(h.lat_deg))))
    x, y = (0, 0) if here else (int(round(lat * 1e7)), int(round(lon * 1e7)))
    return RawItem(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 1, p1, p2, 0.0, p4, x, y, alt_m)


def test_mission_takeoff_waypoints_speed_land_every_item_reached():
    from vehicle.telemetry import mavlink as mav
    f = Flight(COM_DISARM_LAND=0.5)
    store = _mission(f, [
        _raw(mav.MAV_CMD_NAV_TAKEOFF, alt_m=3.0, here=True),
        _raw(mav.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 3.0, p2=0.3),
        _raw(mav.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=1.5),
        _raw(mav.MAV_CMD_NAV_WAYPOINT, 6.0, 4.0, 4.0, p1=1.0, p2=0.3),
        _raw(mav.MAV_CMD_NAV_LOITER_TIME, 0.0, 4.0, 4.0, p1=0.5),
        _raw(mav.MAV_CMD_NAV_LAND, 0.0, 0.0),
    ])
    m = f.ob.modes
    assert f.do(m.start_mission(f.ob.sample(), None)) == DENIED  # disarmed: nothing started
    assert m.mode is Mode.HOLD
    f.do(m.arm(f.ob.sample()))
    assert f.do(m.start_mission(f.ob.sample(), None)) == ACCEPTED and m.mode is Mode.MISSION
    reached, speeds = [], []
    for _ in range(600):  # up to 60 s of simulated time
        f.run(0.1)
        for msg in store.take_broadcasts():
            if msg.get_type() == "MISSION_ITEM_REACHED":
                reached.append(msg.seq)
        if reached and reached[-1] >= 2:
            speeds.append(float(np.hypot(*f.core.telemetry().local_ned[3:5])))
        if not f.core.armed:
            break
    assert reached == [0, 1, 2, 3, 4, 5]
    assert not f.core.armed and f.core.plant.on_ground and np.hypot(*f.ned[0:2]) < 0.5
    assert max(speeds) <= 1.5 * 1.05  # DO_CHANGE_SPEED 1.5 m/s held after item 2
    assert store.state == mav.MISSION_STATE_COMPLETE and m.mode is Mode.HOLD
    assert "Mission: landed" in f.texts


def test_mission_rtl_item_hands_over_and_mode_change_pauses():
    from vehicle.telemetry import mavlink as mav
    f = Flight(RTL_RETURN_ALT=3.0, COM_DISARM_LAND=0.5)
    store = _mission(f, [_raw(mav.MAV_CMD_NAV_TAKEOFF, alt_m=2.0, here=True),
                         _raw(mav.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, 2.0),
                         _raw(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)])
    m = f.ob.modes
    f.do(m.arm(f.ob.sample()))
    f.do(m.start_mission(f.ob.sample(), None))
    f.run(2.0)
    f.do(m.set_mode(Mode.HOLD, f.ob.sample()))  # the pilot takes over mid-mission
    assert store.state == mav.MISSION_STATE_PAUSED and m.mode is Mode.HOLD
    f.do(m.set_mode(Mode.MISSION, f.ob.sample()))  # resumes at the current item
    f.run(30.0, until=lambda: m.mode is Mode.RTL)
    assert m.mode is Mode.RTL and store.state == mav.MISSION_STATE_COMPLETE
    f.run(30.0, until=lambda: not f.core.armed)
    assert not f.core.armed and np.hypot(*f.ned[0:2]) < 0.3


def test_offboard_attitude_and_body_rate_setpoints_fly_the_stabiliser():
    from vehicle.modes import Attitude
    f = Flight(MIS_TAKEOFF_ALT=3.0)
    m = f.ob.modes
    f.airborne()
    hover = AF.hover_thrust_n / AF.max_thrust_n
    att = Attitude(hover / math.cos(0.1), attitude_ned=(0.1, 0.0, 0.5))
    f.do(m.offboard_setpoint(f.ob.sample(), "attitude", att))
    assert f.do(m.set_mode(Mode.OFFBOARD, f.ob.sample())) == ACCEPTED

    def stream(goal, seconds):
        for _ in range(int(seconds * 10)):
            f.do(m.offboard_setpoint(f.ob.sample(), "attitude", goal))
            f.run(0.1)

    stream(att, 2.0)
    roll, pitch, yaw = f.core.telemetry().attitude[0:3]
    assert (roll, pitch, yaw) == pytest.approx((0.1, 0.0, 0.5), abs=0.01)
    assert not f.ob.autopilot.engaged and m.mode is Mode.OFFBOARD  # the cascade is off
    stream(Attitude(hover, body_rates_frd=(0.0, 0.0, 0.4)), 1.0)
    assert f.core.telemetry().attitude[5] == pytest.approx(0.4, abs=0.02)


def _modes_state(m: FlightModes) -> tuple:
    return (m.mode, m.phase, m.goal, m.setpoint_s, m.setpoint_kind, m.offboard_goal,
            m.speed_mps, m.home_ned, m._landed_s)


def _mode_states():
    """FlightModes in the states a flight reaches (fresh each), with what led there."""
    def fresh():
        return FlightModes(_params())
    out = []
    m = fresh()
    out.append(("boot", m))
    m = fresh()
    m.arm(GROUND)
    m.actuator_setpoint(GROUND)
    out.append(("offboard actuators", m))
    m = fresh()
    m.arm(GROUND)
    m.actuator_setpoint(GROUND)
    m.offboard_setpoint(GROUND, "local", BRAKE)
    m.set_mode(Mode.OFFBOARD, GROUND)
    out.append(("offboard position after actuators", m))
    m = fresh()
    m.takeoff(AIR, math.nan)
    out.append(("takeoff", m))
    m = fresh()
    m.rtl(AIR)
    out.append(("rtl", m))
    m = fresh()
    m.land(AIR)
    out.append(("land", m))
    m = fresh()
    m.land(GROUND)
    out.append(("landed", m))
    return out


@pytest.mark.parametrize("armed", [True, False])
@pytest.mark.parametrize("on_ground", [True, False])
def test_quiet_means_step_decides_nothing(armed, on_ground):
    """Onboard.after_step skips step() when FlightModes.quiet: in every state where it says
    so, step() returns an empty Decision and changes nothing, whatever the Sample."""
    seen_quiet = 0
    for name, m in _mode_states():
        if not m.quiet(armed):
            continue
        seen_quiet += 1
        for t, reached in ((0.0, False), (50.0, True), (1e6, False)):  # far past the loss time
            before = _modes_state(m)
            d = m.step(Sample(t, armed, on_ground, (1.0, 2.0, -3.0), 0.1), reached)
            assert (d.result, d.goal, d.arm, d.reason, d.texts) == (None, None, None, "", []), name
            assert _modes_state(m) == before, name
    assert seen_quiet == (1 if armed else 0)  # armed in OFFBOARD on actuators only


def test_actuator_as_is_notes_the_setpoint_as_actuator_setpoint_does():
    for name, m in _mode_states():
        for s in (GROUND, AIR, Sample(7.0, armed=False, on_ground=True)):
            ref = FlightModes(_params())
            ref.__dict__.update({k: v for k, v in m.__dict__.items()})
            fast = m.actuator_as_is(s.time_s, s.armed)
            if fast:  # obeyed, nothing decided: what actuator_setpoint returns there
                ok, d = ref.actuator_setpoint(s)
                assert ok and (d.goal, d.arm, d.texts) == (None, None, [])
                assert _modes_state(ref) == _modes_state(m), name
            assert (m.setpoint_s, m.setpoint_kind) == (s.time_s, "actuator"), name


def _onboard_flight(fast: bool, n_steps: int = 300):
    """Actuator setpoints to a core as the vehicle's handler gives them: through
    Onboard.actuator_setpoint (fast) or the Sample + Decision path it shortens."""
    core = VehicleCore(AF, CoreConfig(), _params())
    ob = Onboard(AF, core)
    log = []
    for k in range(n_steps):
        if k == 20:
            log.append(ob.apply(ob.modes.arm(ob.sample())))
        if k == 150:  # a takeoff: the setpoints are then refused
            log.append(ob.apply(ob.modes.takeoff(ob.sample(), math.nan)))
        if fast:
            obey, texts = ob.actuator_setpoint()
        else:
            obey, d = ob.modes.actuator_setpoint(ob.sample())
            texts = ob.apply(d)
        log.append((obey, texts, ob.modes.mode))
        if obey:
            core.submit_setpoint([0.0, 0.0, 0.0, 0.6])
        ob.before_step()
        log.append(core.step(None))
        if fast:
            log.append(ob.after_step())
        else:  # after_step's general path, as it was
            s = ob.sample()
            reached = ob.autopilot.engaged and ob.autopilot.reached(
                core.telemetry(), core.params["NAV_ACC_RAD"])
            log.append(ob.apply(ob.modes.step(s, reached)))
    return log, core.plant.x.tobytes(), _modes_state(ob.modes)


def test_onboard_fast_paths_fly_as_the_general_path():
    fast, slow = _onboard_flight(True), _onboard_flight(False)
    assert fast == slow
    modes = [e[2] for e in fast[0] if isinstance(e, tuple) and len(e) == 3]
    assert Mode.OFFBOARD in modes and Mode.TAKEOFF in modes  # both paths were exercised
