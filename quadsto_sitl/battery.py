"""A LiPo pack discharged by the rotors' power: what BATTERY_STATUS and SYS_STATUS report.

Per rotor, momentum theory gives the ideal induced power of a thrust f in hover,
f^1.5 / sqrt(2 rho A); dividing by the rotor's figure of merit and the motor+ESC efficiency
gives the electrical power it draws. The pack is an open-circuit voltage curve of the state of
charge (per cell, a typical LiPo curve) in series with an internal resistance R, so the pack
current for a total power P solves R I^2 - V_oc I + P = 0 (the smaller root; beyond the
pack's maximum power V_oc^2 / 4R it delivers that). Charge and energy are integrated with the
current held over each step. The battery does not feed back on the flight: thrust never sags
(the plant stays the paper's); an empty pack reads 0 % at the empty voltage.

Defaults: a 4S 5000 mAh pack, 10-inch rotors: about 150 W and 10 A in hover for the paper's
1.4 kg airframe, i.e. roughly half an hour of hover.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

# Open-circuit voltage of one LiPo cell against the state of charge (0..1).
SOC_POINTS = np.array([0.0, 0.05, 0.10, 0.20, 0.50, 0.80, 0.90, 1.00])
CELL_OCV_V = np.array([3.30, 3.50, 3.60, 3.70, 3.80, 3.95, 4.05, 4.20])


@dataclass(frozen=True)
class BatteryParams:
    """The pack and the rotors' power model."""

    cells: int = 4
    capacity_mah: float = 5000.0
    internal_resistance_ohm: float = 0.02   # the whole pack
    rotor_radius_m: float = 0.127           # 10-inch propellers
    air_density_kgpm3: float = 1.225
    figure_of_merit: float = 0.6
    drive_efficiency: float = 0.8           # motor and ESC
    avionics_w: float = 5.0

    def __post_init__(self) -> None:
        if not isinstance(self.cells, int) or not 1 <= self.cells <= 14:
            raise ValueError(f"cells must be an int 1..14, got {self.cells!r}")
        for name in ("capacity_mah", "internal_resistance_ohm", "rotor_radius_m",
                     "air_density_kgpm3", "figure_of_merit", "drive_efficiency"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if self.figure_of_merit > 1 or self.drive_efficiency > 1:
            raise ValueError("figure_of_merit and drive_efficiency must be <= 1")
        if not (math.isfinite(self.avionics_w) and self.avionics_w >= 0):
            raise ValueError("avionics_w must be finite and >= 0")

    @property
    def full_voltage_v(self) -> float:
        return float(CELL_OCV_V[-1]) * self.cells

    @property
    def empty_voltage_v(self) -> float:
        return float(CELL_OCV_V[0]) * self.cells


_FLOAT_MAX = float(np.finfo(float).max)


def rotor_power_w(rotor_thrust_n, p: BatteryParams) -> float:
    """Electrical power (W) the four rotors draw at these thrusts (N), plus the avionics."""
    return _power_w(rotor_thrust_n, *_power_constants(p))


def _power_constants(p: BatteryParams) -> tuple[float, float, float]:
    """sqrt(2 rho A), figure of merit x drive efficiency, avionics W: rotor_power_w's
    constants (a Battery computes them once, not every control step)."""
    area = math.pi * p.rotor_radius_m ** 2
    return (math.sqrt(2.0 * p.air_density_kgpm3 * area), p.figure_of_merit * p.drive_efficiency,
            p.avionics_w)


def _power_w(rotor_thrust_n, root_w: float, efficiency: float, avionics_w: float) -> float:
    # Every control step: four Python floats, not NumPy temporaries (the values of
    # np.clip(np.nan_to_num(f, nan=0.0), 0, None) and np.sum(f ** 1.5) to the last bit or
    # two: NumPy's vector pow is not C's correctly rounded one).
    total = 0.0
    if isinstance(rotor_thrust_n, np.ndarray):
        rotor_thrust_n = rotor_thrust_n.tolist()  # the same doubles, without NumPy scalars
    for v in rotor_thrust_n:
        v = float(v)
        if v != v:
            v = 0.0
        elif v == math.inf:
            v = _FLOAT_MAX  # nan_to_num's +inf
        try:
            total += max(v, 0.0) ** 1.5
        except OverflowError:  # NumPy gives inf there
            total = math.inf
    return total / root_w / efficiency + avionics_w


_XP, _FP = SOC_POINTS.tolist(), CELL_OCV_V.tolist()


def _interp(x: float) -> float:
    """``np.interp(x, SOC_POINTS, CELL_OCV_V)`` for one x in [0, 1], in Python floats (every
    control step): NumPy's own operations, slope = dy / dx, then slope * (x - x_j) + y_j
    (tests/unit/test_battery.py checks the bits)."""
    xp, fp = _XP, _FP
    j = bisect.bisect_right(xp, x) - 1
    if j >= len(xp) - 1:  # x at (or past) the last point
        return fp[-1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


def open_circuit_voltage_v(soc: float, p: BatteryParams) -> float:
    return _interp(min(max(soc, 0.0), 1.0)) * p.cells


def pack_current_a(power_w: float, ocv_v: float, resistance_ohm: float) -> float:
    """Current delivering ``power_w`` from ``ocv_v`` behind ``resistance_ohm`` (smaller root;
    the maximum-power current ocv / 2R if the power is beyond the pack)."""
    disc = ocv_v * ocv_v - 4.0 * resistance_ohm * power_w
    if disc <= 0.0:
        return ocv_v / (2.0 * resistance_ohm)
    return 2.0 * power_w / (ocv_v + math.sqrt(disc))  # = (ocv - sqrt(disc)) / 2R, stable


class Battery:
    """State of one pack; ``step(rotor_thrust_n, dt_s)`` discharges it over one step."""

    def __init__(self, params: BatteryParams | None = None) -> None:
        self.params = params or BatteryParams()
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.current_a = 0.0
        self.power_w = 0.0
        self.voltage_v = open_circuit_voltage_v(1.0, self.params)
        self._constants: tuple | None = None  # (params, *_power_constants(params))

    @property
    def soc(self) -> float:
        """State of charge, 0..1."""
        return max(0.0, 1.0 - self.consumed_mah / self.params.capacity_mah)

    @property
    def remaining_pct(self) -> int:
        return int(round(100.0 * self.soc))

    @property
    def time_remaining_s(self) -> float:
        """At the present current; inf while nothing is drawn."""
        if self.current_a <= 0.0:
            return math.inf
        return self.soc * self.params.capacity_mah * 3.6 / self.current_a

    def step(self, rotor_thrust_n, dt_s: float) -> None:
        p = self.params
        k = self._constants
        if k is None or k[0] is not p:
            k = self._constants = (p, *_power_constants(p))
        # open_circuit_voltage_v(self.soc, p) and rotor_power_w(rotor_thrust_n, p), inline
        soc = max(0.0, 1.0 - self.consumed_mah / p.capacity_mah)
        ocv = _interp(min(max(soc, 0.0), 1.0)) * p.cells
        power = self.power_w = _power_w(rotor_thrust_n, k[1], k[2], k[3])
        r = p.internal_resistance_ohm
        current = self.current_a = pack_current_a(power, ocv, r)
        voltage = self.voltage_v = ocv - current * r
        self.consumed_mah += current * dt_s / 3.6
        self.energy_j += voltage * current * dt_s
