"""Message-interval scheduling for one link (wall-clock), as SET_MESSAGE_INTERVAL changes it."""

from __future__ import annotations

import math

from quadsto_sitl.mavwire.dialect import MsgId

# The message ids the vehicle sends, by name, from the one table (quadsto_sitl.mavwire.dialect).
HEARTBEAT, SYS_STATUS, ATTITUDE = MsgId.HEARTBEAT, MsgId.SYS_STATUS, MsgId.ATTITUDE
ATTITUDE_QUATERNION, LOCAL_POSITION_NED = MsgId.ATTITUDE_QUATERNION, MsgId.LOCAL_POSITION_NED
GLOBAL_POSITION_INT, ACTUATOR_CONTROL_TARGET = MsgId.GLOBAL_POSITION_INT, MsgId.ACTUATOR_CONTROL_TARGET
AUTOPILOT_VERSION, HOME_POSITION = MsgId.AUTOPILOT_VERSION, MsgId.HOME_POSITION
EXTENDED_SYS_STATE, GPS_RAW_INT = MsgId.EXTENDED_SYS_STATE, MsgId.GPS_RAW_INT
MISSION_CURRENT, VFR_HUD, BATTERY_STATUS = MsgId.MISSION_CURRENT, MsgId.VFR_HUD, MsgId.BATTERY_STATUS
STREAMABLE = (HEARTBEAT, SYS_STATUS, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
              GLOBAL_POSITION_INT, ACTUATOR_CONTROL_TARGET, HOME_POSITION, EXTENDED_SYS_STATE,
              GPS_RAW_INT, MISSION_CURRENT, VFR_HUD, BATTERY_STATUS)
# The offboard/API link (14540+i) at PX4's "onboard" MAVLink mode rates, for the messages the
# vehicle has. ATTITUDE and LOCAL_POSITION_NED are not here: on this link they are the
# per-step messages (lockstep: once per control step; real time: every step).
API_RATES_HZ = {HEARTBEAT: 1.0, SYS_STATUS: 5.0, EXTENDED_SYS_STATE: 5.0,
                ATTITUDE_QUATERNION: 50.0, GLOBAL_POSITION_INT: 50.0, HOME_POSITION: 0.5,
                GPS_RAW_INT: 10.0, VFR_HUD: 10.0, BATTERY_STATUS: 0.5, MISSION_CURRENT: 1.0,
                ACTUATOR_CONTROL_TARGET: 10.0}


class StreamScheduler:
    """Per-message rates (Hz, 0 = off) and when each is next due, without bursts after stalls."""

    def __init__(self, rates_hz: dict[int, float], now_s: float) -> None:
        self.default_rates_hz = dict(rates_hz)
        self.rates_hz: dict[int, float] = {}
        self._next: dict[int, float] = {}
        self.first_s = math.inf  # min(self._next.values()): due() and the loop look no further
        for msgid, rate in rates_hz.items():
            self.set_rate(msgid, rate, now_s)

    def set_rate(self, msgid: int, rate_hz: float, now_s: float) -> None:
        if rate_hz > 0 and math.isfinite(rate_hz):
            self.rates_hz[msgid] = rate_hz
            self._next[msgid] = now_s
        else:
            self.rates_hz.pop(msgid, None)
            self._next.pop(msgid, None)
        self.first_s = min(self._next.values(), default=math.inf)

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL semantics: -1 disabled, else the interval in microseconds."""
        r = self.rates_hz.get(msgid)
        return -1 if r is None else int(round(1e6 / r))

    def due(self, now_s: float) -> list[int]:
        if now_s < self.first_s:  # the loop asks every pass (every control step in lockstep)
            return []
        out = []
        for msgid, t in self._next.items():
            if now_s >= t:
                out.append(msgid)
                period = 1.0 / self.rates_hz[msgid]
                t += period
                self._next[msgid] = t if t > now_s else now_s + period
        self.first_s = min(self._next.values(), default=math.inf)
        return out

    def next_deadline(self) -> float:
        return self.first_s
