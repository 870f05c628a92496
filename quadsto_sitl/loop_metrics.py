"""Tracking metrics accumulated on the fly by the compiled closed loops (numerics, no I/O).

One metrics vector `m` (layout `M`) per run, filled step by step by `engine.run_loop` (the
paper's reduced model) and `sweep.cascade_kernel.cascade_run` (the rigid body and cascade), so
a sweep needs no per-step memory: ISE, IAE and sum of squares per state, the same over
t >= settle_s, the largest |error|, the settled 3-D position sum of squares, step counters, the
fraction of control steps whose rotor forces saturate, divergence and compensation switch-offs.
"""

from __future__ import annotations

from .kernel_cache import njit

from .kernel_util import packed_layout

M = packed_layout("M", (("ise", 6), ("iae", 6), ("sse", 6), ("sse_settled", 6), ("max_abs", 6),
                        "pos_sse_settled", "steps", "settled_steps", "sat_steps", "ctrl_steps",
                        "diverged", "comp_off"))


@njit(cache=True, inline="always")
def accumulate(m, e6, w: float, settled: bool, diverge_bound: float) -> bool:
    """Add one step's tracking errors e6 (reference - state, six states; w: the step length in
    s) to m.

    Counts the step (and a settled one); returns True, and marks the run diverged, if an
    |error| is above diverge_bound or NaN (a diverged error does not update the maximum).
    States 3..5 (x, y, z) also feed the settled 3-D position sum.
    """
    bad = False
    for i in range(6):
        e = e6[i]
        m[M.ise + i] += e * e * w
        m[M.iae + i] += abs(e) * w
        m[M.sse + i] += e * e
        ae = abs(e)
        if not ae <= diverge_bound:  # also NaN
            bad = True
        elif ae > m[M.max_abs + i]:
            m[M.max_abs + i] = ae
        if settled:
            m[M.sse_settled + i] += e * e
            if i >= 3:
                m[M.pos_sse_settled] += e * e
    m[M.steps] += 1.0
    if settled:
        m[M.settled_steps] += 1.0
    if bad:
        m[M.diverged] = 1.0
    return bad
