"""Named packed layouts, the shared sign/clamp, Trajectory.hold and set_trajectory."""

import numpy as np
import pytest
from numba import njit

from quadsto_sitl.cascade import CP, ST, CascadeConfig, CascadeController
from quadsto_sitl.kernel_util import clamp, packed_layout, sign
from quadsto_sitl.params import load_airframe
from quadsto_sitl.trajectories import Trajectory, helix

AF = load_airframe()
LAY = packed_layout("LAY", (("a", 3), "b", ("c", 2)))


@njit(cache=True)
def _fill(arr):
    for i in range(3):
        arr[LAY.a + i] = 1.0 + i
    arr[LAY.b] = 10.0
    arr[LAY.c + 1] = 20.0


def test_layout_offsets_are_consecutive_and_usable_in_a_kernel():
    assert (LAY.a, LAY.b, LAY.c, LAY.size) == (0, 3, 4, 6)
    arr = np.zeros(LAY.size)
    _fill(arr)
    assert arr.tolist() == [1.0, 2.0, 3.0, 10.0, 0.0, 20.0]


@pytest.mark.parametrize("fields", [(("a", 0),), ("a", "a"), ("size",), (("1x", 2),), (("a", 1.5),)])
def test_layout_rejects_bad_fields(fields):
    with pytest.raises(ValueError):
        packed_layout("BAD", fields)


def test_cascade_layouts_cover_their_arrays_without_overlap():
    c = CascadeController(AF, helix(), CascadeConfig())
    assert c.cp.shape == (CP.size,) and c.state.shape == (ST.size,)
    offsets = sorted(v for k, v in ST._asdict().items() if k != "size")
    assert offsets == sorted(set(offsets)) and offsets[0] == 0
    # Metrics come after the controller state: a resync keeps them.
    assert all(getattr(ST, k) < ST.ise for k in ("obs", "u", "w", "filt"))
    assert c.cp[CP.torque_max:CP.torque_max + 3].tolist() == list(AF.max_torque_nm)


def test_sign_and_clamp():
    assert (sign(2.0), sign(-0.1), sign(0.0)) == (1.0, -1.0, 0.0)
    assert (clamp(5.0, -1.0, 1.0), clamp(-5.0, -1.0, 1.0), clamp(0.3, -1.0, 1.0)) == (1.0, -1.0, 0.3)


def test_hold_is_a_vertical_line_at_the_position():
    h = Trajectory.hold((1.0, -2.0, 3.0), climb_rate_mps=-0.5)
    r, dr, ddr = h.evaluate(2.0)
    assert r.tolist() == [0.0, 0.0, 0.0, 1.0, -2.0, 2.0]
    assert dr[5] == -0.5 and not np.any(dr[:5]) and not np.any(ddr)
    r0, _, _ = Trajectory.hold((1.0, -2.0, 3.0)).evaluate(7.0)
    assert r0.tolist() == [0.0, 0.0, 0.0, 1.0, -2.0, 3.0]


def test_set_trajectory_changes_what_the_controller_tracks():
    c = CascadeController(AF, helix(), CascadeConfig(estimator="measured"))
    y, v = np.zeros(6), np.zeros(6)
    c.step(y, v, 1.0, 1e-3)
    assert c.r[3] == pytest.approx(np.sin(1.0))
    hold = Trajectory.hold((0.5, 0.25, 2.0))
    c.set_trajectory(hold)
    assert c.trajectory is hold
    c.step(y, v, 1.0, 1e-3)
    assert c.r[3:6].tolist() == [0.5, 0.25, 2.0]
