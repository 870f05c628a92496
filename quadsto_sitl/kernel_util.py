"""Scalar helpers and named packed layouts shared by the compiled kernels (numerics, no I/O).

`sign` and `clamp` are the one copy every kernel uses; `wrap_pi`, `euler_rates_from_body_rates`
and `quaternion_from_euler` are frames' own functions, compiled; `seed_noise` seeds numba's generator
for a run with sensor noise. `packed_layout` turns one tuple of field
names (with widths) into a namedtuple of offsets: a global namedtuple is a compile-time constant
to numba, so a kernel indexes `st[ST.filt + i]` and the Python side packs and reads the same
array through the same names, with no hand-numbered constants to keep in agreement.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from . import frames
from .kernel_cache import njit

# frames' scalar functions, compiled from their own code (math only), for the kernels that
# restate a Python path (the vehicle's and the daemon's lockstep lanes): one definition each
wrap_pi = njit(cache=True)(frames.wrap_pi)
euler_rates_from_body_rates = njit(cache=True)(frames.euler_rates_from_body_rates)
quaternion_from_euler = njit(cache=True)(frames.quaternion_from_euler)


@njit(cache=True)
def sign(v: float) -> float:
    """sign(v) with sign(0) = 0."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@njit(cache=True)
def clamp(v: float, lo: float, hi: float) -> float:
    """v limited to [lo, hi]."""
    return lo if v < lo else (hi if v > hi else v)


def packed_layout(name: str, fields: tuple):
    """Offsets of consecutive slots in a float64 array, plus `size` (the array's length).

    `fields` holds names (one slot) or (name, width) pairs; the result's attributes are the
    offsets, so ``layout.z1h`` is where the six-slot field z1h starts.
    """
    names, offsets, off = [], [], 0
    for f in fields:
        n, width = (f, 1) if isinstance(f, str) else f
        if not (isinstance(n, str) and n.isidentifier() and isinstance(width, int) and width >= 1):
            raise ValueError(f"bad layout field {f!r}")
        names.append(n)
        offsets.append(off)
        off += width
    if "size" in names or len(set(names)) != len(names):
        raise ValueError(f"layout {name}: duplicate or reserved field name")
    return namedtuple(name, [*names, "size"])(*offsets, off)


def field_view(buf: np.ndarray, layout, name: str) -> np.ndarray:
    """The slots of field `name` of a packed_layout in `buf`, as a view (up to the next
    field's offset: the width is the layout's, not restated by the caller)."""
    i = layout._fields.index(name)
    return buf[layout[i]:layout[i + 1]]


@njit(cache=True)
def seed_noise(noise, seed: int) -> bool:
    """Seed numba's generator with `seed` if any noise standard deviation is > 0; True if so."""
    for i in range(noise.size):
        if noise[i] > 0.0:
            np.random.seed(seed)
            return True
    return False
