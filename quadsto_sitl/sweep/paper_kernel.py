"""Sweep engine `paper`: the paper's reduced model flown by `engine.run_loop` without logs.

The offline engine's one loop already separates the plant from the controller's model and adds
delay, motor lag, sensor noise and on-the-fly metrics (engine.py); a sweep run is that loop with
`log_every` = 0, so no per-step memory, and a scenario whose plant equals its model gives what
`simulate` gives to the last bit.
"""

from __future__ import annotations

import numpy as np

from .. import engine
from ..loop_metrics import M
from ..scenario import loop_args


def run_metrics(sc, settle_s: float, diverge_bound: float) -> tuple[np.ndarray, float]:
    """One run without logs: (metrics vector m of layout M, loop wall time in s)."""
    return engine.run_metrics(loop_args(sc), settle_s, diverge_bound)


__all__ = ["M", "run_metrics"]
