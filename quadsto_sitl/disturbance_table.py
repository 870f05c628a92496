"""The compiled evaluation of a disturbance document: its table and `evaluate`.

The offline engine, the vehicle's plant (through its Zenoh channel) and the ground tools
evaluate a validated document (quadsto_sitl.disturbances) with this one compiled function, so
a disturbance acts identically offline and live at any simulated time.

Table (what the compiled loops read): float64 array (n, NCOL), one row per primitive waveform
(a noise entry expands into NOISE_COMPONENTS sinusoid rows), columns COL_*:

    COL_KIND      KIND_SINUSOID | KIND_STEP | KIND_GUST
    COL_OUT       index into out12 (0..11)
    COL_START_S   start time (NaN = unresolved start: never active)
    COL_END_S     end time, exclusive (inf = no duration)
    COL_AMP       amplitude (noise: per-component amplitude)
    COL_OMEGA     rad/s: 2 pi frequency_hz (sinusoid), 2 pi / length_s (gust)
    COL_PHASE_RAD phase (sinusoid)
    COL_BIAS      bias (sinusoid)
    COL_LENGTH_S  gust length

evaluate(table, t_s, out12) overwrites out12 with the sum of the rows active at t_s:
out12[0:6] accelerations on roll pitch yaw x y z (d_j), out12[6:9] world force (N, NWU),
out12[9:12] body torque (N m, FLU).
"""

from __future__ import annotations

import math

import numpy as np
from .kernel_cache import njit

__all__ = ["build_table", "evaluate", "noise_components", "NCOL", "NOISE_COMPONENTS"]

NOISE_COMPONENTS = 32
KIND_SINUSOID, KIND_STEP, KIND_GUST = 0, 1, 2
(COL_KIND, COL_OUT, COL_START_S, COL_END_S, COL_AMP, COL_OMEGA, COL_PHASE_RAD, COL_BIAS,
 COL_LENGTH_S) = range(9)
NCOL = 9

_MASK64 = (1 << 64) - 1


def _splitmix64(state: int) -> tuple[int, int]:
    state = (state + 0x9E3779B97F4A7C15) & _MASK64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return state, z ^ (z >> 31)


def noise_components(cutoff_hz: float, seed: int) -> list[tuple[float, float]]:
    """(frequency_hz, phase_rad) of the noise's sinusoids; same seed, same list, anywhere."""
    state = seed & _MASK64
    out = []
    for k in range(NOISE_COMPONENTS):
        state, r1 = _splitmix64(state)
        state, r2 = _splitmix64(state)
        u1 = (r1 >> 11) / float(1 << 53)  # [0, 1)
        u2 = (r2 >> 11) / float(1 << 53)
        freq = cutoff_hz * (k + 1.0 - u1) / NOISE_COMPONENTS  # (k/K, (k+1)/K] * cutoff
        out.append((freq, 2.0 * math.pi * u2))
    return out


def build_table(entries) -> np.ndarray:
    """The (n, NCOL) table of validated entries (disturbances.Disturbance), row by row."""
    rows = []
    for e in entries:
        start = math.nan if e.start_s is None else e.start_s
        end = math.inf if e.duration_s is None else start + e.duration_s
        out = e.out_index
        if e.type == "sinusoid":
            rows.append((KIND_SINUSOID, out, start, end, e.amplitude,
                         2.0 * math.pi * e.frequency_hz, e.phase_rad, e.bias, 0.0))
        elif e.type == "step":
            rows.append((KIND_STEP, out, start, end, e.amplitude, 0.0, 0.0, 0.0, 0.0))
        elif e.type == "gust":
            rows.append((KIND_GUST, out, start, end, e.amplitude, 2.0 * math.pi / e.length_s,
                         0.0, 0.0, e.length_s))
        else:  # noise
            a = e.amplitude * math.sqrt(2.0 / NOISE_COMPONENTS)
            for f, ph in noise_components(e.cutoff_hz, e.seed):
                rows.append((KIND_SINUSOID, out, start, end, a, 2.0 * math.pi * f, ph, 0.0,
                             0.0))
    if not rows:
        return np.zeros((0, NCOL), dtype=np.float64)
    return np.array(rows, dtype=np.float64)


@njit(cache=True)
def evaluate(table, t_s, out12):
    """Overwrite out12 with the disturbance acting at simulated time t_s.

    Parameters
    ----------
    table : (n, NCOL) float64 array, build_table's (DisturbanceSet.table)
    t_s : float, simulated time (s)
    out12 : (12,) float64 array; [0:6] d_j for roll pitch yaw x y z, [6:9] world force (N,
        NWU), [9:12] body torque (N m, FLU). A row acts on start <= t_s < end.
    """
    for i in range(12):
        out12[i] = 0.0
    for r in range(table.shape[0]):
        start = table[r, COL_START_S]
        if not (t_s >= start and t_s < table[r, COL_END_S]):
            continue
        tau = t_s - start
        kind = int(table[r, COL_KIND])
        amp = table[r, COL_AMP]
        if kind == KIND_SINUSOID:
            v = table[r, COL_BIAS] + amp * np.sin(table[r, COL_OMEGA] * tau
                                                   + table[r, COL_PHASE_RAD])
        elif kind == KIND_STEP:
            v = amp
        else:
            if tau <= table[r, COL_LENGTH_S]:
                v = 0.5 * amp * (1.0 - np.cos(table[r, COL_OMEGA] * tau))
            else:
                v = 0.0
        out12[int(table[r, COL_OUT])] += v
