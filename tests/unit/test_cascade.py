"""The physical cascade: attitude references from the position loop, limits, shaping, closed loop."""

import math

import numpy as np
import pytest

from quadsto_sitl.cascade import (FILTER, ST, STD, CascadeConfig, CascadeController,
                                  _desired_tilt, _shape, config_from_mapping)
from quadsto_sitl.model import thrust_direction
from quadsto_sitl.params import ConfigError, load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import helix, hover

AF = load_airframe()
G = AF.gravity_mps2


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.0, math.pi / 2])
@pytest.mark.parametrize("ax, ay", [(1.0, 0.0), (0.0, -1.5), (2.0, 1.0), (-0.3, 0.4)])
def test_desired_attitude_points_the_thrust_along_the_demanded_acceleration(psi, ax, ay):
    phi_d, theta_d, az = _desired_tilt(ax, ay, 0.0, psi, G, 1.2, 1.0)
    ux, uy = thrust_direction(phi_d, theta_d, psi)  # eq. 19's physical thrust direction
    n = np.array([ax, ay, az]) / math.sqrt(ax * ax + ay * ay + az * az)
    assert ux == pytest.approx(n[0], abs=1e-12)
    assert uy == pytest.approx(n[1], abs=1e-12)
    assert az == G


def test_tilt_and_vertical_limits():
    for ax, ay, az_cmd in [(100.0, 0.0, 0.0), (30.0, -40.0, 5.0), (0.0, 5.0, -50.0)]:
        phi_d, theta_d, az = _desired_tilt(ax, ay, az_cmd, 0.3, G, 0.4, 1.0)
        tilt = math.acos(math.cos(phi_d) * math.cos(theta_d))
        assert tilt <= 0.4 + 1e-12
        assert az >= 1.0
    # Free fall demanded: vertical floor, still level.
    phi_d, theta_d, az = _desired_tilt(0.0, 0.0, -100.0, 0.0, G, 0.4, 1.0)
    assert (phi_d, theta_d, az) == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("kind", [FILTER, STD])
def test_attitude_command_shaping_gives_value_and_derivatives(kind):
    st = np.zeros(ST.size)
    h = 1e-3
    w = 2.0
    errs = []
    for k in range(4000):
        t = k * h
        _shape(st, 0, 0.1 * math.sin(w * t), h, k == 0, kind, 60.0, 1.0, 5.0)
        if t > 2.0:
            b = ST.filt
            errs.append((st[b] - 0.1 * math.sin(w * t), st[b + 1] - 0.1 * w * math.cos(w * t)))
    e = np.abs(np.array(errs)).max(axis=0)
    # The filter lags by ~2 zeta/wf; the differentiator is exact up to discretisation.
    assert e[0] < 0.01 and e[1] < 0.02


def test_wrench_respects_vehicle_limits_and_float32_wire():
    c = CascadeController(AF, hover((50.0, -80.0, 30.0)), CascadeConfig(estimator="measured"))
    y = np.zeros(6)
    v = np.zeros(6)
    w = c.step(y, v, 0.0, 1e-3)
    assert 0.0 <= w[0] <= AF.max_thrust_n
    for j in range(3):
        assert abs(w[1 + j]) <= AF.max_torque_nm[j]
    # As applied: an exact float32 fraction of the scale.
    assert np.float32(w[0] / AF.max_thrust_n) * AF.max_thrust_n == w[0]


def test_nan_thrust_never_comes_out_of_a_bad_tilt():
    c = CascadeController(AF, hover((0.0, 0.0, 1.0)), CascadeConfig(estimator="measured"))
    w = c.step(np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.5]), np.zeros(6), 0.0, 1e-3)  # upside down
    assert np.all(np.isfinite(w)) and w[0] == 0.0


def test_config_validation():
    with pytest.raises(ConfigError, match="controller"):
        CascadeConfig(controller="pid")
    with pytest.raises(ConfigError, match="sto_alpha"):
        CascadeConfig(sto_alpha=(1.0, 2.0))
    with pytest.raises(ConfigError, match="max_tilt_rad"):
        CascadeConfig(max_tilt_rad=2.0)
    with pytest.raises(ConfigError, match="unknown key"):
        config_from_mapping({"gain": 1})
    with pytest.raises(ConfigError, match="position"):
        config_from_mapping({"position": {"kappa": 1.0}})
    cfg = config_from_mapping({"attitude": {"gamma1": 20, "rho1": 20, "kappa1": 1}, "sto_alpha": 9},
                              observer="explicit")
    assert cfg.attitude.gamma1 == 20.0 and cfg.sto_alpha == (9,) * 6 and cfg.observer == "explicit"


@pytest.mark.parametrize("kw, sensors", [({}, "partial"), ({"estimator": "measured"}, "full"),
                                         ({"controller": "stc"}, "partial")])
def test_offline_helix_within_two_centimetres(kw, sensors):
    m = run_mirror(AF, helix(), CascadeConfig(**kw), 15.0, MirrorSetup(sensors=sensors))
    assert m["steps"] == 15000 and m["telemetry_rejected"] == 0
    assert m["position_rms_m"] < 0.02
    # The initial 1 m y error decays through the BSMC reaching phase, as in the paper.
    assert 0.5 < m["ise"]["y"] < 1.0


def test_implicit_sto_beats_explicit_at_250_hz():
    """shared/MODEL.md's discretisation warning, on the SITL configuration (4 ms control)."""
    res = {}
    for obs in ("implicit", "explicit"):
        res[obs] = run_mirror(AF, helix(), CascadeConfig(observer=obs), 15.0,
                              MirrorSetup(control_ms=4, physics_hz=4000, sensors="partial"))
    imp, exp = res["implicit"], res["explicit"]
    for ch in ("phi", "theta", "psi", "x", "y", "z"):  # every velocity estimate is better
        assert imp["velocity_estimate_rms_late"][ch] < exp["velocity_estimate_rms_late"][ch]
    assert imp["position_rms_m"] < 0.5 * exp["position_rms_m"]
    assert sum(imp["iae"].values()) < sum(exp["iae"].values())
