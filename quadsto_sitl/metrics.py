"""Tracking metrics: ISE, IAE and RMS per state, and the 3-D position RMS error.

Integrals use the left-rectangle rule, sample k weighted by t[k+1] - t[k] (the last sample by
the previous step): exactly what the offline engine accumulates online with explicit Euler, so
metrics from a log, a tlog or the engine agree when the samples are the same.
"""

from __future__ import annotations

import numpy as np

from .model import STATE_NAMES


def _weights(t_s: np.ndarray) -> np.ndarray:
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.ndim != 1 or t_s.size == 0:
        raise ValueError("metrics need a non-empty 1-D time vector")
    if t_s.size == 1:
        return np.zeros(1)
    dt = np.diff(t_s)
    if np.any(dt < 0):
        raise ValueError("metrics need non-decreasing times")
    return np.append(dt, dt[-1])


def tracking_metrics(t_s, error, names=STATE_NAMES, t_from_s: float | None = None) -> dict:
    """{name: {"ise", "iae", "rms"}} of each column of `error` (n, len(names)) over t >= t_from_s."""
    t_s = np.asarray(t_s, dtype=np.float64)
    err = np.asarray(error, dtype=np.float64)
    if err.ndim != 2 or err.shape != (t_s.size, len(names)):
        raise ValueError(f"error must have shape ({t_s.size}, {len(names)}), got {err.shape}")
    w = _weights(t_s)
    keep = np.ones(t_s.size, dtype=bool) if t_from_s is None else t_s >= t_from_s
    w, err = w[keep], err[keep]
    out = {}
    for j, name in enumerate(names):
        e = err[:, j]
        out[name] = {"ise": float(np.sum(e * e * w)), "iae": float(np.sum(np.abs(e) * w)),
                     "rms": float(np.sqrt(np.mean(e * e))) if e.size else float("nan")}
    return out


def position_rms_m(t_s, position_error_m, t_from_s: float = 5.0) -> float:
    """RMS of the 3-D position error norm over samples with t >= t_from_s (NaN if none)."""
    t_s = np.asarray(t_s, dtype=np.float64)
    pe = np.asarray(position_error_m, dtype=np.float64)
    sel = pe[t_s >= t_from_s]
    if sel.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(sel * sel, axis=1))))


def metrics_from_sums(ise, iae, rms, names=STATE_NAMES) -> dict:
    """The same dictionary shape from per-state arrays (the engine's online sums)."""
    return {n: {"ise": float(ise[i]), "iae": float(iae[i]), "rms": float(rms[i])}
            for i, n in enumerate(names)}
