"""PX4 actuator-control group 0 normalisation, shared by the vehicle and the offboard daemon.

SET_ACTUATOR_CONTROL_TARGET / ACTUATOR_CONTROL_TARGET carry ``controls[8]`` (float32):

    controls[0..2] = roll, pitch, yaw torque in the FRD body frame / max torque per axis, [-1, 1]
    controls[3]    = collective thrust / max thrust, [0, 1]
    controls[4..7] = unused (sent as 0)

The numerics are in the paper frame (body FLU); the FLU <-> FRD conversion comes from
quadsto_sitl.frames. A setpoint with any non-finite control is rejected whole
(:class:`NonFiniteSetpoint`); values out of range are clamped and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .frames import body_flu_from_frd, body_frd_from_flu
from .params import Airframe, ConfigError

N_CONTROLS = 8


class NonFiniteSetpoint(ValueError):
    """A control value is NaN or infinite: the whole setpoint is rejected."""


@dataclass(frozen=True)
class ActuationScales:
    """Normalisation constants (the vehicle's parameters, read by the controller)."""

    max_thrust_n: float
    max_torque_nm: tuple[float, float, float]  # roll, pitch, yaw (same magnitude FLU/FRD)

    def __post_init__(self) -> None:
        vals = (self.max_thrust_n, *self.max_torque_nm)
        if len(self.max_torque_nm) != 3 or not all(math.isfinite(v) and v > 0 for v in vals):
            raise ConfigError(f"actuation scales must be 3 + 1 finite numbers > 0, got {vals!r}")

    @classmethod
    def from_airframe(cls, airframe: Airframe) -> "ActuationScales":
        return cls(airframe.max_thrust_n, tuple(float(v) for v in airframe.max_torque_nm))


class Wrench(NamedTuple):
    """Decoded setpoint in the paper frame."""

    thrust_n: float
    torque_flu_nm: np.ndarray  # (3,)
    n_clamped: int  # how many of controls[0..3] were out of range and clamped


def all_finite(values) -> bool:
    """Every value finite: the one check a setpoint is rejected whole by."""
    isfinite = math.isfinite
    for v in values:  # a loop: cheaper than all() over a generator for 4-8 values
        if not isfinite(v):
            return False
    return True


def _clamp(v: float, lo: float, hi: float) -> tuple[float, int]:
    if v < lo:
        return lo, 1
    if v > hi:
        return hi, 1
    return v, 0


# Both functions run every control step on both sides of the link: they work on Python floats
# (the same IEEE double operations as NumPy's, so the same bits) and use NumPy only to report
# a bad input, as they always did.

def controls_from_wrench(thrust_n: float, torque_flu_nm, scales: ActuationScales
                         ) -> tuple[np.ndarray, int]:
    """Normalise (thrust, FLU torque) into 8 group-0 controls; returns (controls, n_clamped).

    Raises NonFiniteSetpoint on NaN/inf input.
    """
    if len(torque_flu_nm) == 3:
        t0, t1, t2 = float(torque_flu_nm[0]), float(torque_flu_nm[1]), float(torque_flu_nm[2])
        if math.isfinite(thrust_n) and math.isfinite(t0) and math.isfinite(t1) \
                and math.isfinite(t2):
            m = scales.max_torque_nm
            out = np.zeros(N_CONTROLS)
            out[0], n0 = _clamp(t0 / m[0], -1.0, 1.0)
            out[1], n1 = _clamp(-t1 / m[1], -1.0, 1.0)  # FLU -> FRD
            out[2], n2 = _clamp(-t2 / m[2], -1.0, 1.0)
            out[3], n3 = _clamp(thrust_n / scales.max_thrust_n, 0.0, 1.0)
            return out, n0 + n1 + n2 + n3
    t = np.asarray(torque_flu_nm, dtype=np.float64)
    if not (math.isfinite(thrust_n) and np.all(np.isfinite(t))):
        raise NonFiniteSetpoint(f"non-finite wrench: thrust {thrust_n!r}, torque {t.tolist()!r}")
    frd = body_frd_from_flu(t)
    out = np.zeros(N_CONTROLS)
    n = 0
    for i in range(3):
        out[i], c = _clamp(frd[i] / scales.max_torque_nm[i], -1.0, 1.0)
        n += c
    out[3], c = _clamp(thrust_n / scales.max_thrust_n, 0.0, 1.0)
    return out, n + c


def wrench_floats(controls, scales: ActuationScales) -> tuple | None:
    """wrench_from_controls of a list or tuple of >= 4 finite numbers as Python floats
    (thrust_n, tau_x, tau_y, tau_z FLU, n_clamped); None for anything else (then
    wrench_from_controls decodes it or says why not). The vehicle's per-step decode."""
    if type(controls) not in (list, tuple) or len(controls) < 4:
        return None
    try:
        c = [float(v) for v in controls]
    except (TypeError, ValueError):
        return None
    if not all_finite(c):
        return None
    m = scales.max_torque_nm
    r, n0 = _clamp(c[0], -1.0, 1.0)
    p, n1 = _clamp(c[1], -1.0, 1.0)
    y, n2 = _clamp(c[2], -1.0, 1.0)
    u, n3 = _clamp(c[3], 0.0, 1.0)
    # FRD -> FLU: the same products and sign changes as body_flu_from_frd
    return u * scales.max_thrust_n, r * m[0], -(p * m[1]), -(y * m[2]), n0 + n1 + n2 + n3


def wrench_from_controls(controls, scales: ActuationScales) -> Wrench:
    """Decode group-0 controls (4 or 8 values) into thrust (N) and FLU torque (N m).

    Every value given is checked: any NaN/inf rejects the whole setpoint (NonFiniteSetpoint).
    controls[0..2] are clamped to [-1, 1] and controls[3] to [0, 1]; clamps are counted.
    """
    w = wrench_floats(controls, scales)
    if w is not None:
        return Wrench(w[0], np.array(w[1:4]), w[4])
    c = np.asarray(controls, dtype=np.float64)
    if c.ndim != 1 or c.shape[0] < 4:
        raise ValueError(f"need at least 4 controls, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise NonFiniteSetpoint("non-finite control value(s) at index "
                                + ", ".join(str(i) for i in np.flatnonzero(~np.isfinite(c))))
    n = 0
    frd = np.zeros(3)
    for i in range(3):
        v, k = _clamp(float(c[i]), -1.0, 1.0)
        frd[i] = v * scales.max_torque_nm[i]
        n += k
    u, k = _clamp(float(c[3]), 0.0, 1.0)
    return Wrench(u * scales.max_thrust_n, body_flu_from_frd(frd), n + k)
