"""AUTO.MISSION: flies the uploaded mission (vehicle.mission.MissionStore) item by item.

Socket-free: vehicle.modes asks ``start`` for the first goal and ``step`` after each physics
step. An item is reached when the vehicle is within its acceptance radius (NAV_WAYPOINT's
param2, else NAV_ACC_RAD; a takeoff: within TAKEOFF_ALT_TOL_M of its altitude); then
MISSION_ITEM_REACHED is queued, the hold time (NAV_WAYPOINT param1, NAV_LOITER_TIME) runs in
simulated time, and the next item becomes current (MISSION_CURRENT). NAV_LAND flies over its
point (if it has one) and descends at MPC_LAND_SPEED; the mode machine's landing detection then
idles and disarms. NAV_RETURN_TO_LAUNCH hands over to AUTO.RTL. DO_CHANGE_SPEED (ground/air
speed) sets the horizontal speed of what follows. An item with autocontinue = 0 ends the run in
Hold once reached (PX4 waits there). After the last item: Hold, MISSION_STATE_COMPLETE.
A new mission (store.version) or MISSION_SET_CURRENT (store.current) while flying takes effect
at the next step, from the store's current item.
"""

from __future__ import annotations

import math

from .mission import MissionStore
from .mission_items import (DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH,
                            NAV_TAKEOFF, NAV_WAYPOINT, MissionItem)
from .modes import GoTo, Sample, Velocity
from .params_table import ParamTable
from .telemetry import Home, mavlink

TAKEOFF_ALT_TOL_M = 0.3
ACTIVE, PAUSED, COMPLETE = (mavlink.MISSION_STATE_ACTIVE, mavlink.MISSION_STATE_PAUSED,
                            mavlink.MISSION_STATE_COMPLETE)


class MissionExecutor:
    """The flight side of a mission (see the module docstring)."""

    def __init__(self, store: MissionStore, params: ParamTable, home: Home,
                 home_down_fn=None) -> None:
        self.store = store
        self.params = params
        self.home = home
        # where DO_SET_HOME put the home point (down, m): relative altitudes are above it
        self.home_down_fn = home_down_fn if home_down_fn is not None else (lambda: 0.0)
        self.speed_mps = math.nan
        self.seq = -1
        self.version = -1
        self.phase = ""           # go | hold | descend | landed
        self.hold_until_s = math.inf
        self.target: tuple = (math.nan, math.nan, math.nan)

    def ready(self) -> bool:
        return len(self.store.items) > 0

    def pause(self) -> None:
        if self.store.state == ACTIVE:  # a finished mission stays COMPLETE
            self.store.set_progress(PAUSED, False)

    def start(self, s: Sample, first_item: int | None) -> tuple:
        """MISSION_START / AUTO.MISSION: fly from first_item (or the store's current item);
        (goal, texts, done) as ``step``."""
        if first_item is not None:
            self.store.set_current(first_item)
        self.version = self.store.version
        self.store.set_progress(ACTIVE, True)
        return self._begin(s, self.store.current)

    # ---------------------------------------------------------------- per item
    def _item(self) -> MissionItem:
        return self.store.items[self.seq]

    def _begin(self, s: Sample, seq: int) -> tuple:
        """Make item seq current; returns (goal or None, texts, done)."""
        texts = []
        while True:
            if seq >= len(self.store.items):
                self.store.set_progress(COMPLETE, False)
                return None, texts + [("INFO", "Mission finished")], "hold"
            self.seq = seq
            self.store.set_current(seq)
            it = self._item()
            if it.command != DO_CHANGE_SPEED:
                break
            if it.speed_type in (0, 1):
                self.speed_mps = math.nan if it.speed_mps == -2.0 else (
                    it.speed_mps if math.isfinite(it.speed_mps) else self.speed_mps)
            self.store.item_reached(seq)
            seq += 1
        if it.command == NAV_RETURN_TO_LAUNCH:
            self.store.item_reached(seq)
            self.store.set_progress(COMPLETE, False)
            return None, texts + [("INFO", "Mission: return to launch")], "rtl"
        n, e, d = it.ned(self.home, self.home_down_fn())
        here = s.position_ned
        n = here[0] if math.isnan(n) else n
        e = here[1] if math.isnan(e) else e
        if it.command == NAV_LAND:
            self.target = (n, e, 0.0)
            if math.hypot(n - here[0], e - here[1]) > self._radius(it):
                self.phase = "go"
                return GoTo((n, e, here[2]), it.yaw_rad, self.speed_mps), texts, None
            self.phase = "descend"
            return self._descend(), texts, None
        self.target = (n, e, here[2] if math.isnan(d) else d)
        self.phase = "go"
        self.hold_until_s = math.inf
        return GoTo(self.target, it.yaw_rad, self.speed_mps), texts, None

    def _descend(self):
        return Velocity((0.0, 0.0, self.params["MPC_LAND_SPEED"]))

    def _radius(self, it: MissionItem) -> float:
        r = it.acceptance_radius_m
        return r if math.isfinite(r) and r > 0 else self.params["NAV_ACC_RAD"]

    def _arrived(self, s: Sample, it: MissionItem) -> bool:
        p, t = s.position_ned, self.target
        if it.command == NAV_TAKEOFF:
            return abs(p[2] - t[2]) <= TAKEOFF_ALT_TOL_M
        if it.command == NAV_LAND:
            return math.hypot(p[0] - t[0], p[1] - t[1]) <= self._radius(it)
        return math.dist(p, t) <= self._radius(it)

    def step(self, s: Sample, reached: bool) -> tuple:
        """After a physics step in AUTO.MISSION: (new goal or None, texts, done) where done is
        None, "hold" (leave for Hold) or "rtl" (leave for AUTO.RTL)."""
        st = self.store
        if st.version != self.version or (st.current != self.seq and self.phase != "landed"):
            self.version = st.version
            if not self.ready():
                return None, [("WARNING", "Mission cleared")], "hold"
            st.set_progress(ACTIVE, True)
            return self._begin(s, st.current)
        if self.seq < 0 or self.seq >= len(st.items):
            return None, [], "hold"
        it = self._item()
        if self.phase == "go" and self._arrived(s, it):
            if it.command == NAV_LAND:
                if not reached:  # descend from the point itself, the reference at rest there
                    return None, [], None
                self.phase = "descend"
                return self._descend(), [], None
            st.item_reached(self.seq)
            self.phase = "hold"
            self.hold_until_s = s.time_s + (it.hold_s if it.command in (NAV_WAYPOINT,
                                                                          NAV_LOITER_TIME) else 0)
        if self.phase == "descend" and s.on_ground:
            st.item_reached(self.seq)
            st.set_progress(COMPLETE, False)
            self.phase = "landed"
            return None, [("INFO", "Mission: landed")], None
        if self.phase == "hold" and s.time_s >= self.hold_until_s:
            if not it.autocontinue:
                st.set_progress(PAUSED, False)
                return None, [("INFO", f"Mission: waiting at item {self.seq} (autocontinue 0)")
                              ], "hold"
            return self._begin(s, self.seq + 1)
        return None, [], None
