"""Group-0 normalisation: round trip, frame signs, clamping, non-finite rejection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsto_sitl.actuation import (ActuationScales, NonFiniteSetpoint, controls_from_wrench,
                                    wrench_from_controls)
from quadsto_sitl.params import Airframe, ConfigError

AF = Airframe()
S = ActuationScales.from_airframe(AF)


def test_scales_from_airframe():
    assert S.max_thrust_n == AF.max_thrust_n == 32.0
    assert S.max_torque_nm == (8.0, 8.0, 0.8)


def test_round_trip():
    c, n = controls_from_wrench(13.734, (0.4, -0.2, 0.05), S)
    assert n == 0 and c.shape == (8,) and np.all(c[4:] == 0)
    w = wrench_from_controls(c, S)
    assert w.thrust_n == pytest.approx(13.734)
    np.testing.assert_allclose(w.torque_flu_nm, (0.4, -0.2, 0.05))
    assert w.n_clamped == 0


def test_frd_signs():
    # Roll is the same in FLU and FRD; pitch and yaw flip.
    c, _ = controls_from_wrench(0.0, (0.8, 0.8, 0.08), S)
    np.testing.assert_allclose(c[:4], [0.1, -0.1, -0.1, 0.0])
    w = wrench_from_controls([0.0, 0.5, 0.5, 0.25], S)
    np.testing.assert_allclose(w.torque_flu_nm, [0.0, -4.0, -0.4])
    assert w.thrust_n == pytest.approx(8.0)


def test_clamping_counts():
    w = wrench_from_controls([2.0, -3.0, 0.0, 1.5, 0, 0, 0, 0], S)
    assert w.n_clamped == 3
    np.testing.assert_allclose(w.torque_flu_nm, [8.0, 8.0, 0.0])
    assert w.thrust_n == 32.0
    w = wrench_from_controls([0.0, 0.0, 0.0, -0.2], S)
    assert w.thrust_n == 0.0 and w.n_clamped == 1
    c, n = controls_from_wrench(100.0, (0.0, 0.0, -5.0), S)
    assert n == 2 and c[3] == 1.0 and c[2] == 1.0  # -5 FLU yaw = +5 FRD, clamped at +1


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [0, 3, 7])
def test_non_finite_rejected_whole(bad, index):
    c = [0.1, 0.0, 0.0, 0.5, 0, 0, 0, 0]
    c[index] = bad
    with pytest.raises(NonFiniteSetpoint, match=str(index)):
        wrench_from_controls(c, S)
    with pytest.raises(NonFiniteSetpoint):
        controls_from_wrench(bad, (0, 0, 0), S)
    with pytest.raises(NonFiniteSetpoint):
        controls_from_wrench(1.0, (0, bad, 0), S)


def test_bad_shapes_and_scales():
    with pytest.raises(ValueError):
        wrench_from_controls([0.0, 0.0], S)
    with pytest.raises(ConfigError):
        ActuationScales(0.0, (1.0, 1.0, 1.0))
    with pytest.raises(ConfigError):
        ActuationScales(1.0, (1.0, math.nan, 1.0))
